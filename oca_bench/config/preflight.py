"""Usage errors before Hydra starts: compose the config of every job a command line would run
(each job of a sweep too) with Hydra's compose API and validate it (:mod:`oca_bench.config.schema`),
so that a bad value, unknown key or group option, an override that does not parse, a data
root or MLflow store that is not usable (``validate(cfg, on_disk=True)``), or a raw-format data
root that holds no sequence (:func:`check_data_roots`), is one :class:`UsageError` line before
anything is generated, trained or logged. Hydra's own
composition errors are shortened to one line naming the override. Validation's option lists
(``experiment.baselines`` ...) follow the search path of the composed command line, so a
``hydra.searchpath=[file:///their/conf]`` override brings the user's options in
(:func:`oca_bench.config.options.searching`).

Relies on two Hydra internals (``get_args_parser``, the basic sweeper's argument split);
hydra-core is pinned below 1.4.
"""

from __future__ import annotations

from omegaconf import DictConfig, OmegaConf

from oca_bench.config import compose_cache
from oca_bench.config.options import searching, sources_of
from oca_bench.config.schema import CONF, UsageError, validate

MAX_SWEEP_CHECKS = 50  # larger sweeps: every swept value is validated once, not every job


def experiment_spelling(overrides: list[str]) -> list[str]:
    """``experiment=NAME`` (lightning-hydra-template's spelling) as ``+experiment=NAME``:
    the experiment group is not in the primary defaults list (Hydra's experiment pattern, and
    ``+experiment=`` in the compose API), so the two spellings compose the same config."""
    return [f"+{o}" if o.split("=", 1)[0] == "experiment" and "=" in o else o for o in overrides]


def preflight(argv: list[str], config_name: str = "config") -> None:
    """Compose and validate the config of every job that ``argv`` would run; a usage error is a
    :class:`UsageError` (``python -m oca_bench`` prints it, exit 2). Commands that run nothing
    (``--help``, ``--info``), and other config trees (``--config-dir`` ...), are left to Hydra
    (and the jobs' own validation); ``--cfg`` only has its composition errors shortened."""
    from hydra._internal.utils import get_args_parser

    args = get_args_parser().parse_args(argv)
    if args.help or args.hydra_help or args.info or args.shell_completion:
        return
    if args.config_dir or args.config_path or args.config_name or args.experimental_rerun:
        return
    show = args.cfg is not None
    check_command_line(args.overrides, multirun=args.multirun, show=show, config_name=config_name)


def check_command_line(
    overrides: list[str], multirun: bool = False, show: bool = False, config_name: str = "config"
) -> int:
    """Compose ``config_name`` (``evaluate``: ``python -m oca_bench.evaluate``'s) with Hydra's
    compose API (conf/ plus any ``hydra.searchpath=[...]`` entries) and
    validate each job of the command line; returns the number of configs validated. Raises
    :class:`UsageError` for Hydra's composition errors too (unknown group option, unknown key,
    unparsable override)."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    compose_cache.install()  # every job of a sweep: the same defaults tree, other values
    overrides = experiment_spelling(list(overrides))
    check_search_plugin(overrides)
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3", job_name="oca_bench"):
        parser = OverridesParser.create(config_loader=GlobalHydra.instance().config_loader())

        def composed(job: list[str], hydra_cfg: bool = False, explain: bool = True) -> DictConfig:
            try:
                return compose(config_name, overrides=job, return_hydra_config=hydra_cfg)
            except (HydraException, OmegaConfBaseException) as e:
                if not explain:  # composing for a message's sake: no message about that
                    raise UsageError(_first_line(e)) from None
                raise UsageError(_hydra_message(e, job, composed)) from None

        parsed = _parse(parser, overrides)
        sweeps = [o for o in parsed if o.is_sweep_override()]
        first = [_first_value(o) for o in parsed if not _interval(o)]
        cfg = composed(first, hydra_cfg=True)  # the first job: its hydra.mode, its sweeper
        if show:
            return 0
        # the option lists of validation (experiment.baselines, ...) follow the search path the
        # command line composes with (hydra.searchpath=[...]), as they do inside the jobs
        with searching(sources_of(cfg.hydra.runtime.config_sources)):
            return _check_jobs(parser, cfg, parsed, sweeps, overrides, multirun, composed)


def _check_jobs(parser, cfg, parsed, sweeps, overrides, multirun, composed) -> int:
    """Validate the first job (a single run) or every job of the sweep; returns their number."""
    from hydra.types import RunMode

    multirun = multirun or cfg.hydra.mode == RunMode.MULTIRUN
    if not multirun:
        if sweeps:
            o = sweeps[0]
            raise UsageError(
                f"{o.input_line}: a sweep needs -m (--multirun); a list is written "
                f"{o.get_key_element()}=[...]"
            )
        validate(cfg, on_disk=True)
        check_data_roots(cfg)
        return 1
    jobs = _sweep_jobs(parser, cfg, overrides)
    if jobs is None:
        jobs = _search_jobs(parser, cfg, overrides)
    if jobs is None:  # another sweeper: only what does not depend on the sweep
        jobs = [[o.input_line for o in parsed if not o.is_sweep_override()]]
    fixed = set(jobs[0]).intersection(*jobs)
    for n, job in enumerate(jobs):
        try:
            job_cfg = composed(job)
            validate(job_cfg, on_disk=True)
            check_data_roots(job_cfg)
        except UsageError as e:
            swept = " ".join(o for o in job if o not in fixed)
            where = f" (sweep job #{n} of {len(jobs)}: {swept})" if swept else ""
            raise UsageError(f"{e}{where}") from None
    return len(jobs)


SEARCH_PLUGIN = ("hydra_plugins.hydra_optuna_sweeper", "optuna")  # the extra "search"


def search_plugin_missing() -> list[str]:
    """The modules of Hydra's Optuna sweeper that are not installed (none: [])."""
    import importlib.util

    missing = []
    for name in SEARCH_PLUGIN:
        try:
            found = importlib.util.find_spec(name) is not None
        except (ImportError, ValueError):
            found = False
        if not found:
            missing.append(name)
    return missing


def check_search_plugin(overrides: list[str]) -> None:
    """``hparams_search=NAME`` of a search on Hydra's Optuna sweeper (conf/hparams_search/) where
    the sweeper is not installed: one line naming the fix (Hydra's own error names a missing
    ``hydra/sweeper/optuna`` config)."""
    for line in overrides:
        key, _, name = line.partition("=")
        if key.lstrip("+") != "hparams_search" or name in ("", "null"):
            continue
        path = CONF / "hparams_search" / f"{name}.yaml"
        if path.is_file() and "optuna" in path.read_text() and search_plugin_missing():
            raise UsageError(
                f"{line}: needs Hydra's Optuna sweeper ({', '.join(search_plugin_missing())} not "
                "installed): pip install -e '.[search]'"
            )


def data_roots(cfg: DictConfig) -> dict[str, tuple[str, str]]:
    """``key -> (format, root)`` of the real data a job reads: ``source``, the experiment's
    targets (``targets.<name>``) and ``python -m oca_bench.evaluate``'s ``target``, where a
    root is given (null: synthetic data, generated)."""
    nodes = {"source": cfg.get("source"), "target": cfg.get("target")}
    exp = cfg.get("experiment")
    for name, node in (cfg.get("targets") or {}).items():
        if exp is None or name in (exp.get("targets") or []):
            nodes[f"targets.{name}"] = node
    out = {}
    for key, node in nodes.items():
        root = node.get("root") if node is not None else None
        if root is not None and not OmegaConf.is_missing(node, "root"):
            out[key] = (str(node.get("format")), str(root))
    return out


def check_data_roots(cfg: DictConfig) -> None:
    """A :class:`UsageError` for a raw-format data root that holds no sequence (a folder
    listing only: a TUM root given as one sequence folder names its parent), in a second
    rather than after the source's training (:func:`oca_bench.data.build.sequences_problem`;
    the experiment checks the pairs themselves before it trains)."""
    for key, (fmt, root) in data_roots(cfg).items():
        from oca_bench.data.build import sequences_problem  # only where a root is given

        problem = sequences_problem(fmt, root, key)
        if problem is not None:
            raise UsageError(f"{key}.root={root}: {problem[0]}; {problem[1]}")


def _parse(parser, overrides: list[str]) -> list:
    from hydra.errors import HydraException

    out = []
    for line in overrides:
        try:
            out.extend(parser.parse_overrides([line]))
        except HydraException as e:
            raise UsageError(f"cannot parse the override {line!r}: {_first_line(e)}") from None
    return out


def _interval(o) -> bool:
    return o.is_sweep_override() and not o.is_discrete_sweep()


def _first_value(o) -> str:
    """A sweep override's first job (``oca.T=1,2`` -> ``oca.T=1``); others as they are."""
    if o.is_sweep_override():
        for v in o.sweep_string_iterator():
            return f"{o.get_key_element()}={v}"
    return o.input_line


def _sweep_jobs(parser, cfg: DictConfig, overrides: list[str]) -> list[list[str]] | None:
    """Each job's overrides, as the basic sweeper makes them (config ``hydra.sweeper.params``
    first, the command line winning on the same key); None for another sweeper."""
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.errors import HydraException

    params = _sweeper_params(cfg, "BasicSweeper")
    if params is None:
        return None
    try:
        parsed = parser.parse_overrides(params + list(overrides))
        for o in filter(_interval, parsed):
            raise UsageError(f"{o.input_line}: the basic sweeper takes lists, range() and glob()")
        dims = [v for _, v in _dims(parsed).items()]
        [jobs] = BasicSweeper.split_arguments(parsed, None)
    except HydraException as e:
        raise UsageError(_first_line(e)) from None
    if len(jobs) > MAX_SWEEP_CHECKS:  # each value once, the other keys at their first value
        jobs = _one_at_a_time(dims)
    return jobs


def _search_jobs(parser, cfg: DictConfig, overrides: list[str]) -> list[list[str]] | None:
    """A search's jobs to validate (Hydra's Optuna sweeper, conf/hparams_search/): its trials
    are drawn while it runs, so each swept key is checked at the ends of its interval or
    range and at each of its choices, the other keys at their first value (``oca.gamma:
    interval(0, 4)`` fails before the search: gamma > 0). None for another sweeper."""
    from hydra.errors import HydraException

    params = _sweeper_params(cfg, "OptunaSweeper")
    if params is None:
        return None
    try:
        parsed = parser.parse_overrides(params + list(overrides))
    except HydraException as e:
        raise UsageError(_first_line(e)) from None
    dims: dict[str, list[str]] = {}
    for o in parsed:
        key = o.get_key_element()
        if o.is_interval_sweep():
            value = o.value()
            dims[key] = [f"{key}={value.start}", f"{key}={value.end}"]
        elif o.is_sweep_override():
            values = list(o.sweep_string_iterator())
            dims[key] = [f"{key}={v}" for v in dict.fromkeys([values[0], values[-1], *values])]
        else:
            dims[key] = [o.input_line]
    return _one_at_a_time(list(dims.values()), per_key=MAX_SWEEP_CHECKS)


def _sweeper_params(cfg: DictConfig, sweeper_class: str) -> list[str] | None:
    """The overrides of ``hydra.sweeper.params`` where the config's sweeper is
    ``sweeper_class`` (its ``_target_``'s last name), else None."""
    sweeper = cfg.hydra.get("sweeper") or {}
    if not str(sweeper.get("_target_", "")).endswith(sweeper_class):
        return None
    return [f"{k}={v}" for k, v in (sweeper.get("params") or {}).items()]


def _one_at_a_time(dims: list[list[str]], per_key: int | None = None) -> list[list[str]]:
    """The jobs that take each key's values (one override each, at most ``per_key`` of them)
    once, the other keys at their first value; sorted, without repeats."""
    base = [d[0] for d in dims]
    jobs = {tuple(base)}
    for i, d in enumerate(dims):
        for v in d[1:per_key]:
            jobs.add(tuple(base[:i] + [v] + base[i + 1 :]))
    return [list(j) for j in sorted(jobs)]


def _dims(parsed) -> dict[str, list[str]]:
    dims: dict[str, list[str]] = {}
    for o in parsed:
        key = o.get_key_element()
        if o.is_sweep_override() and o.is_discrete_sweep():
            dims[key] = [f"{key}={v}" for v in o.sweep_string_iterator()]
        elif not o.is_sweep_override():
            dims[key] = [f"{key}={o.get_value_element_as_str()}"]
    return dims


def _under(key: str, prefix: str) -> bool:
    return key == prefix or key.startswith(prefix + ".")


def _join(parent: str, key: str) -> str:
    return f"{parent}.{key}" if parent else key


def _first_line(e: BaseException) -> str:
    lines = [s.strip() for s in str(e).splitlines() if s.strip()]
    return lines[0] if lines else type(e).__name__


def _hydra_message(e: BaseException, job: list[str], composed) -> str:
    """One line for one of Hydra's composition errors (their text spans several lines)."""
    from hydra.errors import MissingConfigException

    if isinstance(e, MissingConfigException) and e.options and "/" in (e.missing_cfg_file or ""):
        group, name = e.missing_cfg_file.rsplit("/", 1)
        given = next((o for o in job if o.lstrip("+~").split("@")[0].split("=")[0] == group), None)
        return (
            f"{given or f'{group}={name}'}: no option {name!r} in the config group {group!r}; "
            f"valid choices: {', '.join(e.options)}"
        )
    cause = e.__cause__
    full_key = getattr(cause, "full_key", None)
    if full_key and "not in struct" in str(cause):  # ``oca.tua=1``: a key that does not exist
        import difflib

        parent, _, leaf = str(full_key).rpartition(".")
        mine = [o for o in job if _under(o.split("=")[0].lstrip("+~"), str(full_key))]
        rest = [o for o in job if o not in mine]
        try:
            node = root = composed(rest, explain=False)
            for part in parent.split(".") if parent else []:
                node = node[part]
        except Exception:  # noqa: BLE001 - the key list is a courtesy
            node = root = None
        if node is None and parent in ("baseline", "variant") and root is not None:
            from oca_bench.config.schema import no_selection_message

            given = mine[0].split("=")[0].lstrip("+~") if mine else str(full_key)
            return no_selection_message(parent, given, root.get("experiment"))
        names = [str(k) for k in node] if OmegaConf.is_dict(node) else []
        close = difflib.get_close_matches(leaf, names, n=1)
        if close:
            return f"{full_key}: unknown key; did you mean {_join(parent, close[0])}?"
        keys = f"; valid keys of {parent or 'the config'}: {', '.join(names)}" if names else ""
        return f"{full_key}: unknown key{keys} (a new key is added with +{full_key}=...)"
    text = []
    for line in str(e).splitlines():
        line = line.strip()
        if line.startswith("Config search path"):
            break
        if line and not line.startswith("See https://"):
            text.append(line)
    if isinstance(cause, Exception) and str(cause):
        text.append(_first_line(cause))
    return " ".join(text) or type(e).__name__
