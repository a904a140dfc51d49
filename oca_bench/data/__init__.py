"""Data layer: raw-format readers, synthetic scenes, 2D3D-MATR-style pairs, datasets and collate.

See ``frames`` (readers), ``synthetic`` (generator), ``pairs`` (fragments, overlap, splits,
cache), ``matr_pkl`` (2D3D-MATR's preprocessed pairs) and ``dataset`` (PairDataset,
PyramidCollate, calibrate_neighbors, I2PDataModule, build_pair_datasets).
"""

from .errors import (
    CorruptImageError,
    DatasetError,
    EmptyFragmentError,
    ImageSizeError,
    InvalidPoseError,
    MissingFileError,
    ParseError,
    SkipCounter,
)
from .frames import FORMATS, Frame, list_sequences, read_sequence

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
