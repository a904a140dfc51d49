"""What a stage config becomes at run time: its LightningModule and the Trainer's arguments.

In: a stage config (:func:`oca_bench.run.chain.stage_config`: ``model``, ``baseline``, ``adapter``,
``adapter_active``, ``optim``, ``seed``, ...), the OCA settings the module runs with
(``{T, tau, gamma, omega, form[, trace]}`` or None), the scale's ``eval`` section and the
``conf/trainer`` node, as plain dicts.

Out:

- ``make_module(stage_cfg, oca, scale_eval, num_examples) -> I2PLitModule``: the test-time
  settings (``scale.eval``: matching thresholds and top-k of :data:`EVAL_MODEL_KEYS`, PnP) come
  from ``scale_eval``, never from the stage, so they never enter a stage key;
- ``trainer_kwargs(trainer) -> dict``: ``lightning.Trainer`` arguments: every key of the node
  that is an argument of ``lightning.Trainer.__init__`` (:func:`lightning_trainer_args`) and not
  null, except ``max_epochs`` (it replaces each stage's epoch count,
  :class:`oca_bench.run.chain.Plan`)
  and the ones oca_bench sets itself (:data:`SET_BY_OCA_BENCH`); ``enable_progress_bar: null``
  = on when stdout is a terminal. Which of them enter the stage and evaluation keys:
  :data:`oca_bench.run.chain.STAGE_TRAINER_ARGS`, :data:`oca_bench.run.chain.EVAL_TRAINER_ARGS`;
- ``apply_trainer_settings(trainer)``: the process-wide torch settings of the trainer node
  (``num_threads``; the tensor sharing strategy of ``ddp_spawn``).
"""

from __future__ import annotations

from oca_bench.run.chain import stage_seed

# scale.eval keys that are skeleton arguments (matching at test time); training never matches
EVAL_MODEL_KEYS = (
    "coarse_topk",
    "coarse_threshold",
    "num_correspondences",
    "fine_topk",
    "fine_threshold",
)


def make_module(stage_cfg: dict, oca: dict | None, scale_eval: dict, num_examples: int):
    """The ``I2PLitModule`` of a stage, running OCA with ``oca`` (None: no OCA); keeps
    ``num_examples`` test pairs for the plots. Keys of :data:`EVAL_MODEL_KEYS` that
    ``scale_eval`` leaves out keep the skeleton's own defaults."""
    from oca_bench.models.lit import I2PLitModule

    ev = scale_eval
    model = {**stage_cfg["model"], **{k: ev[k] for k in EVAL_MODEL_KEYS if k in ev}}
    return I2PLitModule(
        model=model,
        baseline=stage_cfg["baseline"],
        baseline_kwargs=stage_cfg["adapter"],
        oca=oca,
        adapter_active=stage_cfg["adapter_active"],
        pnp_iterations=int(ev["pnp_iterations"]),
        pnp_reprojection_px=float(ev["pnp_reprojection_px"]),
        rng_seed=stage_seed(stage_cfg),
        pnp_method=str(ev["pnp_method"]),
        pnp_refine=bool(ev["pnp_refine"]),
        num_examples=int(num_examples),
        **stage_cfg["optim"],
    )


def apply_trainer_settings(trainer: dict) -> None:
    """``torch.set_num_threads(num_threads)`` unless null (torch's default); with a
    ``ddp_spawn`` strategy, tensors travel to the spawned ranks through files (robust on CPU
    and with a small /dev/shm)."""
    import torch
    import torch.multiprocessing as mp

    if str(trainer["strategy"]).startswith("ddp_spawn"):
        mp.set_sharing_strategy("file_system")
    if trainer["num_threads"]:
        torch.set_num_threads(int(trainer["num_threads"]))


__all__ = [
    "EVAL_MODEL_KEYS",
    "apply_trainer_settings",
    "make_module",
]
