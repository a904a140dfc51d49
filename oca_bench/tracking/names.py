"""Readable MLflow run names, never random: a parent run's (``zero_shot scale=cpu seed=0
baselines=[matr]``), a training run's (``train matr+oca/continue T=1``), and the short form of
the swept values and overrides both show (:func:`short_key`, :func:`swept_label`,
:func:`parse_overrides` of Hydra's override lines)."""

from __future__ import annotations

# overrides a parent's name leaves out: shown already, or they change where and how it runs,
# not what it computes (the Trainer arguments that change training or testing are named)
_UNNAMED = (
    "experiment",
    "tags",
    "logger",  # conf/logger/: where else a train run logs
    "hparams_search",  # conf/hparams_search/: the search's swept values name its runs
    "scale",
    "seed",
    "experiment.seeds",
    "experiment.tables",
    "trainer",
    "trainer.accelerator",
    "trainer.devices",
    "trainer.strategy",
    "trainer.num_workers",
    "trainer.enable_progress_bar",
    "trainer.log_every_n_steps",
)
_UNNAMED_PREFIXES = ("paths.", "hydra.", "hydra/", "tracking.", "logger.")
_SHORT_PREFIXES = ("experiment.", "oca.", "scale.train.", "scale.", "trainer.")


def short_key(key: str) -> str:
    """A config key as a run name shows it: ``oca.T`` -> ``T``, ``experiment.baselines`` ->
    ``baselines``, ``scale.train.lr`` -> ``lr``, ``scale.eval.pnp_iterations`` ->
    ``eval.pnp_iterations``, ``trainer.max_epochs`` -> ``max_epochs``, ``data@source`` ->
    ``source``; others unchanged."""
    key = key.lstrip("+~")
    if "@" in key:
        key = key.split("@", 1)[1]
    for prefix in _SHORT_PREFIXES:
        if key.startswith(prefix):
            return key[len(prefix) :]
    return key


def _short_value(value: str, width: int = 32) -> str:
    value = str(value)
    return value if len(value) <= width else value[: width - 3] + "..."


def swept_label(pairs) -> str:
    """``((key, value), ...)`` as a run name's tail: ``T=1 tau=0.05``."""
    return " ".join(f"{short_key(k)}={_short_value(v)}" for k, v in pairs)


def train_run_name(spec) -> str:
    """The name of a training run: ``train <stage name>[ <swept>]`` (``train matr/pretrain``,
    ``train matr+oca/continue T=1``); the swept values are the stage's ``swept`` tag."""
    swept = spec.tags.get("swept")
    return f"train {spec.name}" + (f" {swept}" if swept else "")


def parent_run_name(
    experiment: str,
    scale: str,
    seeds,
    overrides=(),
    sweep: bool = False,
    width: int = 120,
) -> str:
    """The name of a parent run: ``<experiment>[ sweep] scale=<scale> seed=<s>`` (``seeds=0,1``
    with several) and the ``(key, value)`` ``overrides`` that change results, short
    (``zero_shot scale=cpu seed=0 baselines=[matr]``; an overridden scale or seed shows as
    given, e.g. a swept ``seed=0,1``). Paths, Hydra and tracking settings, the Trainer's
    device, worker and logging settings and the table list are left out; the name is cut at
    ``width`` characters."""
    given = dict(overrides)
    seeds = [str(s) for s in seeds]
    seed = f"seed={given['seed']}" if "seed" in given else None
    if seed is None:
        seed = f"seed={seeds[0]}" if len(seeds) == 1 else f"seeds={','.join(seeds)}"
    parts = [experiment, *(["sweep"] if sweep else [])]
    parts += [f"scale={given.get('scale', scale)}", seed]
    named = [
        (k, v)
        for k, v in overrides
        if k.lstrip("+~") not in _UNNAMED and not k.lstrip("+~").startswith(_UNNAMED_PREFIXES)
    ]
    if named:
        parts.append(swept_label(named))
    name = " ".join(parts)
    return name if len(name) <= width else name[: width - 3] + "..."


def parse_overrides(lines) -> list[tuple[str, str, bool]]:
    """``(key, value, is_sweep)`` of each override line: the key without ``+`` / ``~`` and
    with its package (``data@source``), the value as written (``1,2``; ``~key`` deletes:
    value ""), whether it sweeps (``a,b``, ``range(..)``, ``glob(..)``)."""
    lines = [str(x) for x in lines]
    try:
        from hydra.core.override_parser.overrides_parser import OverridesParser

        parsed = OverridesParser.create().parse_overrides(lines)
    except Exception:  # noqa: BLE001 - not Hydra's syntax: key=value as written
        parsed = None
    if parsed is None:
        out = []
        for line in lines:
            key, _, value = line.partition("=")
            out.append((key.lstrip("+~"), value, "," in value))
        return out
    out = []
    for o in parsed:
        key = o.key_or_group + (f"@{o.package}" if o.package else "")
        value = o.input_line.split("=", 1)[1] if "=" in o.input_line else ""
        out.append((key, value, o.is_sweep_override()))
    return out
