"""The baseline adapter: how a baseline changes the shared I2P skeleton (2D3D-MATR).

Every baseline of the OCA paper is 2D3D-MATR plus a module at one of a few places. The skeleton
(`oca_bench.models.skeleton.I2PSkeleton`) calls the hooks of one `BaselineAdapter` at those places;
every hook of this base class changes nothing, so the base class *is* Matr.

Hook order in one forward pass (``out`` is the skeleton's running dict, see below):

1. ``fine_features(out) -> out`` after both backbones. Keys to read/replace:
   ``"img_feats_f"`` (1, C_f, H, W) and ``"pcd_feats_f"`` (N, C_f) (unnormalised).
2. ``coarse_features(out) -> out`` after the fusion transformer and the image pyramid, before OCA
   and before L2 normalisation. Keys to read/replace: ``"img_feats_c"`` (N_img_nodes, c) (all
   pyramid levels concatenated, level 0 first) and ``"pcd_feats_c"`` (N_pcd_nodes, c).
3. (the skeleton applies OCA, if set, and L2-normalises ->
   ``"img_feats_c_norm"``, ``"pcd_feats_c_norm"``)
4. ``coarse_distance(img_c_norm, pcd_c_norm, out) -> (N_img_nodes, N_pcd_nodes)`` feature distance
   over ALL nodes; used by BOTH the coarse circle loss and the coarse matcher.
5. ``coarse_matcher(dist, img_mask, pcd_mask, out) -> (img_idx, pcd_idx, scores) | None``
   (inference only). ``img_mask`` (N_img_nodes,) / ``pcd_mask`` (N_pcd_nodes,) bool node validity;
   returned indices are global node ids (int64, (K,)), scores (K,) float, higher = better.
   ``None`` = the skeleton's default mutual top-k with threshold and the 96-pair fallback.
6. ``extra_losses(out, batch) -> dict[str, Tensor]`` (training and validation): scalar tensors added
   to the total loss, each logged under its name.

What ``out`` holds when a hook runs (everything computed so far; read freely, add your own keys
with a prefix such as ``"bridge/..."``):

- ``"image"`` (1, C_in, H, W) the network input (grey or RGB, mean-subtracted)
- ``"img_feats_f"`` (1, C_f, H, W), ``"pcd_feats_f"`` (N, C_f) fine backbone features
- ``"img_feats_backbone_c"`` (1, C_img_c, H/8, W/8), ``"pcd_feats_backbone_c"`` (Nc, C_pcd_c)
- ``"img_tokens"`` (Gh*Gw, c), ``"pcd_tokens"`` (Nc, c): transformer outputs (after out_proj)
- ``"img_levels"``: list of (1, c, Gh/2^l, Gw/2^l) pyramid maps, level 0 = the Gh x Gw grid
- ``"img_level_offsets"``: list[int] node-id offset of each level;
  ``"img_node_level"`` (N_img_nodes,) int64 level of each image node
- ``"pcd_nodes"`` (Nc, 3) coarse point nodes (cloud frame), ``"points_f"`` (N, 3) fine points
- ``"img_node_mask"`` (N_img_nodes,) bool (a patch has a pixel with depth),
  ``"pcd_node_mask"`` (Nc,) bool (node has > 5 points);
  ``"pcd_patch_idx"`` (Nc, k) int64 point ids padded with N, ``"pcd_patch_mask"`` (Nc, k) bool
  (k = points_per_patch, 128 at paper scale), ``"pcd_node_size"`` (Nc,) assigned points;
  ``"img_patches"``: per level (N_l, P_l) int64 flat pixel ids v * W + u of each image node
- after step 3: ``"img_feats_c_norm"``, ``"pcd_feats_c_norm"``; after step 4: ``"coarse_dist"``
- in training/validation also ``"gt_node_img"``, ``"gt_node_pcd"``, ``"gt_node_overlap_min"``,
  ``"gt_node_overlap_max"`` (K_gt,) GT node pairs (global ids) and their overlaps.

Constructor: ``build_adapter(name, **kwargs)`` passes the skeleton's sizes ``fine_dim`` (C_f),
``coarse_dim`` (c), ``coarse_grid`` ((Gh, Gw) of level 0), ``num_levels`` and the config's
baseline kwargs (``adapter:`` of ``conf/baseline/<name>.yaml``). A subclass takes its own keyword
arguments and forwards the rest::

    class MyAdapter(BaselineAdapter):
        name, label, schedule = "my", "My method", "one_stage"
        def __init__(self, my_weight: float = 1.0, **dims):
            super().__init__(**dims)
            self.head = nn.Linear(self.coarse_dim, self.coarse_dim)

Two-stage baselines (``schedule = "two_stage"``): the experiment starts their stage 2 from
Matr's own pretraining stage (``oca_bench.run.stages.load_parent_weights``: only the adapter's
tensors, ``model.adapter.*``, start fresh). The skeleton calls the hooks only while the adapter
is ``active`` (``set_active``); when inactive the base-class defaults (Matr) are used.

The registry is the one source of a baseline's identity: its class attributes ``name`` (the
registry key, equal to the stem of its ``conf/baseline/<name>.yaml``, which holds only the
adapter's keyword arguments), ``label`` (table rows, MLflow tags), ``schedule`` and ``note`` (a
caveat for the table footer, e.g. LDF-I2P's proxy). Adapters come from two places:

- the modules of this package, one per baseline (``<name>.py``), imported on demand;
- the entry point group ``oca_bench.baselines`` of any installed distribution: entry point name
  = the baseline's name, value ``module:Class`` or ``module`` (every adapter class the module
  defines is registered), e.g. in a ``pyproject.toml``::

      [project.entry-points."oca_bench.baselines"]
      my = "my_package.my_adapter:MyAdapter"

  (its YAML goes in ``<your conf>/baseline/my.yaml``, found with
  ``hydra.searchpath=[file:///path/to/your/conf]`` or ``[pkg://my_package.conf]``).
"""

from __future__ import annotations

import importlib
import importlib.util
import pkgutil
import re
from importlib import metadata
from types import ModuleType

import torch
from torch import nn

SCHEDULES = ("one_stage", "two_stage")


class BaselineAdapter(nn.Module):
    """Hooks a baseline uses to change the shared skeleton; every default changes nothing (Matr)."""

    name: str = "matr"  # registry key = conf/baseline/<name>.yaml = MLflow tag oca_bench.baseline
    label: str = "Matr"  # the table rows' label ("Flow-I2P" -> "Flow-I2P+OCA")
    schedule: str = "one_stage"  # SCHEDULES: two_stage = stage 2 starts from Matr's pretraining
    note: str | None = None  # a caveat the table footer prints ("Note: <label>: <note>")

    def __init__(
        self,
        fine_dim: int = 128,
        coarse_dim: int = 256,
        coarse_grid: tuple[int, int] | list[int] = (24, 32),
        num_levels: int = 3,
    ) -> None:
        super().__init__()
        if self.schedule not in SCHEDULES:
            raise ValueError(
                f"{type(self).__name__}.schedule={self.schedule!r}; expected one of {SCHEDULES}"
            )
        self.fine_dim = int(fine_dim)
        self.coarse_dim = int(coarse_dim)
        self.coarse_grid = (int(coarse_grid[0]), int(coarse_grid[1]))
        self.num_levels = int(num_levels)
        self.active = True

    def set_active(self, active: bool) -> BaselineAdapter:
        """Switch the baseline's changes on/off (off = plain Matr); returns self."""
        self.active = bool(active)
        return self

    # ------------------------------------------------------------------ hooks (defaults = Matr)

    def fine_features(self, out: dict) -> dict:
        """After the backbones: may replace ``out["img_feats_f"]`` / ``out["pcd_feats_f"]``."""
        return out

    def coarse_features(self, out: dict) -> dict:
        """After transformer + pyramid, before OCA / L2 norm.

        May replace ``out["img_feats_c"]`` (N_img_nodes, c) / ``out["pcd_feats_c"]`` (Nc, c).
        """
        return out

    def coarse_distance(
        self, img_c_norm: torch.Tensor, pcd_c_norm: torch.Tensor, out: dict
    ) -> torch.Tensor:
        """(Ni, c), (Nc, c) L2-normalised features -> (Ni, Nc) distance sqrt(2 - 2 cos + 1e-8)."""
        cos = img_c_norm @ pcd_c_norm.t()
        return torch.sqrt(torch.clamp(2.0 - 2.0 * cos, min=0.0) + 1e-8)

    def coarse_matcher(
        self,
        dist: torch.Tensor,
        img_mask: torch.Tensor,
        pcd_mask: torch.Tensor,
        out: dict,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None:
        """Return (img_idx, pcd_idx, scores) global node ids, or None for the default matcher."""
        return None

    def extra_losses(self, out: dict, batch: dict) -> dict[str, torch.Tensor]:
        """Extra scalar loss terms added to the total (name -> tensor)."""
        return {}

    def extra_repr(self) -> str:
        return (
            f"name={self.name!r}, schedule={self.schedule!r}, active={self.active}, "
            f"fine_dim={self.fine_dim}, coarse_dim={self.coarse_dim}, "
            f"coarse_grid={self.coarse_grid}"
        )


# ----------------------------------------------------------------------------- registry

ENTRY_POINT_GROUP = "oca_bench.baselines"
NAME_PATTERN = re.compile(r"[a-z][a-z0-9_]*")  # a config stem, an MLflow tag, a stage-key part

_NOT_ADAPTERS = {"base", "common"}  # modules of this package that hold no baseline
_REGISTRY: dict[str, type[BaselineAdapter]] = {}
_LOADED_ENTRY_POINTS: set[str] = set()


def check_adapter_class(cls: type) -> None:
    """ValueError / TypeError unless ``cls`` is a BaselineAdapter subclass with a valid ``name``
    (lower-case identifier), ``label`` (non-empty), ``schedule`` (SCHEDULES) and ``note``
    (None or non-empty text)."""
    if not (isinstance(cls, type) and issubclass(cls, BaselineAdapter)):
        raise TypeError(f"a baseline adapter must be a BaselineAdapter subclass, got {cls!r}")
    where = f"{cls.__module__}.{cls.__qualname__}"
    if not isinstance(cls.name, str) or not NAME_PATTERN.fullmatch(cls.name):
        raise ValueError(f"{where}.name={cls.name!r}: expected a lower-case identifier")
    if not isinstance(cls.label, str) or not cls.label.strip():
        raise ValueError(f"{where}.label={cls.label!r}: expected a non-empty string")
    if cls.schedule not in SCHEDULES:
        raise ValueError(f"{where}.schedule={cls.schedule!r}; expected one of {SCHEDULES}")
    if cls.note is not None and (not isinstance(cls.note, str) or not cls.note.strip()):
        raise ValueError(f"{where}.note={cls.note!r}: expected None or a non-empty string")


def register_adapter(cls: type[BaselineAdapter]) -> type[BaselineAdapter]:
    """Class decorator: make ``cls`` buildable by ``build_adapter(cls.name)``."""
    check_adapter_class(cls)
    other = _REGISTRY.get(cls.name)
    if other is not None and other is not cls and other.__qualname__ != cls.__qualname__:
        raise ValueError(f"baseline name {cls.name!r} registered twice: {other} and {cls}")
    _REGISTRY[cls.name] = cls
    return cls


def _register_module(module: ModuleType) -> list[str]:
    """Register every adapter class ``module`` defines with a ``name`` of its own (a subclass
    that inherits its parent's name is a helper, not a baseline); returns their names."""
    names = []
    for obj in list(vars(module).values()):
        if (
            isinstance(obj, type)
            and issubclass(obj, BaselineAdapter)
            and obj is not BaselineAdapter
            and obj.__module__ == module.__name__
            and "name" in vars(obj)
        ):
            register_adapter(obj)
            names.append(obj.name)
    return names


def _builtin_modules(name: str | None = None) -> list[str]:
    """Module names of the built-in adapters (``oca_bench/models/baselines/<name>.py``)."""
    if name is not None:
        if not NAME_PATTERN.fullmatch(name) or name in _NOT_ADAPTERS:
            return []
        found = importlib.util.find_spec(f"{__package__}.{name}") is not None
        return [f"{__package__}.{name}"] if found else []
    pkg = importlib.import_module(__package__)
    names = [m.name for m in pkgutil.iter_modules(pkg.__path__) if m.name not in _NOT_ADAPTERS]
    return [f"{__package__}.{n}" for n in names]


def _load_entry_point(ep: metadata.EntryPoint) -> None:
    """Import an ``oca_bench.baselines`` entry point (``module:Class`` or ``module``) and
    register its adapter, which must be named like the entry point."""
    if ep.name in _LOADED_ENTRY_POINTS:
        return
    dist = getattr(ep.dist, "name", None) or "?"
    where = f"entry point {ep.name} = {ep.value} (group {ENTRY_POINT_GROUP}, distribution {dist})"
    try:
        obj = ep.load()
    except Exception as err:  # noqa: BLE001 - re-raised with the entry point named
        raise ImportError(f"{where}: cannot be imported: {err}") from err
    try:
        names = [register_adapter(obj).name] if isinstance(obj, type) else _register_module(obj)
    except (TypeError, ValueError) as err:
        raise ImportError(f"{where}: {err}") from err
    if ep.name not in names:
        raise ImportError(f"{where}: defines no adapter named {ep.name!r} (found: {names})")
    _LOADED_ENTRY_POINTS.add(ep.name)


def _discover(name: str | None = None) -> None:
    """Register the adapter ``name`` (or every adapter): the built-in module of that name, then
    the ``oca_bench.baselines`` entry points of that name (installed packages, or a
    ``*.dist-info/entry_points.txt`` on sys.path)."""
    for module in _builtin_modules(name):
        _register_module(importlib.import_module(module))
    if name is not None and name in _REGISTRY:
        return
    for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
        if name is None or ep.name == name:
            _load_entry_point(ep)


def available_adapters() -> list[str]:
    """Names of every registered adapter (built-in and entry points), sorted."""
    _discover()
    return sorted(_REGISTRY)


def adapter_class(name: str) -> type[BaselineAdapter]:
    """The adapter class registered under ``name`` (imports its module on demand): the one
    source of a baseline's ``label``, ``schedule`` and ``note``."""
    if name not in _REGISTRY:
        _discover(name)
    if name not in _REGISTRY:
        raise KeyError(
            f"unknown baseline {name!r}: no adapter with that name in oca_bench/models/baselines/ "
            f"or in the entry point group {ENTRY_POINT_GROUP!r} (available: {available_adapters()})"
        )
    return _REGISTRY[name]


def build_adapter(name: str, **kwargs) -> BaselineAdapter:
    """Build the registered adapter ``name`` (see :func:`available_adapters`) with ``kwargs``.

    ``kwargs`` = the skeleton's sizes (fine_dim, coarse_dim, coarse_grid, num_levels) plus the
    baseline's own keyword arguments from ``conf/baseline/<name>.yaml`` (``adapter:`` section).
    """
    cls = adapter_class(name)
    try:
        return cls(**kwargs)
    except TypeError as err:
        raise TypeError(f"building baseline adapter {name!r} ({cls.__qualname__}): {err}") from err
