"""Importers of foreign checkpoints into :class:`oca_bench.models.skeleton.I2PSkeleton`.

``IMPORTERS[fmt]`` maps a foreign state dict's key to the skeleton's key (None: no rule
matches). Format ``"matr_official"``: a checkpoint of the authors' 2D3D-MATR code (the model
``MATR2D3D`` of their experiment folders, built on vision3d layers), saved as
``{"model": state_dict, "metadata": ..., ...}`` or as the bare state dict; it fits the skeleton
at ``scale=paper recipe=matr scale.model.grayscale=true`` (the published grey input) or, with the
matching widths, a reduced one. Only names change; every tensor is taken as it is (the layers
compute the same functions with the same parameter layouts: ``tests/test_matr_official.py``).

- :func:`import_state_dict` renames, then checks every key and shape against a target schema
  (a module's ``state_dict()`` or key -> shape); any mismatch raises
  :class:`CheckpointFormatError` (one line: the unmatched keys on either side and the mis-shaped
  keys, the first few of each with their counts).
- :func:`load_foreign_checkpoint` = ``torch.load(weights_only=True)`` + import + strict load.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Mapping

import torch
from torch import nn

SHOWN = 4  # keys named per kind in an error


class CheckpointFormatError(ValueError):
    """A foreign checkpoint that does not fit the target module (one-line message)."""


def _rules(pairs: list[tuple[str, str | Callable[[re.Match], str]]]) -> Callable[[str], str | None]:
    compiled = [(re.compile(p + r"\Z"), r) for p, r in pairs]

    def rename(key: str) -> str | None:
        for pattern, repl in compiled:
            if pattern.match(key):
                return pattern.sub(repl, key)
        return None

    return rename


def _minus_one(template: str) -> Callable[[re.Match], str]:
    """A replacement for vision3d's 1-based names (latent_1, downsample1) -> our 0-based lists."""

    def repl(m: re.Match) -> str:
        return template.format(int(m[1]) - 1, *m.groups()[1:])

    return repl


_PARAM = r"(?:weight|bias)"
_matr_rename = _rules(
    [
        # image backbone (their E7/image_backbone.py ImageBackbone; ConvBlock = .conv/.norm)
        (rf"img_backbone\.encoder1\.(conv|norm)\.({_PARAM})", r"image_backbone.enc1.\1.\2"),
        (
            rf"img_backbone\.encoder([234])\.(\d+)\.(conv1|conv2)\.(conv|norm)\.({_PARAM})",
            r"image_backbone.enc\1.\2.\3.\4.\5",
        ),
        (
            rf"img_backbone\.encoder([234])\.(\d+)\.identity\.(conv|norm)\.({_PARAM})",
            r"image_backbone.enc\1.\2.shortcut.\3.\4",
        ),
        (rf"img_backbone\.decoder([1234])_1\.conv\.({_PARAM})", r"image_backbone.lat\1.\2"),
        (
            rf"img_backbone\.decoder([123])_2\.0\.(conv|norm)\.({_PARAM})",
            r"image_backbone.dec\1.0.\2.\3",
        ),
        (rf"img_backbone\.decoder([123])_2\.1\.conv\.({_PARAM})", r"image_backbone.dec\1.1.\2"),
        (rf"img_backbone\.out_proj\.conv\.({_PARAM})", r"image_backbone.out_proj.\1"),
        # point backbone (KPConv-FPN; GroupNormPackMode = .norm.norm)
        (
            r"pcd_backbone\.encoder(\d_\d)\.(unary1|unary2|conv|norm)\.(.+)",
            r"point_backbone.enc\1.\2.\3",
        ),
        (
            r"pcd_backbone\.encoder(\d_\d)\.unary_shortcut\.(.+)",
            r"point_backbone.enc\1.shortcut.\2",
        ),
        (r"pcd_backbone\.decoder([123])\.(.+)", r"point_backbone.dec\1.\2"),
        (rf"pcd_backbone\.out_proj\.({_PARAM})", r"point_backbone.out_proj.\1"),
        # fusion transformer (vision3d TransformerLayer = attention + output)
        (rf"transformer\.(img|pcd)_emb_proj\.({_PARAM})", r"transformer.\1_pos_proj.\2"),
        (rf"transformer\.(img_in_proj|pcd_in_proj|out_proj)\.({_PARAM})", r"transformer.\1.\2"),
        (
            r"transformer\.transformer\.(\d+)\.attention\.attention\."
            rf"([qkv])_token_layer\.({_PARAM})",
            r"transformer.layers.\1.attention.proj_\2.\3",
        ),
        (
            rf"transformer\.transformer\.(\d+)\.attention\.linear\.({_PARAM})",
            r"transformer.layers.\1.attn_out.\2",
        ),
        (
            rf"transformer\.transformer\.(\d+)\.attention\.norm\.({_PARAM})",
            r"transformer.layers.\1.norm1.\2",
        ),
        (
            rf"transformer\.transformer\.(\d+)\.output\.expand\.({_PARAM})",
            r"transformer.layers.\1.ffn.0.\2",
        ),
        (
            rf"transformer\.transformer\.(\d+)\.output\.squeeze\.({_PARAM})",
            r"transformer.layers.\1.ffn.2.\2",
        ),
        (
            rf"transformer\.transformer\.(\d+)\.output\.norm\.({_PARAM})",
            r"transformer.layers.\1.norm2.\2",
        ),
        # image pyramid after the transformer (their FeaturePyramid)
        (rf"img_pyramid\.latent_([123])\.({_PARAM})", _minus_one("pyramid.heads.{}.{}")),
        (
            rf"img_pyramid\.downsample([12])\.(conv1|conv2)\.(conv|norm)\.({_PARAM})",
            _minus_one("pyramid.down.{}.{}.{}.{}"),
        ),
        (
            rf"img_pyramid\.downsample([12])\.identity\.(conv|norm)\.({_PARAM})",
            _minus_one("pyramid.down.{}.shortcut.{}.{}"),
        ),
    ]
)

IMPORTERS: dict[str, Callable[[str], str | None]] = {"matr_official": _matr_rename}


def _unwrap(state: Mapping) -> Mapping:
    """The state dict inside ``{"model": state_dict, ...}``, without a "module." prefix (DDP)."""
    if "model" in state and isinstance(state["model"], Mapping):
        state = state["model"]
    if state and all(isinstance(k, str) and k.startswith("module.") for k in state):
        state = {k[len("module.") :]: v for k, v in state.items()}
    return state


def _shape(value) -> tuple[int, ...]:
    return tuple(value.shape) if hasattr(value, "shape") else tuple(int(d) for d in value)


def _some(keys: list[str]) -> str:
    shown = ", ".join(keys[:SHOWN])
    return f"{len(keys)} [{shown}{', ...' if len(keys) > SHOWN else ''}]"


def import_state_dict(fmt: str, state: Mapping, target: Mapping | None = None) -> dict:
    """``state`` (a foreign checkpoint or its state dict, in format ``fmt``) renamed to the
    skeleton's keys. With ``target`` (a ``state_dict()`` or key -> shape), every key and shape
    must match both ways, otherwise :class:`CheckpointFormatError`."""
    if fmt not in IMPORTERS:
        raise CheckpointFormatError(
            f"unknown checkpoint format {fmt!r}; known: {sorted(IMPORTERS)}"
        )
    rename = IMPORTERS[fmt]
    state = _unwrap(state)
    out: dict[str, torch.Tensor] = {}
    source: dict[str, str] = {}  # our key -> theirs
    unmatched: list[str] = []
    clashes: list[str] = []
    for key, value in state.items():
        new = rename(key) if isinstance(key, str) else None
        if new is None:
            unmatched.append(str(key))
        elif new in out:
            clashes.append(f"{source[new]}+{key}->{new}")
        else:
            out[new], source[new] = value, key
    missing: list[str] = []
    misshaped: list[str] = []
    if target is not None:
        unmatched += [f"{source[k]}->{k}" for k in out if k not in target]
        missing = [k for k in target if k not in out]
        misshaped = [
            f"{k} {list(_shape(out[k]))} vs {list(_shape(target[k]))}"
            for k in target
            if k in out and _shape(out[k]) != _shape(target[k])
        ]
    parts = []
    if unmatched:
        parts.append(f"unmatched checkpoint keys {_some(unmatched)}")
    if clashes:
        parts.append(f"checkpoint keys mapped twice {_some(clashes)}")
    if missing:
        parts.append(f"missing target keys {_some(missing)}")
    if misshaped:
        parts.append(f"mis-shaped keys (checkpoint vs target) {_some(misshaped)}")
    if parts:
        raise CheckpointFormatError(f"{fmt} checkpoint does not fit: " + "; ".join(parts))
    if target is not None:
        out = {k: out[k] for k in target}  # the target's order
    return out


def load_foreign_checkpoint(path, fmt: str, module: nn.Module) -> nn.Module:
    """Load the foreign checkpoint at ``path`` (format ``fmt``) into ``module`` (an
    ``I2PSkeleton`` of the matching sizes), strictly; returns ``module``."""
    raw = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(raw, Mapping):
        raise CheckpointFormatError(f"{fmt} checkpoint {path}: not a dict but {type(raw).__name__}")
    state = import_state_dict(fmt, raw, target=module.state_dict())
    module.load_state_dict(state, strict=True)
    return module


__all__ = [
    "IMPORTERS",
    "CheckpointFormatError",
    "import_state_dict",
    "load_foreign_checkpoint",
]
