"""The package's Hydra config composed outside a Hydra app: :func:`compose`."""

from __future__ import annotations

from collections.abc import Iterable

from omegaconf import DictConfig

from oca_bench import CONF_DIR
from oca_bench.config import compose_cache


def compose(
    overrides: Iterable[str] = (), config_name: str = "config", *, app_search_path: bool = False
) -> DictConfig:
    """``config_name`` with ``overrides``, composed (unresolved) with Hydra's compose API from
    :data:`oca_bench.CONF_DIR`. It clears Hydra's global state first (not for use inside a
    running Hydra app), unless ``app_search_path``: then, inside a running Hydra app, it composes
    with that app's search path (its config dir and ``hydra.searchpath`` additions) and leaves
    the app's state alone; outside one, as without it."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    compose_cache.install()
    overrides = list(overrides)
    if app_search_path and GlobalHydra.instance().is_initialized():
        return hydra_compose(config_name, overrides=overrides)
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return hydra_compose(config_name, overrides=overrides)
