"""Config options: which ``<group>/<name>.yaml`` files the config search path holds and what one
holds.

- ``available(group) -> list[str]``: the option names of a group, sorted.
- ``load_option(group, name, composed=None) -> dict``: one option's content, resolved; the
  composed node itself when it is that option (so command-line overrides such as
  ``baseline.adapter.tau=0.3`` apply). A ``baseline`` option must name itself after its file and
  a registered adapter (:func:`oca_bench.models.baselines.adapter_class`).

Options are looked up along Hydra's config search path, so a user's own configs count once
``hydra.searchpath=[file:///their/conf]`` (or ``pkg://their_package.conf``) is on the command
line. The path (:func:`search_path`) is, in this order of precedence:

1. the one set with :func:`searching` (:mod:`oca_bench.config.preflight` sets the sources of the
   command line it composes, before Hydra starts);
2. inside a Hydra app, the running job's (``HydraConfig.get().runtime.config_sources``);
3. otherwise the package's own ``conf/`` (:data:`oca_bench.CONF_DIR`).

The first source holding ``<group>/<name>`` wins, as in Hydra (the package's ``conf/`` comes
before ``hydra.searchpath`` entries). Sources are read with Hydra's own config-source plugins
(``file://``, ``pkg://``, ``structured://``; its internal ``SourcesRegistry``, hydra-core is
pinned below 1.4).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from contextvars import ContextVar
from typing import Any

from omegaconf import DictConfig, OmegaConf

from oca_bench import CONF_DIR
from oca_bench.util.errors import UsageError

PACKAGE_CONF = f"file://{CONF_DIR}"
SEARCHPATH_KEY = "hydra.searchpath"

_searching: ContextVar[tuple[str, ...] | None] = ContextVar("oca_bench_search_path", default=None)


def plain(node) -> Any:
    """A DictConfig / ListConfig as plain, resolved containers; anything else unchanged."""
    return OmegaConf.to_container(node, resolve=True) if OmegaConf.is_config(node) else node


# ---------------------------------------------------------------------------- the search path


def search_path() -> list[str]:
    """The config sources options are looked up in, as ``scheme://path``, first = highest
    precedence (see the module docstring)."""
    chosen = _searching.get()
    if chosen is not None:
        return list(chosen)
    return _hydra_search_path() or [PACKAGE_CONF]


@contextmanager
def searching(paths: Sequence[str]) -> Iterator[list[str]]:
    """Within the block, look options up in ``paths`` (``scheme://path``; a bare path is a
    folder)."""
    chosen = tuple(p if "://" in p else f"file://{p}" for p in paths)
    token = _searching.set(chosen)
    try:
        yield list(chosen)
    finally:
        _searching.reset(token)


def sources_of(config_sources) -> list[str]:
    """``hydra.runtime.config_sources`` of a composed config (or of ``HydraConfig``) as
    ``scheme://path`` strings, in order."""
    return [f"{s['schema']}://{s['path']}" for s in config_sources or []]


def command_line_search_path(overrides: Sequence[str], config_dir: str | None = None) -> list[str]:
    """The search path a command line composes with, as Hydra builds it: the package's
    ``conf/``, ``--config-dir`` when given, then the ``hydra.searchpath=[...]`` entries. An
    override that does not parse adds nothing (:mod:`oca_bench.config.preflight` reports it)."""
    from pathlib import Path

    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.errors import HydraException

    paths = [PACKAGE_CONF]
    if config_dir:
        paths.append(f"file://{Path(config_dir).resolve()}")
    lines = [o for o in overrides if o.split("=", 1)[0].lstrip("+~") == SEARCHPATH_KEY]
    for line in lines[-1:]:  # the last one wins, as in Hydra
        try:
            [override] = OverridesParser.create().parse_overrides([line])
        except HydraException:
            continue
        value = override.value()
        if isinstance(value, list):
            paths += [str(v) for v in value]
    return paths


def _hydra_search_path() -> list[str] | None:
    """The running Hydra job's config sources; None outside a Hydra app."""
    from hydra.core.hydra_config import HydraConfig

    if not HydraConfig.initialized():
        return None
    sources = OmegaConf.select(HydraConfig.get(), "runtime.config_sources", default=None)
    return sources_of(sources) or None


def _sources() -> list:
    """Hydra's ConfigSource objects (file, pkg, structured) for :func:`search_path`."""
    from hydra._internal.sources_registry import SourcesRegistry
    from hydra.core.plugins import Plugins

    Plugins.instance()  # registers Hydra's config source types
    registry = SourcesRegistry.instance()
    return [registry.resolve(p.split("://", 1)[0])("oca_bench", p) for p in search_path()]


# ---------------------------------------------------------------------------- options


def available(group: str) -> list[str]:
    """Options of a config group: the ``<group>/*.yaml`` stems of every source, sorted."""
    from hydra.core.object_type import ObjectType

    names: set[str] = set()
    for source in _sources():
        if source.is_group(group):
            names.update(source.list(group, ObjectType.CONFIG))
    return sorted(names)


def load_option(group: str, name: str, composed: DictConfig | None = None) -> dict:
    """Content of ``<group>/<name>.yaml`` (the first source holding it); the composed node
    when it is that option. A ``baseline`` is checked against the adapter registry."""
    if composed is not None and composed.get("name") == name:
        content = plain(composed)
    else:
        content = _load(group, name)
    if group == "baseline":
        _check_baseline(name, content)
    return content


def _load(group: str, name: str) -> dict:
    for source in _sources():
        if source.is_config(f"{group}/{name}"):
            return plain(source.load_config(f"{group}/{name}").config)
    raise UsageError(
        f"unknown {group} {name!r}: no {group}/{name}.yaml in the config search path "
        f"{', '.join(search_path())} (have {available(group)})"
    )


def _check_baseline(name: str, content: dict) -> None:
    """A baseline option is its adapter's keyword arguments: ``name`` = the file stem = a
    registered adapter (label, schedule and note are the adapter class's)."""
    from oca_bench.models.baselines import ENTRY_POINT_GROUP, adapter_class

    if content.get("name") != name:
        raise UsageError(f"baseline/{name}.yaml: name is {content.get('name')!r}, not {name!r}")
    misplaced = sorted({"label", "schedule", "note"} & set(content))
    if misplaced:
        raise UsageError(
            f"baseline/{name}.yaml: {', '.join(misplaced)} belong to the adapter class "
            f"(class attributes), not to the config"
        )
    try:
        adapter_class(name)
    except KeyError as e:
        raise UsageError(
            f"baseline {name!r}: its config exists but no adapter is registered under that name "
            f"(a module oca_bench/models/baselines/{name}.py or an entry point {name} in the group "
            f"{ENTRY_POINT_GROUP!r})"
        ) from e


__all__ = [
    "UsageError",
    "available",
    "command_line_search_path",
    "load_option",
    "plain",
    "search_path",
    "searching",
    "sources_of",
]
