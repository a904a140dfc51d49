"""2D3D-MATR-style image / point-cloud pairs from RGB-D sequences, with splits and a disk cache.

Fragments: ``fragment_frames`` (F) consecutive good frames of a sequence, every
``fragment_stride`` frames, are back-projected (depth <= ``max_depth_m``), fused in the
**camera frame of the fragment's first frame** and grid-subsampled to ``fragment_voxel_m``
(voxel barycentres). A fragment with fewer than ``min_fragment_points`` points is an
:class:`EmptyFragmentError`.

Pairs: each fragment is paired with images of the same split segment taken every
``image_stride`` frames within ``max_image_offset`` frames of the fragment's window (the
window's own frames left out when ``exclude_fragment_frames``). **Overlap** of an image with a
fragment = the fraction of the image's valid-depth pixels (sampled every
``overlap_pixel_stride`` pixels in both directions) whose back-projected 3D point lies within
``overlap_radius_m`` of a fragment point, i.e. the part of the visible surface that the
cloud covers. Pairs with overlap >= ``overlap_threshold`` are kept, at most
``max_pairs_per_fragment`` per fragment (evenly spread in time). The ground truth is
``T_cam_cloud = inv(T_world_cam[image]) @ T_world_cam[fragment's first frame]``.

Splits (:func:`split_segments`) cut every sequence into frame ranges ("segments"); fragments and
their images never cross a segment:

- ``official``: with an official sequence split (7-Scenes TrainSplit / TestSplit) train
  sequences give train (first ``1 - val_fraction`` of their frames) and val (the rest), test
  sequences give test. Without one and with >= 3 sequences: sorted sequences, the last
  ``round(0.3 n)`` test, the ``round(0.15 n)`` before them val (n >= 6) or val taken from the tail
  of the train sequences. With 1-2 sequences: frames 0-70 % train, 70-80 % val, 80-100 % test.
- ``temporal`` (any format; meant for one-sequence datasets such as a single 7-Scenes sequence):
  every sequence is cut in time, the first ``train_fraction`` of its frames train (the last
  ``val_fraction`` of those val), the last ``test_fraction`` test (defaults 0.7 / 0.3), with a
  gap of at least ``fragment_frames`` frames before the test part, so no test pair shares a
  frame or a fragment with a training pair and no test fragment is a neighbour of a training
  one. Official split files are ignored.
- ``finetune`` (train : test = 1 : ``finetune_ratio`` = 1 : 10 by pairs): pairs are built over
  whole sequences; per sequence, the earliest ``1 / (finetune_ratio + 1)`` of the pairs (in time
  order) go to train, and test keeps the pairs whose frames (fragment window and image) all come
  after every frame used by train; the pairs in between are dropped (no frame is shared, so
  test is a little under 10x train). val = the train pairs (no held-out data is spent).
  See :func:`finetune_split`.
- ``all`` (a zero-shot target, never trained on): every sequence whole in test; train and val
  are empty. Official split files are ignored.
  In the frame-range cuts of ``official``, ``fragment_frames`` frames are left out before a test
  segment that follows another segment of the same sequence (train / val cuts have no gap: val
  only monitors training).

The pair index (records + build-time skip counts) lives in
``<cache_dir>/pairs-<fmt>-<key>/`` (``index.json`` + ``fragments/*.npy``), ``key`` a SHA-256 of
the format, root, the root's content fingerprint (:mod:`.fingerprint`, its sidecar of large
files' hashes in ``cache_dir``), the split protocol, all parameters and, for a format whose
reader takes options of its own (TUM's ``intrinsics``), those options with their defaults
filled in and the reader's ``READER_VERSION`` (:func:`reader_options`). It is built in a
temporary folder, renamed into place (atomic) under a file lock, and rebuilt when stale or
incomplete (an incomplete one is swapped for the new build: its readers see the same files).

Readers and stale indexes: a process that uses an index holds a shared lock on its
``pairs-<fmt>-<key>.readers.lock`` until it exits (or :func:`release_pair_indexes`), taken
before the index is read. An older index of the same inputs (the data changed) is removed
only under an exclusive lock taken without waiting: one another run is still reading is kept
(logged) and removed by a later build once no process holds it. So a run never loses the
fragments it reads to another run that saw the data change. (Without ``fcntl``, i.e. on
Windows, stale indexes are kept.)

Building it shows a progress bar over the frames read (:func:`progress_bar`; on a terminal only).
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import threading
from collections import deque
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from oca_bench.data.errors import (
    DatasetError,
    EmptyFragmentError,
    SkipCounter,
    check_on_bad_frame,
    handle,
)
from oca_bench.data.fingerprint import fingerprint
from oca_bench.data.frames import (
    Frame,
    FrameRef,
    format_module,
    iter_frames,
    list_sequences,
    load_frame,
)
from oca_bench.data.names import PAIR_SPLITS
from oca_bench.data.point_pyramid import grid_subsample
from oca_bench.geometry import back_project, invert_T, transform
from oca_bench.util.keys import json_sha256

log = logging.getLogger("oca_bench.data")

try:  # shared / exclusive locks on the readers of an index (POSIX)
    import fcntl
except ImportError:  # pragma: no cover - Windows: stale indexes are kept
    fcntl = None

PAIR_WORKERS = 2  # threads that read and thin frames while the fragments are fused
INDEX_VERSION = 6  # bump when the pairs change for the same inputs
PROTOCOLS = PAIR_SPLITS  # official | temporal | finetune | all
SPLITS = ("train", "val", "test")


@dataclass(frozen=True)
class PairParams:
    fragment_frames: int = 25
    fragment_stride: int | None = None  # None = fragment_frames (no shared frames)
    fragment_voxel_m: float = 0.01
    fragment_pixel_stride: int = 1
    min_fragment_points: int = 200
    image_stride: int = 5
    max_image_offset: int = 25
    exclude_fragment_frames: bool = True
    overlap_threshold: float = 0.5
    overlap_radius_m: float = 0.05
    overlap_pixel_stride: int = 4
    max_pairs_per_fragment: int = 4
    max_depth_m: float = 6.0

    @property
    def stride(self) -> int:
        return int(self.fragment_stride or self.fragment_frames)


# ----------------------------------------------------------------------------- splits


def split_segments(
    seq_lengths: dict[str, int],
    protocol: str,
    official: dict[str, str] | None = None,
    val_fraction: float = 0.1,
    finetune_ratio: int = 10,
    gap: int = 0,
    train_fraction: float = 0.7,
    test_fraction: float = 0.3,
) -> dict[str, list[tuple[str, int, int]]]:
    """split -> [(sequence, first frame, end frame)] (frame positions in the sequence's index);
    ``finetune`` gives ``{"all": whole sequences}``, split later by :func:`finetune_split`;
    ``all`` gives every sequence whole as test.
    ``train_fraction`` / ``test_fraction``: the ``temporal`` protocol's parts (module doc)."""
    if protocol not in PROTOCOLS:
        raise ValueError(f"split protocol must be one of {PROTOCOLS}, got {protocol!r}")
    out: dict[str, list[tuple[str, int, int]]] = {s: [] for s in SPLITS}
    seqs = sorted(seq_lengths)
    if protocol == "temporal":
        check_temporal_fractions(train_fraction, test_fraction)
        for s in seqs:
            n = seq_lengths[s]
            train_end = int(round(n * train_fraction))
            val_start = int(round(train_end * (1 - val_fraction)))
            test_start = max(train_end + gap, n - int(round(n * test_fraction)))
            for split, lo, hi in (
                ("train", 0, val_start),
                ("val", val_start, train_end),
                ("test", test_start, n),
            ):
                if hi > lo:
                    out[split].append((s, lo, hi))
        return out

    def cut(seq, parts):  # parts: [(split, fraction_end)], fractions increasing
        n, lo = seq_lengths[seq], 0
        for k, (split, f_end) in enumerate(parts):
            hi = n if k == len(parts) - 1 else int(round(n * f_end))
            start = lo + (gap if k > 0 and split == "test" else 0)
            if hi > start:
                out[split].append((seq, start, hi))
            lo = hi

    if protocol == "all":  # a zero-shot target: every pair is a test pair
        out["test"] = [(s, 0, seq_lengths[s]) for s in seqs]
        return out
    if protocol == "finetune":  # whole sequences; the split is made on pairs (finetune_split)
        out = {"all": [(s, 0, seq_lengths[s]) for s in seqs]}
        return out
    official = official or {}
    if official:
        for s in seqs:
            kind = official.get(s)
            if kind == "test":
                out["test"].append((s, 0, seq_lengths[s]))
            elif kind == "train":
                cut(s, [("train", 1 - val_fraction), ("val", 1.0)])
            else:
                log.info("sequence %s is in neither official split file; not used", s)
        return out
    n = len(seqs)
    if n >= 3:
        n_test = max(1, int(round(0.3 * n)))
        n_val = int(round(0.15 * n)) if n >= 6 else 0
        train = seqs[: n - n_test - n_val]
        for s in seqs[n - n_test :]:
            out["test"].append((s, 0, seq_lengths[s]))
        for s in seqs[n - n_test - n_val : n - n_test]:
            out["val"].append((s, 0, seq_lengths[s]))
        for s in train:
            if n_val:
                out["train"].append((s, 0, seq_lengths[s]))
            else:
                cut(s, [("train", 1 - val_fraction), ("val", 1.0)])
        return out
    for s in seqs:
        cut(s, [("train", 0.7), ("val", 0.8), ("test", 1.0)])
    return out


def check_temporal_fractions(train_fraction: float, test_fraction: float) -> None:
    """A ``ValueError`` naming the setting unless both fractions lie in (0, 1) and sum to <= 1."""
    for name, f in (("train_fraction", train_fraction), ("test_fraction", test_fraction)):
        if not 0 < f < 1:
            raise ValueError(f"temporal split: {name} must lie in (0, 1), got {f}")
    if train_fraction + test_fraction > 1 + 1e-9:
        raise ValueError(
            f"temporal split: train_fraction + test_fraction = {train_fraction + test_fraction:g}"
            " > 1 (the parts would overlap)"
        )


# ----------------------------------------------------------------------------- geometry


def frame_points(frame: Frame, max_depth_m: float, pixel_stride: int = 1) -> np.ndarray:
    """(P, 3) camera-frame points of the valid depth pixels on a ``pixel_stride`` grid."""
    depth = frame.depth_m
    if pixel_stride > 1:
        mask = np.zeros_like(depth, dtype=bool)
        mask[::pixel_stride, ::pixel_stride] = True
        depth = np.where(mask, depth, 0)
    depth = np.where(depth <= max_depth_m, depth, 0)
    return back_project(depth, frame.K)


def overlap_ratio(image_points_cloud: np.ndarray, cloud_tree: cKDTree, radius_m: float) -> float:
    """Fraction of the image's points (already in the cloud frame) within ``radius_m`` of the
    cloud (see module doc)."""
    if len(image_points_cloud) == 0:
        return 0.0
    d, _ = cloud_tree.query(image_points_cloud, k=1, distance_upper_bound=radius_m)
    return float(np.mean(np.isfinite(d)))


# ----------------------------------------------------------------------------- building


def _safe(name: str) -> str:
    return name.replace("/", "-").replace(os.sep, "-")


def _frame_work(frame: Frame, params: PairParams) -> tuple:
    """One frame's share of the building: (its overlap samples, its depth thinned at half the
    fragment voxel), both in the world frame. The thinning runs in the camera frame: a voxel's
    barycentre moves with the frame."""
    T = frame.T_world_cam
    pts = frame_points(frame, params.max_depth_m, params.overlap_pixel_stride)
    fused = frame_points(frame, params.max_depth_m, params.fragment_pixel_stride)
    thinned = grid_subsample(fused, params.fragment_voxel_m / 2)
    return T, transform(T, pts).astype(np.float32), transform(T, thinned)


def _frame_points_in_order(refs, params, on_bad_frame, skips, workers: int | None = None):
    """``(position in refs, T_world_cam, samples, thinned)`` of each good frame, in order: the
    frames are read and processed by ``workers`` threads (default :data:`PAIR_WORKERS`; decoding
    and numpy release the GIL),
    ``2 * workers`` frames ahead; a bad frame is handled (counted or raised) in order, as
    :func:`~.frames.iter_frames` does. Refs whose reader did not settle their size take the
    sequential path (iter_frames checks them against the first good frame)."""
    workers = PAIR_WORKERS if workers is None else workers
    if workers <= 1 or not all("depth_hw" in r.extra for r in refs):
        for pos, frame in iter_frames(refs, on_bad_frame, skips):
            yield (pos, *_frame_work(frame, params))
        return
    from concurrent.futures import ThreadPoolExecutor

    def work(ref):
        try:
            return _frame_work(load_frame(ref, expected_hw=ref.extra["depth_hw"]), params)
        except DatasetError as err:
            return err

    with ThreadPoolExecutor(workers) as pool:
        pending: deque = deque()
        for pos, ref in enumerate(refs):
            pending.append((pos, pool.submit(work, ref)))
            while len(pending) > 2 * workers or (pending and pos == len(refs) - 1):
                p, fut = pending.popleft()
                res = fut.result()
                if isinstance(res, DatasetError):
                    handle(res, on_bad_frame, skips)
                    continue
                yield (p, *res)


def build_segment(
    refs: list[FrameRef],
    lo: int,
    hi: int,
    *,
    sequence: str,
    scene: str,
    split: str,
    params: PairParams,
    fragment_dir: Path,
    on_bad_frame: str,
    skips: SkipCounter,
    bar=None,
) -> list[dict]:
    """Fragments and pairs of frames ``refs[lo:hi]`` (see module doc). Returns pair records.
    ``bar``: a tqdm bar advanced by one per frame of the range (read or skipped)."""
    F, stride = params.fragment_frames, params.stride
    good: list[FrameRef] = []  # good frames, in order
    poses: list[np.ndarray] = []
    samples: list[np.ndarray] = []  # overlap samples, world frame
    window: deque = deque(maxlen=F)
    fragments = []  # (first good index, T_world_frag, path)
    seen = 0  # frames of the range the bar has counted
    for pos, T, pts_world, thinned_world in _frame_points_in_order(
        refs[lo:hi], params, on_bad_frame, skips
    ):
        if bar is not None:
            bar.update(pos + 1 - seen)
            seen = pos + 1
        good.append(refs[lo + pos])
        poses.append(T)
        samples.append(pts_world)
        window.append(thinned_world)
        start = len(good) - F
        if start >= 0 and start % stride == 0:
            T_world_frag = poses[start]
            cloud = transform(invert_T(T_world_frag), np.concatenate(list(window)))
            cloud = grid_subsample(cloud, params.fragment_voxel_m)
            first, last = good[start].frame_id, good[-1].frame_id
            try:
                if len(cloud) < params.min_fragment_points:
                    raise EmptyFragmentError(
                        good[start].depth_path,
                        f"fragment of frames {first}..{last} of {sequence} has {len(cloud)} "
                        f"points (< {params.min_fragment_points})",
                    )
            except DatasetError as err:
                handle(err, on_bad_frame, skips)
                continue
            path = fragment_dir / f"{_safe(sequence)}_{_safe(first)}.npy"
            np.save(path, cloud.astype(np.float32))
            fragments.append((start, T_world_frag, path, first, last))
    if bar is not None:
        bar.update(hi - lo - seen)  # the skipped frames at the end
        bar.set_postfix_str(f"{sequence}: overlaps of {len(fragments)} fragments")
    records = []
    n = len(good)
    for start, T_world_frag, path, first, last in fragments:
        cloud = np.load(path)
        tree = cKDTree(cloud)
        T_frag_world = invert_T(T_world_frag)
        cands = []
        for j in range(start - params.max_image_offset, start + F + params.max_image_offset):
            if j < 0 or j >= n or (j - start) % params.image_stride:
                continue
            if params.exclude_fragment_frames and start <= j < start + F:
                continue
            ov = overlap_ratio(transform(T_frag_world, samples[j]), tree, params.overlap_radius_m)
            if ov >= params.overlap_threshold:
                cands.append((j, ov))
        if len(cands) > params.max_pairs_per_fragment:
            pick = np.linspace(0, len(cands) - 1, params.max_pairs_per_fragment)
            cands = [cands[int(round(p))] for p in pick]
        for j, ov in cands:
            T_cam_cloud = invert_T(poses[j]) @ T_world_frag
            records.append(
                {
                    "split": split,
                    "scene": scene,
                    "sequence": sequence,
                    "pair_id": f"{_safe(sequence)}_{good[j].frame_id}_{first}",
                    "image": good[j].to_dict(),
                    "cloud_file": path.name,
                    "T_cam_cloud": T_cam_cloud.tolist(),
                    "overlap": ov,
                    "fragment": [first, last],
                    "frame_span": [min(start, j), max(start + F - 1, j)],
                    "num_cloud_points": int(len(cloud)),
                }
            )
    return records


# ----------------------------------------------------------------------------- cache


# the arguments every reader's index_sequence takes; the keyword arguments after them are the
# format's own options (reader_options)
READER_ARGS = ("root", "sequence", "on_bad_frame", "skips")


def reader_options(fmt: str, options: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The options of format ``fmt``'s reader as it will run: the keyword defaults of its
    ``index_sequence`` beyond :data:`READER_ARGS` (``{}`` for most formats; TUM:
    ``{"intrinsics": "by_camera"}``), updated by ``options``; an option the reader does not take
    is a ``ValueError`` naming it."""
    import inspect

    params = inspect.signature(format_module(fmt).index_sequence).parameters
    out = {k: p.default for k, p in params.items() if k not in READER_ARGS}
    for k, v in dict(options or {}).items():
        if k not in out:
            valid = ", ".join(out) or "none"
            raise ValueError(f"the {fmt} reader takes no option {k!r} (its options: {valid})")
        out[k] = v
    return out


def _inputs(
    fmt, root, protocol, params, on_bad_frame, val_fraction, finetune_ratio, temporal, reader
):
    extra = {"temporal": list(temporal)} if protocol == "temporal" else {}
    if reader:  # only formats with options: the other formats' keys stay as they were
        extra["reader"] = dict(sorted(reader.items()))
    version = getattr(format_module(fmt), "READER_VERSION", None)
    if version is not None:
        extra["reader_version"] = version
    return {
        **extra,
        "version": INDEX_VERSION,
        "fmt": fmt,
        "root": str(Path(root).resolve()),
        "protocol": protocol,
        "params": asdict(params),
        "on_bad_frame": on_bad_frame,
        "val_fraction": val_fraction,
        "finetune_ratio": finetune_ratio,
    }


def build_pair_index(
    fmt: str,
    root: str | Path,
    *,
    split_protocol: str = "official",
    params: PairParams = PairParams(),
    cache_dir: str | Path,
    on_bad_frame: str = "skip",
    val_fraction: float = 0.1,
    finetune_ratio: int = 10,
    temporal_fractions: tuple[float, float] = (0.7, 0.3),
    reader: Mapping[str, Any] | None = None,
) -> dict:
    """The (cached) pair index: ``{"key", "records": [...], "skips": {reason: n},
    "skip_examples", "dir"}``; each record holds ``split``, ``scene``, ``sequence``, ``pair_id``,
    ``image`` (a FrameRef dict), ``cloud_file`` (relative to ``dir/fragments``), ``T_cam_cloud``
    (4x4 list), ``overlap``. ``reader``: options of the format's reader (TUM: ``intrinsics``;
    :func:`reader_options`), in the key."""
    from filelock import FileLock

    check_on_bad_frame(on_bad_frame)
    root = Path(root)
    if split_protocol == "temporal":
        check_temporal_fractions(*temporal_fractions)
    reader = reader_options(fmt, reader)
    inputs = _inputs(
        fmt,
        root,
        split_protocol,
        params,
        on_bad_frame,
        val_fraction,
        finetune_ratio,
        temporal_fractions,
        reader,
    )
    inputs_id = json_sha256(inputs)
    cache_dir = Path(cache_dir)
    cache_dir.mkdir(parents=True, exist_ok=True)
    key, final = index_location(inputs, fingerprint(root, cache_dir)["sha256"], cache_dir)
    hold_pair_index(final)  # before reading it: no other run removes it while this one reads
    index = _load_index(final, key)
    if index is not None:
        return index
    with FileLock(str(final) + ".lock"):
        index = _load_index(final, key)
        if index is not None:
            return index
        tmp = cache_dir / f".tmp-pairs-{fmt}-{key[:16]}-{os.getpid()}"
        shutil.rmtree(tmp, ignore_errors=True)
        (tmp / "fragments").mkdir(parents=True)
        skips = SkipCounter()
        try:
            records = _build(
                fmt,
                root,
                split_protocol,
                params,
                tmp / "fragments",
                on_bad_frame,
                skips,
                val_fraction,
                finetune_ratio,
                temporal_fractions,
                reader,
            )
            meta = {
                "key": key,
                "inputs_id": inputs_id,
                "inputs": inputs,
                "records": records,
                "skips": skips.as_dict(),
                "skip_examples": skips.examples,
            }
            (tmp / "index.json").write_text(json.dumps(meta))
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        _install(tmp, final)
        log.info("pair index %s: %d pairs, skips %s", final, len(records), skips.as_dict())
        _remove_stale(cache_dir, fmt, inputs_id, keep=final)
    index = _load_index(final, key)
    assert index is not None
    return index


def index_location(inputs: dict, data_sha256: str, cache_dir: str | Path) -> tuple[str, Path]:
    """The key of the pair index of :func:`_inputs`' ``inputs`` over data whose
    :func:`~oca_bench.data.fingerprint.fingerprint` is ``data_sha256``, and its folder under
    ``cache_dir``."""
    key = json_sha256({**inputs, "fingerprint": data_sha256})
    return key, Path(cache_dir) / f"pairs-{inputs['fmt']}-{key[:16]}"


def _load_index(d: Path, key: str) -> dict | None:
    try:
        meta = json.loads((d / "index.json").read_text())
    except (OSError, ValueError):
        return None
    if meta.get("key") != key:
        return None
    frag = d / "fragments"
    if not all((frag / r["cloud_file"]).is_file() for r in meta["records"]):
        return None
    meta["dir"] = str(d)
    return meta


def _install(tmp: Path, final: Path) -> None:
    """Renames the built folder ``tmp`` to ``final``; an incomplete or corrupt ``final`` (same
    key, so the same contents once complete) is swapped out first and then removed: a run that
    reads it sees the new files under the same paths."""
    if not final.exists():
        os.rename(tmp, final)
        return
    aside = final.with_name(f".tmp-old-{final.name}-{os.getpid()}")  # a temp name (atomic.py)
    os.rename(final, aside)
    os.rename(tmp, final)
    shutil.rmtree(aside, ignore_errors=True)


_HELD: dict[str, int] = {}  # index folder -> descriptor holding its readers' shared lock
_HELD_LOCK = threading.Lock()


def readers_lock(index_dir: str | Path) -> Path:
    """The lock file that the readers of pair index ``index_dir`` hold shared."""
    index_dir = Path(index_dir)
    return index_dir.with_name(index_dir.name + ".readers.lock")


def hold_pair_index(index_dir: str | Path) -> None:
    """Takes a shared lock on ``index_dir``'s readers lock (once per process) and keeps it until
    the process exits or :func:`release_pair_indexes`; it waits only while another process
    removes that index (an exclusive lock held for the removal alone)."""
    if fcntl is None:
        return
    name = str(index_dir)
    with _HELD_LOCK:
        if name in _HELD:
            return
        fd = os.open(readers_lock(index_dir), os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_SH)
        except BaseException:
            os.close(fd)
            raise
        _HELD[name] = fd


def release_pair_indexes() -> None:
    """Drops this process's shared locks on the pair indexes it read (they may then be removed
    as stale by the next build that finds them out of date)."""
    with _HELD_LOCK:
        for fd in _HELD.values():
            os.close(fd)
        _HELD.clear()


def _remove_if_unread(index_dir: Path) -> bool:
    """Removes pair index ``index_dir`` under an exclusive lock on its readers lock, taken
    without waiting; False (and the index kept) if any process, this one included, holds it."""
    if fcntl is None:
        return False
    fd = os.open(readers_lock(index_dir), os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            log.info("stale pair index %s kept: a run is reading it", index_dir)
            return False
        log.info("removing stale pair index %s", index_dir)
        shutil.rmtree(index_dir, ignore_errors=True)
        return True
    finally:
        os.close(fd)  # also releases the lock


def _remove_stale(cache_dir: Path, fmt: str, inputs_id: str, keep: Path) -> None:
    """Removes the other indexes of the same inputs (older data) that no process reads."""
    for d in cache_dir.glob(f"pairs-{fmt}-*"):
        if d == keep or not d.is_dir():
            continue
        try:
            meta = json.loads((d / "index.json").read_text())
        except (OSError, ValueError):
            continue
        if meta.get("inputs_id") == inputs_id:
            _remove_if_unread(d)


def finetune_split(records: list[dict], ratio: int = 10) -> list[dict]:
    """Per sequence, with pairs in time order (fragment start, then image): the first
    ``max(1, round(n / (ratio + 1)))`` pairs -> train, the pairs whose frames all come after
    every frame used by train -> test, the rest dropped; val = train. Records need
    ``sequence``, ``fragment`` and ``frame_span`` ([first, last] frame positions used)."""
    by_seq: dict[str, list[dict]] = {}
    for r in records:
        by_seq.setdefault(r["sequence"], []).append(r)
    out = []
    for seq in sorted(by_seq):
        recs = sorted(by_seq[seq], key=lambda r: (r["fragment"][0], r["frame_span"], r["pair_id"]))
        train = recs[: max(1, int(round(len(recs) / (ratio + 1))))]
        last = max(r["frame_span"][1] for r in train)
        test = [r for r in recs[len(train) :] if r["frame_span"][0] > last]
        out += [{**r, "split": "train"} for r in train]
        out += [{**r, "split": "val"} for r in train]
        out += [{**r, "split": "test"} for r in test]
    return out


def progress_bar(total: int, desc: str, unit: str):
    """A tqdm bar (the one of ``tqdm.auto``, as the experiment's other bars) that shows on a
    terminal only (``disable=None``) and leaves no trace when nested under another bar."""
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, unit=unit, disable=None, leave=None, dynamic_ncols=True)


def _build(
    fmt,
    root,
    protocol,
    params,
    fragment_dir,
    on_bad_frame,
    skips,
    val_fraction,
    ratio,
    temporal,
    reader,
):
    mod = format_module(fmt)
    seqs = list_sequences(fmt, root)
    refs = {}
    for s in seqs:
        try:  # the reader's own options (reader_options) go to the format module's reader
            refs[s] = mod.index_sequence(Path(root), s, on_bad_frame, skips, **reader)
        except DatasetError as err:
            handle(err, on_bad_frame, skips)
    segments = split_segments(
        {s: len(r) for s, r in refs.items() if r},
        protocol,
        official=mod.official_split(root) if protocol == "official" else None,
        val_fraction=val_fraction,
        finetune_ratio=ratio,
        gap=params.fragment_frames,
        train_fraction=temporal[0],
        test_fraction=temporal[1],
    )
    records = []
    total = sum(hi - lo for split in segments for _, lo, hi in segments[split])
    with progress_bar(total, f"pairs of {fmt} {Path(root).name}", "frame") as bar:
        for split in segments:
            for seq, lo, hi in segments[split]:
                recs = build_segment(
                    refs[seq],
                    lo,
                    hi,
                    sequence=seq,
                    scene=mod.scene_of(seq),
                    split=split,
                    params=params,
                    fragment_dir=fragment_dir,
                    on_bad_frame=on_bad_frame,
                    skips=skips,
                    bar=bar,
                )
                records.extend(recs)
    return finetune_split(records, ratio) if protocol == "finetune" else records
