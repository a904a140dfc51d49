"""Which dataset a data config reads (its identity) and how its files are laid out (its format).

A data config (``conf/data/*.yaml``) names both: ``dataset`` is WHICH dataset it is, one of
:data:`DATASETS`, the name runs are tagged with (``oca_bench.target``, ``oca_bench.source``),
run names and MLflow dataset inputs use and the paper's tables filter on; ``format`` is the
reader, one of :data:`DATA_FORMATS`: a raw reader (:data:`oca_bench.data.frames.FORMATS`, each
named after its dataset) or ``matr_pkl`` (2D3D-MATR's preprocessed pairs of 7-Scenes or
RGB-D V2). A synthetic config (``synthetic: true``) writes and reads one of the raw formats and
is, by default, the dataset that format emulates (``dataset: ${.format}``).

- ``dataset_name(data) -> str``: the dataset of a data config or of the ``data`` part of a data
  identity (:meth:`oca_bench.run.data_roles.DataRoles.identity`), which leaves ``dataset`` out
  where it equals ``format`` (so the raw and synthetic configs keep the keys they had).
"""

from __future__ import annotations

from collections.abc import Mapping

from oca_bench.data.frames import FORMATS

DATASETS = tuple(FORMATS)  # seven_scenes, tum, scannet, rgbd_v2: the raw formats' datasets
DATA_FORMATS = (*FORMATS, "matr_pkl")  # the raw readers and 2D3D-MATR's pickled pairs
# a data config's split_protocol: a reader's split (oca_bench.data.pairs; matr_pkl: official,
# finetune or all; all = every pair in the test split, for a target never trained on) or auto
# (the experiment decides: oca_bench.run.data_roles.DataRoles.split_protocol)
SPLIT_PROTOCOLS = ("official", "temporal", "finetune", "all", "auto")
AUTO_SPLIT = "auto"
PAIR_SPLITS = tuple(p for p in SPLIT_PROTOCOLS if p != AUTO_SPLIT)  # the splits readers make


def dataset_name(data: Mapping) -> str:
    """``data["dataset"]``, or ``data["format"]`` where a data identity left the dataset out
    (it equals the format there)."""
    return str(data["dataset"] if data.get("dataset") is not None else data["format"])


def implied_dataset(data: Mapping) -> bool:
    """Whether ``data``'s dataset goes without saying: it equals its format (a raw reader's
    dataset, or the one a synthetic config emulates)."""
    return data.get("dataset") == data.get("format")


__all__ = [
    "AUTO_SPLIT",
    "DATASETS",
    "DATA_FORMATS",
    "PAIR_SPLITS",
    "SPLIT_PROTOCOLS",
    "dataset_name",
    "implied_dataset",
]
