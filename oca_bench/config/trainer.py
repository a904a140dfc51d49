"""Which ``lightning.Trainer`` arguments a ``conf/trainer`` node may set, and the keyword
arguments it becomes: the Trainer's own signature (this Lightning's), minus what oca_bench sets
itself (:data:`SET_BY_OCA_BENCH`) and the node's own keys (:data:`OWN_KEYS`). A key that is
neither is a usage error naming the closest argument."""

from __future__ import annotations

import functools
import inspect
import sys
from typing import Any

from oca_bench.util.errors import UsageError

# conf/trainer keys that are oca_bench's own, not Trainer arguments
OWN_KEYS = ("num_threads", "num_workers", "processes")


# Trainer arguments that oca_bench sets for every stage / evaluation (not settable)
SET_BY_OCA_BENCH = {
    "logger": "every stage logs to its MLflow run; logger=csv | tensorboard adds others",
    "callbacks": "oca_bench adds its own (epoch clock, loss guard, learning-rate monitor)",
    "enable_checkpointing": "stages are cached by content key, not by Lightning checkpoints",
    "default_root_dir": "each stage writes into its cache folder",
    "enable_model_summary": "off",
    "num_sanity_val_steps": "stages have no validation loader",
    "barebones": "it forbids the MLflow logger every stage uses",
}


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
