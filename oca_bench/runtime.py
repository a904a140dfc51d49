"""What a stage config becomes at run time: its LightningModule and the Trainer's arguments.

In: a stage config (:func:`oca_bench.chain.stage_config`: ``model``, ``baseline``, ``adapter``,
``adapter_active``, ``optim``, ``seed``, ...), the OCA settings the module runs with
(``{T, tau, gamma, omega, form[, trace]}`` or None), the scale's ``eval`` section and the
``conf/trainer`` node, as plain dicts.

Out:

- ``make_module(stage_cfg, oca, scale_eval, num_examples) -> I2PLitModule``: the test-time
  settings (``scale.eval``: matching thresholds and top-k of :data:`EVAL_MODEL_KEYS`, PnP) come
  from ``scale_eval``, never from the stage, so they never enter a stage key;
- ``trainer_kwargs(trainer) -> dict``: ``lightning.Trainer`` arguments: every key of the node
  that is an argument of ``lightning.Trainer.__init__`` (:func:`lightning_trainer_args`) and not
  null, except ``max_epochs`` (it replaces each stage's epoch count, :class:`oca_bench.chain.Plan`)
  and the ones oca_bench sets itself (:data:`SET_BY_OCA_BENCH`); ``enable_progress_bar: null``
  = on when stdout is a terminal. Which of them enter the stage and evaluation keys:
  :data:`oca_bench.chain.STAGE_TRAINER_ARGS`, :data:`oca_bench.chain.EVAL_TRAINER_ARGS`;
- ``apply_trainer_settings(trainer)``: the process-wide torch settings of the trainer node
  (``num_threads``; the tensor sharing strategy of ``ddp_spawn``).
"""

from __future__ import annotations

import functools
import inspect
import sys
from typing import Any

from oca_bench.options import UsageError

# conf/trainer keys that are oca_bench's own, not Trainer arguments
OWN_KEYS = ("num_threads", "num_workers")
# Trainer arguments that oca_bench sets for every stage / evaluation (not settable)
SET_BY_OCA_BENCH = {
    "logger": "every stage logs to its MLflow run",
    "callbacks": "oca_bench adds its own (epoch clock, loss guard, learning-rate monitor)",
    "enable_checkpointing": "stages are cached by content key, not by Lightning checkpoints",
    "default_root_dir": "each stage writes into its cache folder",
    "enable_model_summary": "off",
    "num_sanity_val_steps": "stages have no validation loader",
    "barebones": "it forbids the MLflow logger every stage uses",
}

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
    from oca_bench.chain import stage_seed
    from oca_bench.lit import I2PLitModule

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


@functools.cache
def lightning_trainer_args() -> dict[str, Any]:
    """The arguments of ``lightning.Trainer.__init__`` with their defaults (this Lightning)."""
    import lightning

    params = inspect.signature(lightning.Trainer.__init__).parameters
    named = (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY)
    return {n: p.default for n, p in params.items() if n != "self" and p.kind in named}


def trainer_kwargs(trainer: dict) -> dict:
    """``lightning.Trainer`` arguments from a ``conf/trainer`` node: its Lightning arguments
    that are not null (``deterministic`` may be ``"warn"``; ``enable_progress_bar: null`` = on
    when stdout is a terminal), without ``max_epochs`` (each stage's epoch count) and the
    node's own keys (:data:`OWN_KEYS`)."""
    known = lightning_trainer_args()
    kw: dict[str, Any] = {}
    for name, value in trainer.items():
        if name in OWN_KEYS or name == "max_epochs":
            continue
        if name not in known or name in SET_BY_OCA_BENCH:
            raise UsageError(f"trainer.{name}: {trainer_arg_problem(name)}")
        if name == "enable_progress_bar" and value is None:
            value = sys.stdout.isatty()
        if value is None:
            continue
        if name == "deterministic":
            value = value if value == "warn" else bool(value)
        elif name == "log_every_n_steps":
            value = int(value)
        elif name == "gradient_clip_val":
            value = float(value)
        kw[name] = value
    return kw


def trainer_arg_problem(name: str) -> str:
    """Why ``trainer.<name>`` cannot be set (a one-line reason with the closest argument)."""
    import difflib

    import lightning

    if name in SET_BY_OCA_BENCH:
        return f"set by oca_bench ({SET_BY_OCA_BENCH[name]})"
    names = [n for n in lightning_trainer_args() if n not in SET_BY_OCA_BENCH] + list(OWN_KEYS)
    close = difflib.get_close_matches(name, names, n=1)
    hint = f"; did you mean trainer.{close[0]}?" if close else ""
    return f"not an argument of lightning.Trainer (Lightning {lightning.__version__}){hint}"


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
    "OWN_KEYS",
    "SET_BY_OCA_BENCH",
    "apply_trainer_settings",
    "lightning_trainer_args",
    "make_module",
    "trainer_arg_problem",
    "trainer_kwargs",
]
