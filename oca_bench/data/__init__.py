"""Data layer: raw-format readers, synthetic scenes, 2D3D-MATR-style pairs, datasets and collate.

``frames`` (the ``Frame`` record and the dispatch to ``formats/``: one reader per raw dataset
and 2D3D-MATR's preprocessed pairs), ``synthetic/`` (the generator), ``pairs`` (fragments,
overlap, splits, the pair index cache), ``pair_dataset`` (PairDataset), ``collate``
(PyramidCollate, calibrate_neighbors), ``build`` (build_pair_datasets, the data settings),
``point_pyramid``, ``sample``, ``texture``, ``fingerprint``, ``names``, ``errors`` and
``download`` (``python -m oca_bench.data.download``).
"""

from __future__ import annotations

from oca_bench.data.errors import (
    CorruptImageError,
    DatasetError,
    EmptyFragmentError,
    ImageSizeError,
    InvalidPoseError,
    MissingFileError,
    ParseError,
    SkipCounter,
)

_FRAMES = ("FORMATS", "Frame", "list_sequences", "read_sequence")

__all__ = [
    "FORMATS",
    "CorruptImageError",
    "DatasetError",
    "EmptyFragmentError",
    "Frame",
    "ImageSizeError",
    "InvalidPoseError",
    "MissingFileError",
    "ParseError",
    "SkipCounter",
    "list_sequences",
    "read_sequence",
]


def __getattr__(name: str):
    """The readers' names from :mod:`oca_bench.data.frames`, imported on first use: the light
    modules of the package (``names``, ``errors``: read by the config schema) stay light."""
    if name in _FRAMES:
        from oca_bench.data import frames

        return getattr(frames, name)
    raise AttributeError(f"module 'oca_bench.data' has no attribute {name!r}")
