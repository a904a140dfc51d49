"""ScanNet (v2) as exported by SensReader (``reader.py --export_color_images
--export_depth_images --export_poses --export_intrinsics``).

Layout: ``<root>/sceneXXXX_XX/{color/<i>.jpg, depth/<i>.png, pose/<i>.txt,
intrinsic/intrinsic_depth.txt}``; the frame index ``<i>`` is not zero-padded. Sequences are the
``sceneXXXX_XX`` folders; the scene (for per-scene metrics) is ``sceneXXXX``.

- colour (1296x968 JPEG on real data) is resized to the depth resolution (640x480); the
  maintainers state colour and depth are aligned up to that resampling, so K is the top-left
  3x3 of ``intrinsic/intrinsic_depth.txt`` (4x4).
- depth: 16-bit PNG in millimetres (depth shift 1000), 0 = missing.
- pose: 4x4 camera-to-world. Some real frames have all ``-inf`` / NaN poses: those frames are
  skipped and counted (``invalid_pose``) whatever ``on_bad_frame`` says; a finite but non-rigid
  pose is bad input.
- depth maps of a sequence must agree in size: the sequence's size is settled from the PNG
  headers by :func:`~oca_bench.data.frames.settle_sizes` (the most common one) and frames of
  another size are ``wrong_size``. A missing sequence folder is ``missing_sequence``, one without
  frame files ``empty_sequence``.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Iterable
from pathlib import Path

import cv2
import numpy as np

from oca_bench.data.errors import (
    DatasetError,
    EmptySequenceError,
    MissingFileError,
    MissingSequenceError,
    SkipCounter,
    handle,
)
from oca_bench.data.frames import (
    Frame,
    FrameRef,
    check_pose,
    encode_depth,
    read_K_file,
    read_matrix,
    settle_sizes,
    write_K_file,
    write_png,
)

DEPTH_SCALE = 1000.0
_SCENE_RE = re.compile(r"^scene\d{4}_\d{2}$")


def list_sequences(root: Path) -> list[str]:
    return sorted(p.name for p in Path(root).iterdir() if p.is_dir() and _SCENE_RE.match(p.name))


def scene_of(sequence: str) -> str:
    return sequence.rsplit("_", 1)[0]


def official_split(root: Path) -> dict[str, str]:
    return {}


def _ids(folder: Path, suffix: str) -> set[int]:
    if not folder.is_dir():
        return set()
    return {int(p.stem) for p in folder.iterdir() if p.suffix == suffix and p.stem.isdigit()}


def index_sequence(
    root: Path, sequence: str, on_bad_frame: str = "skip", skips: SkipCounter | None = None
) -> list[FrameRef]:
    seq_dir = Path(root) / sequence
    color_ids = _ids(seq_dir / "color", ".jpg")
    depth_ids = _ids(seq_dir / "depth", ".png")
    pose_ids = _ids(seq_dir / "pose", ".txt")
    try:  # problems of the whole sequence
        if not seq_dir.is_dir():
            raise MissingSequenceError(seq_dir, "ScanNet sequence folder is missing")
        if not (color_ids or depth_ids or pose_ids):
            raise EmptySequenceError(
                seq_dir, "ScanNet sequence folder holds no color/depth/pose files"
            )
        K = read_K_file(seq_dir / "intrinsic" / "intrinsic_depth.txt")
    except DatasetError as err:
        handle(err, on_bad_frame, skips)
        return []
    refs = []
    for i in sorted(color_ids | depth_ids | pose_ids):
        rgb, depth, pose = (
            seq_dir / "color" / f"{i}.jpg",
            seq_dir / "depth" / f"{i}.png",
            seq_dir / "pose" / f"{i}.txt",
        )
        try:
            if i not in color_ids:
                raise MissingFileError(rgb, "colour image file is missing")
            if i not in depth_ids:
                raise MissingFileError(depth, "depth image file is missing")
            T = read_matrix(pose, (4, 4), "ScanNet pose")
            if not np.all(np.isfinite(T)):
                if skips is not None:
                    bad = "-inf" if np.any(np.isneginf(T)) else "nan/inf"
                    skips.add("invalid_pose", pose, f"ScanNet pose is {bad}", level=logging.INFO)
                continue
            check_pose(T, pose)
        except DatasetError as err:
            handle(err, on_bad_frame, skips)
            continue
        refs.append(
            FrameRef(
                frame_id=str(i),
                rgb_path=str(rgb),
                depth_path=str(depth),
                K=K,
                T_world_cam=T,
                depth_scale=DEPTH_SCALE,
                depth_invalid=(0,),
                rgb_to_depth_size=True,
            )
        )
    # K comes from the intrinsics file; the depth maps must still agree in size
    return settle_sizes(refs, lambda hw: K, on_bad_frame, skips, colour_matches_depth=False)


def write_sequence(
    root: Path,
    sequence: str,
    frames: Iterable[Frame],
    color_scale: float = 2.0,
    jpeg_quality: int = 92,
) -> None:
    """Write frames as a SensReader export; colour is upsampled by ``color_scale`` (ScanNet's
    colour is larger than its depth) and JPEG-compressed."""
    from oca_bench.data.frames import scale_K

    seq_dir = Path(root) / sequence
    for d in ("color", "depth", "pose", "intrinsic"):
        (seq_dir / d).mkdir(parents=True, exist_ok=True)
    first = None
    for i, f in enumerate(frames):
        first = first or f
        h, w = f.depth_m.shape
        size = (int(round(w * color_scale)), int(round(h * color_scale)))
        big = cv2.resize(f.rgb, size, interpolation=cv2.INTER_LINEAR)
        ok = cv2.imwrite(
            str(seq_dir / "color" / f"{i}.jpg"),
            np.ascontiguousarray(big[:, :, ::-1]),
            [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality],
        )
        if not ok:
            raise OSError(f"could not write {seq_dir / 'color' / f'{i}.jpg'}")
        write_png(seq_dir / "depth" / f"{i}.png", encode_depth(f.depth_m, DEPTH_SCALE))
        np.savetxt(seq_dir / "pose" / f"{i}.txt", f.T_world_cam, fmt="%.12g")
    if first is not None:
        K = first.K
        write_K_file(seq_dir / "intrinsic" / "intrinsic_depth.txt", K, homogeneous=True)
        write_K_file(
            seq_dir / "intrinsic" / "intrinsic_color.txt",
            scale_K(K, color_scale, color_scale),
            homogeneous=True,
        )
        for name in ("extrinsic_depth.txt", "extrinsic_color.txt"):
            np.savetxt(seq_dir / "intrinsic" / name, np.eye(4), fmt="%.8f")
