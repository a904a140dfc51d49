"""``oca_bench.stages.load_stage_module``: kept as the name that stored checkpoint cards print
(``from oca_bench.stages import load_stage_module``); it lives in
:mod:`oca_bench.run.checkpoints`. The stage runner is :mod:`oca_bench.run.stages`."""

from oca_bench.run.checkpoints import load_stage_module

__all__ = ["load_stage_module"]
