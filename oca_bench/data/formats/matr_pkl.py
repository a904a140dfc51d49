"""2D3D-MATR's preprocessed benchmark read as pairs (docs/reference.md M1.1).

Layout: ``<root>/metadata/{train,val,test}.pkl`` (RGB-D v2) or ``{subset}-full.pkl`` (7-Scenes),
each a pickled list of dicts with ``scene_name``, ``image_file``, ``depth_file``, ``cloud_file``
(paths relative to ``<root>/data``), ``overlap`` and ``cloud_to_image`` (4x4, cloud -> camera);
``<root>/data/<scene_name>/camera-intrinsics.txt`` (3x3). Depth PNGs are millimetres; clouds are
``.npy`` (N, 3). The records returned use the schema of :mod:`oca_bench.data.pairs`, so
:class:`~oca_bench.data.pair_dataset.PairDataset` serves the official pairs unchanged.

2D3D-MATR ships two datasets in this layout (:data:`MATR_DATASETS`) and filters their metadata
differently (docs/reference.md M0 and M1.2): 7-Scenes keeps the pairs with ``overlap >= 0.5``,
RGB-D V2 keeps all. ``overlap_threshold(value, dataset)`` is that rule for the config value
``auto`` (conf/data/matr_pkl.yaml's default); any other value is used as it is.

The metadata files are pickles, read with a restricted unpickler (:func:`load_metadata`): it
rebuilds numpy arrays, dtypes and scalars and builtin containers / scalars only, and refuses
any other global (a function such as ``os.system`` that a planted ``__reduce__`` names) with an
:class:`~.errors.UnsafePickleError` naming the file and the global, before anything runs.

Each pair's cloud is checked when the metadata is read (:func:`check_cloud`, once per file):
one that cannot be read, is empty or holds nan / inf (reason ``non_finite``) is a counted,
logged skip of its pairs under ``on_bad_frame: skip`` and a :class:`~.errors.DatasetError`
naming the file under ``raise``.
"""

from __future__ import annotations

import codecs
import collections
import pickle
from pathlib import Path
from typing import BinaryIO

import numpy as np

from oca_bench.data.errors import (
    DatasetError,
    EmptyFragmentError,
    MissingFileError,
    NonFiniteError,
    ParseError,
    SkipCounter,
    UnsafePickleError,
    handle,
)
from oca_bench.data.frames import FrameRef, check_pose, read_K_file

FIELDS = ("scene_name", "image_file", "depth_file", "cloud_file", "overlap", "cloud_to_image")
# 2D3D-MATR's own metadata filter per dataset (docs/reference.md M0, its config.py:35): what the
# value ``auto`` of ``pairs.overlap_threshold`` stands for
OVERLAP_THRESHOLDS = {"seven_scenes": 0.5, "rgbd_v2": None}
MATR_DATASETS = tuple(OVERLAP_THRESHOLDS)  # the datasets 2D3D-MATR ships preprocessed
AUTO = "auto"


def overlap_threshold(value: float | str | None, dataset: str) -> float | None:
    """The metadata overlap filter: ``value``, or for ``"auto"`` 2D3D-MATR's own for
    ``dataset`` (:data:`OVERLAP_THRESHOLDS`: 0.5 for seven_scenes, None for rgbd_v2)."""
    if value != AUTO:
        return value
    if dataset not in OVERLAP_THRESHOLDS:
        raise ValueError(
            f"overlap_threshold=auto: 2D3D-MATR has no filter for dataset {dataset!r} "
            f"(it ships {', '.join(MATR_DATASETS)})"
        )
    return OVERLAP_THRESHOLDS[dataset]


def _allowed_globals() -> dict[tuple[str, str], object]:
    """(module, name) -> object of every global the metadata's pickles may name: numpy's array,
    dtype and scalar rebuilders (under numpy 1's ``numpy.core`` and numpy 2's ``numpy._core``
    names), plain builtin types, ``collections.OrderedDict`` and ``_codecs.encode`` (bytes in
    protocols 0-2)."""
    try:  # numpy >= 2
        from numpy._core import multiarray, numeric
    except ImportError:  # pragma: no cover - numpy 1
        from numpy.core import multiarray, numeric
    out: dict[tuple[str, str], object] = {("numpy", "ndarray"): np.ndarray}
    out[("numpy", "dtype")] = np.dtype
    for core in ("numpy.core", "numpy._core"):
        out[(f"{core}.multiarray", "_reconstruct")] = multiarray._reconstruct
        out[(f"{core}.multiarray", "scalar")] = multiarray.scalar
        out[(f"{core}.numeric", "_frombuffer")] = numeric._frombuffer
    plain = (list, dict, tuple, set, frozenset, bytearray, bytes, str, int, float, complex, bool)
    for t in (*plain, slice, range):
        out[("builtins", t.__name__)] = t
    out[("collections", "OrderedDict")] = collections.OrderedDict
    out[("_codecs", "encode")] = codecs.encode
    return out


ALLOWED_GLOBALS = _allowed_globals()


class RestrictedUnpickler(pickle.Unpickler):
    """An unpickler that resolves only :data:`ALLOWED_GLOBALS`; any other global is an
    :class:`UnsafePickleError` naming ``path`` and the global (nothing of it is imported)."""

    def __init__(self, file: BinaryIO, path: str | Path):
        super().__init__(file)
        self.path = path

    def find_class(self, module: str, name: str):
        module = "builtins" if module == "__builtin__" else module  # protocols 0-2
        obj = ALLOWED_GLOBALS.get((module, name))
        if obj is None:
            raise UnsafePickleError(
                self.path,
                f"refused to unpickle global {module}.{name} (2D3D-MATR metadata may hold only "
                "numpy arrays and builtin types)",
            )
        return obj


def load_metadata(path: str | Path):
    """The object pickled in ``path``, read with :class:`RestrictedUnpickler`. An
    :class:`UnsafePickleError` for a refused global, a :class:`ParseError` if it does not
    unpickle."""
    try:
        with open(path, "rb") as f:
            return RestrictedUnpickler(f, path).load()
    except UnsafePickleError:
        raise
    except Exception as e:  # noqa: BLE001 - any unpickling failure is a corrupt file
        raise ParseError(path, f"cannot be unpickled ({type(e).__name__}: {e})") from e


def check_cloud(path: str | Path) -> None:
    """Raises unless the ``.npy`` at ``path`` is an (N > 0, >= 3) array of finite numbers: a
    :class:`ParseError` (unreadable), :class:`EmptyFragmentError` (bad shape) or
    :class:`NonFiniteError` (nan / inf in its first three columns), each naming the file."""
    try:
        pts = np.load(path, allow_pickle=False)
    except Exception as e:  # noqa: BLE001 - any failure to load is a corrupt file
        raise ParseError(path, f"point cloud cannot be read ({type(e).__name__}: {e})") from e
    if not isinstance(pts, np.ndarray) or pts.dtype.kind not in "fiu":
        raise ParseError(path, "point cloud is not a numeric array")
    if pts.ndim != 2 or pts.shape[1] < 3 or len(pts) == 0:
        raise EmptyFragmentError(path, f"point cloud has shape {pts.shape}, expected (N>0, 3)")
    bad = int(np.count_nonzero(~np.isfinite(pts[:, :3])))
    if bad:
        raise NonFiniteError(path, f"point cloud holds {bad} nan/inf coordinates")


def _check_cloud_once(path: Path, checked: dict[Path, DatasetError | None]) -> None:
    """:func:`check_cloud` of ``path``, remembered in ``checked`` (pairs share clouds)."""
    if path not in checked:
        try:
            check_cloud(path)
            checked[path] = None
        except DatasetError as err:
            checked[path] = err
    if checked[path] is not None:
        raise checked[path]


def metadata_file(root: Path, subset: str) -> Path:
    for name in (f"{subset}.pkl", f"{subset}-full.pkl"):
        p = Path(root) / "metadata" / name
        if p.is_file():
            return p
    raise MissingFileError(
        Path(root) / "metadata" / f"{subset}.pkl", "2D3D-MATR metadata is missing"
    )


def read_records(
    root: str | Path,
    subset: str,
    on_bad_frame: str = "skip",
    skips: SkipCounter | None = None,
    overlap_threshold: float | None = None,
) -> list[dict]:
    """Pair records of one metadata subset (``train`` / ``val`` / ``test`` / ``trainval``)."""
    if isinstance(overlap_threshold, str):  # "auto": resolved by the caller, who knows the dataset
        raise ValueError(
            f"overlap_threshold={overlap_threshold!r}: expected a number or None "
            "(resolve 'auto' with oca_bench.data.formats.matr_pkl.overlap_threshold(value, "
            "dataset))"
        )
    root = Path(root)
    path = metadata_file(root, subset)
    entries = load_metadata(path)
    if not isinstance(entries, list):
        raise ParseError(path, f"holds a {type(entries).__name__}, expected a list of dicts")
    K_cache: dict[str, np.ndarray] = {}
    checked: dict[Path, DatasetError | None] = {}
    records = []
    for n, e in enumerate(entries):
        try:
            if not isinstance(e, dict) or any(k not in e for k in FIELDS):
                missing = [k for k in FIELDS if not isinstance(e, dict) or k not in e]
                raise ParseError(path, f"entry {n} lacks {missing}")
            scene = str(e["scene_name"])
            if scene not in K_cache:
                K_cache[scene] = read_K_file(root / "data" / scene / "camera-intrinsics.txt")
            T = check_pose(np.asarray(e["cloud_to_image"], np.float64), f"{path} entry {n}")
            overlap = float(e["overlap"])
            if overlap_threshold is not None and overlap < overlap_threshold:
                continue
            for key in ("image_file", "depth_file", "cloud_file"):
                if not (root / "data" / e[key]).is_file():
                    raise MissingFileError(root / "data" / e[key], f"{key} of entry {n} is missing")
            _check_cloud_once(root / "data" / e["cloud_file"], checked)
        except DatasetError as err:
            handle(err, on_bad_frame, skips)
            continue
        image_id = Path(e["image_file"]).stem
        cloud_id = Path(e["cloud_file"]).stem
        ref = FrameRef(
            frame_id=image_id,
            rgb_path=str(root / "data" / e["image_file"]),
            depth_path=str(root / "data" / e["depth_file"]),
            K=K_cache[scene],
            T_world_cam=np.eye(4),
            depth_scale=1000.0,
            depth_invalid=(0, 65535),
        )
        records.append(
            {
                "split": subset,
                "scene": scene,
                "sequence": scene,
                "pair_id": f"{scene}_{image_id}_{cloud_id}".replace("/", "-"),
                "image": ref.to_dict(),
                "cloud_file": str(root / "data" / e["cloud_file"]),
                "T_cam_cloud": T.tolist(),
                "overlap": overlap,
            }
        )
    return records


def read_splits(
    root: str | Path,
    split_protocol: str = "official",
    on_bad_frame: str = "skip",
    skips: SkipCounter | None = None,
    overlap_threshold: float | None = None,
    finetune_ratio: int = 10,
) -> dict[str, list[dict]]:
    """``{"train", "val", "test"}`` records: the metadata's own splits (``official``), for
    ``all`` every pair of the three in test (train and val empty: a zero-shot target), or for
    ``finetune`` each scene's test pairs cut 1 : ``finetune_ratio`` in file order."""
    kw = dict(on_bad_frame=on_bad_frame, skips=skips, overlap_threshold=overlap_threshold)
    if split_protocol == "official":
        return {s: read_records(root, s, **kw) for s in ("train", "val", "test")}
    if split_protocol == "all":
        recs = [r for s in ("train", "val", "test") for r in read_records(root, s, **kw)]
        return {"train": [], "val": [], "test": [{**r, "split": "test"} for r in recs]}
    if split_protocol != "finetune":
        raise ValueError(
            f"split protocol must be official, finetune or all, got {split_protocol!r}"
        )
    test = read_records(root, "test", **kw)
    by_scene: dict[str, list[dict]] = {}
    for r in test:
        by_scene.setdefault(r["scene"], []).append(r)
    out = {"train": [], "val": [], "test": []}
    for recs in by_scene.values():
        k = int(round(len(recs) / (finetune_ratio + 1)))
        out["train"] += [{**r, "split": "train"} for r in recs[:k]]
        out["test"] += recs[k:]
    out["val"] = [{**r, "split": "val"} for r in out["train"]]
    return out
