"""Config options: which ``conf/<group>/<name>.yaml`` files exist and what one holds.

- ``available(group) -> list[str]``: the option names of a group, sorted.
- ``load_option(group, name, composed=None) -> dict``: one option's content, resolved; the
  composed node itself when it is that option (so command-line overrides such as
  ``baseline.adapter.tau=0.3`` apply).

Options are looked up in the package's own ``conf/`` (:data:`oca_bench.CONF_DIR`).
"""

from __future__ import annotations

from typing import Any

from omegaconf import DictConfig, OmegaConf

from oca_bench import CONF_DIR


class UsageError(ValueError):
    """A bad value, unknown key or unknown choice; ``str()`` is the one-line message."""


def plain(node) -> Any:
    """A DictConfig / ListConfig as plain, resolved containers; anything else unchanged."""
    return OmegaConf.to_container(node, resolve=True) if OmegaConf.is_config(node) else node


def available(group: str) -> list[str]:
    """Options of a config group: the stems of ``conf/<group>/*.yaml``."""
    return sorted(p.stem for p in (CONF_DIR / group).glob("*.yaml"))


def load_option(group: str, name: str, composed: DictConfig | None = None) -> dict:
    """Content of ``conf/<group>/<name>.yaml``; the composed node when it is that option."""
    if composed is not None and composed.get("name") == name:
        return plain(composed)
    path = CONF_DIR / group / f"{name}.yaml"
    if not path.is_file():
        raise UsageError(f"unknown {group} {name!r}: no {path} (have {available(group)})")
    return plain(OmegaConf.load(path))


__all__ = ["UsageError", "available", "load_option", "plain"]
