"""Hydra's defaults tree and merged config kept in-process, keyed by what decides them.

Hydra composes a config in three parts (``ConfigLoaderImpl._load_configuration_impl``): the
defaults list from the config-group overrides (``scale=smoke``, ``+experiment=zero_shot``), the
merge of the files it names, then the value overrides (``trainer.processes=2``,
``paths.outputs=/tmp/x``) on the merged config. The first two depend only on the group overrides
and on the config files; here they are computed once per process for each

    (the search path's sources and the size and mtime of every config file under them,
     config name, prepend_hydra, skip_missing, the overrides that are not value overrides)

and the value overrides, and everything after them, run as Hydra runs them on a deep copy of the
merged config. A value override is what Hydra's ``Overrides`` takes as one: not a sweep, and a
dict value or a key that is no config group of the repository. A failing composition is never
kept, nor one whose search path has a folder of more than :data:`MAX_FILES` files (it would be
walked at every compose). Preflight validates each job of a sweep and the basic launcher
composes each job: those differ in value overrides only (docs/benchmarks.md: the suite's
composes, before and after).

:func:`install` patches Hydra's two functions (idempotent, process-wide); :func:`uninstall`
restores them; :func:`stats` counts hits, misses and composes not kept.
"""

from __future__ import annotations

import copy
import dataclasses
import os
import threading
from pathlib import Path

_LOCK = threading.Lock()
_DEFAULTS: dict[tuple, object] = {}  # key -> DefaultsList (its config_overrides replaced per call)
# id(defaults) of each kept list -> (defaults, its pristine merged cfg, None until first merged)
_MERGED: dict[int, tuple[object, object]] = {}
_ORIG: dict[str, object] = {}
_STATS = {"hits": 0, "misses": 0, "unkept": 0}
MAX_ENTRIES = 256  # distinct group-override sets kept; the oldest go first
MAX_FILES = 4096  # a search-path folder with more files is never kept (walked at every compose)


def _is_value_override(repo, override) -> bool:
    """Hydra's own test (``defaults_list.Overrides``): a dict value, or no config group."""
    return not override.is_sweep_override() and (
        isinstance(override.value(), dict) or not repo.group_exists(override.key_or_group)
    )


def _files_signature(path: str) -> tuple | None:
    """(relative name, size, mtime_ns) of every config file (``*.yaml``, ``*.yml``) under a file
    source's folder; None (keep nothing) for a folder of more than :data:`MAX_FILES` files, which
    would be walked again at every compose."""
    root = Path(path)
    if not root.is_dir():
        return ()
    out, seen = [], 0
    for dirpath, dirnames, filenames in os.walk(root):
        dirnames.sort()
        seen += len(filenames)
        if seen > MAX_FILES:
            return None
        for name in sorted(filenames):
            if not name.endswith((".yaml", ".yml")):
                continue
            p = os.path.join(dirpath, name)
            try:
                st = os.stat(p)
            except OSError:
                continue
            out.append((os.path.relpath(p, root), st.st_size, st.st_mtime_ns))
    return tuple(out)


def _store_signature() -> tuple:
    """(path, id of the node) of every entry of Hydra's ConfigStore (structured configs can be
    stored at any time)."""
    from hydra.core.config_store import ConfigStore

    out = []
    stack = [("", ConfigStore.instance().repo)]
    while stack:
        prefix, tree = stack.pop()
        for name in sorted(tree):
            node = tree[name]
            if isinstance(node, dict):
                stack.append((f"{prefix}/{name}", node))
            else:
                out.append((f"{prefix}/{name}", id(node)))
    return tuple(sorted(out))


def _sources_key(repo) -> tuple | None:
    """What the search path's sources hold; None where a folder is too large to watch."""
    key = []
    for src in repo.get_sources():
        if src.scheme() == "file":
            content = _files_signature(src.path)
            if content is None:
                return None
        elif src.scheme() == "structured":
            content = _store_signature()
        else:  # pkg://: files of an installed package
            content = ()
        key.append((src.provider, src.scheme(), src.path, content))
    return tuple(key)


def _create_defaults_list(repo, config_name, overrides_list, prepend_hydra, skip_missing):
    def build():
        return _ORIG["create_defaults_list"](
            repo=repo,
            config_name=config_name,
            overrides_list=overrides_list,
            prepend_hydra=prepend_hydra,
            skip_missing=skip_missing,
        )

    sources = _sources_key(repo)
    if sources is None:
        _STATS["unkept"] += 1
        return build()
    values, rest = [], []
    for o in overrides_list:
        (values if _is_value_override(repo, o) else rest).append(o)
    groups = tuple(o.input_line for o in rest)
    key = (sources, config_name, bool(prepend_hydra), bool(skip_missing), groups)
    with _LOCK:
        kept = _DEFAULTS.get(key)
    if kept is None:
        _STATS["misses"] += 1
        kept = build()
        with _LOCK:
            while len(_DEFAULTS) >= MAX_ENTRIES:
                old = _DEFAULTS.pop(next(iter(_DEFAULTS)))
                _MERGED.pop(id(old.defaults), None)
            _DEFAULTS[key] = kept
            _MERGED[id(kept.defaults)] = (kept.defaults, None)  # merged at its first compose
    else:
        _STATS["hits"] += 1
    return dataclasses.replace(kept, config_overrides=values)


def _compose_config_from_defaults_list(self, defaults, repo):
    with _LOCK:
        kept = _MERGED.get(id(defaults))
    if kept is None or kept[0] is not defaults:  # a defaults list not kept here
        return _ORIG["compose"](self, defaults=defaults, repo=repo)
    if kept[1] is not None:
        return copy.deepcopy(kept[1])
    cfg = _ORIG["compose"](self, defaults=defaults, repo=repo)
    with _LOCK:
        if id(defaults) in _MERGED:  # not dropped meanwhile
            _MERGED[id(defaults)] = (defaults, copy.deepcopy(cfg))
    return cfg


# the parameters of the two Hydra functions patched (hydra-core 1.3); another form: no patch
_EXPECTED = {
    "create_defaults_list": [
        "repo",
        "config_name",
        "overrides_list",
        "prepend_hydra",
        "skip_missing",
    ],
    "compose": ["self", "defaults", "repo"],
}


def install() -> bool:
    """Patch Hydra's defaults-list creation and merge with the kept forms (idempotent). Returns
    whether they are patched: not where Hydra's functions are not the form this was written
    for (then Hydra composes as it does)."""
    import inspect

    from hydra._internal import config_loader_impl as cli

    with _LOCK:
        if _ORIG:
            return True
        found = {
            "create_defaults_list": getattr(cli, "create_defaults_list", None),
            "compose": getattr(cli.ConfigLoaderImpl, "_compose_config_from_defaults_list", None),
        }
        for name, fn in found.items():
            if fn is None or list(inspect.signature(fn).parameters) != _EXPECTED[name]:
                return False
        _ORIG["create_defaults_list"] = cli.create_defaults_list
        _ORIG["compose"] = cli.ConfigLoaderImpl._compose_config_from_defaults_list
        cli.create_defaults_list = _create_defaults_list
        cli.ConfigLoaderImpl._compose_config_from_defaults_list = _compose_config_from_defaults_list
        return True


def uninstall() -> None:
    """Restore Hydra's functions and forget every kept entry."""
    from hydra._internal import config_loader_impl as cli

    with _LOCK:
        if not _ORIG:
            return
        cli.create_defaults_list = _ORIG.pop("create_defaults_list")
        cli.ConfigLoaderImpl._compose_config_from_defaults_list = _ORIG.pop("compose")
        _DEFAULTS.clear()
        _MERGED.clear()


def stats() -> dict:
    return dict(_STATS, entries=len(_DEFAULTS))
