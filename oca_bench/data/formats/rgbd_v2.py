"""RGB-D Scenes Dataset v2 (University of Washington) raw format.

Layout: ``<root>/imgs/scene_XX/NNNNN-color.png`` and ``NNNNN-depth.png`` (5-digit frame numbers
from 00000) and ``<root>/pc/XX.pose``: one line per frame, ``qw qx qy qz tx ty tz`` (quaternion
scalar-first, then translation), the camera -> scene-cloud transform, i.e. ``T_world_cam``.
Sequences are ``scene_XX``; each is its own scene.

- depth: 16-bit PNG in millimetres, 0 = missing.
- intrinsics: Kinect fx = fy = 570.3, cx = 320, cy = 240 at 640x480 (secondary sources, see
  docs/reference.md D4.4; verify the pose direction on a real scene by reprojecting
  ``pc/XX.ply``). ``imgs/scene_XX/camera-intrinsics.txt`` (3x3) overrides them.
- frame k uses the k-th pose line (blank lines ignored); a frame without a line is a missing
  pose, a line that does not parse makes that frame a ``parse_error`` (file and line named).
- a pose quaternion is normalised when its norm is within ``QUAT_NORM_ATOL`` (1e-3) of 1; further
  off it is a bad pose (``invalid_pose``, the file and line named), never silently normalised.
- a missing ``imgs/scene_XX`` folder is ``missing_sequence``, one without frames
  ``empty_sequence``; image sizes and K are settled per sequence by
  :func:`~oca_bench.data.frames.settle_sizes`.
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from oca_bench.data.errors import (
    DatasetError,
    EmptySequenceError,
    InvalidPoseError,
    MissingFileError,
    MissingSequenceError,
    ParseError,
    SkipCounter,
    handle,
)
from oca_bench.data.frames import (
    INTRINSICS_FILE,
    Frame,
    FrameRef,
    check_pose,
    encode_depth,
    make_K,
    nominal_K,
    read_K_file,
    settle_sizes,
    write_K_file,
    write_png,
)
from oca_bench.geometry import R_to_quat, make_T, quat_to_R

K_640 = make_K(570.3, 570.3, 320.0, 240.0)
DEPTH_SCALE = 1000.0
QUAT_NORM_ATOL = 1e-3  # |norm - 1| up to this is rounding in the file: normalised
_SEQ_RE = re.compile(r"^scene_(\d+)$")
_FRAME_RE = re.compile(r"^(\d{5})-(color|depth)\.png$")


def list_sequences(root: Path) -> list[str]:
    imgs = Path(root) / "imgs"
    if not imgs.is_dir():
        raise MissingFileError(imgs, "RGB-D Scenes v2 'imgs' folder is missing")
    return sorted(p.name for p in imgs.iterdir() if p.is_dir() and _SEQ_RE.match(p.name))


def scene_of(sequence: str) -> str:
    return sequence


def official_split(root: Path) -> dict[str, str]:
    return {}


def parse_pose_lines(text: str, path: str | Path = "<pose>") -> list[tuple[int, object]]:
    """``XX.pose`` -> one ``(line number, row)`` per non-blank line: ``row`` is the (7,) array
    ``qw qx qy qz tx ty tz``, or the :class:`ParseError` of a line that does not parse."""
    out: list[tuple[int, object]] = []
    for n, line in enumerate(text.splitlines(), 1):
        parts = line.split()
        if not parts:
            continue
        if len(parts) != 7:
            out.append((n, ParseError(path, f"line {n} has {len(parts)} numbers, expected 7")))
            continue
        try:
            out.append((n, np.array([float(v) for v in parts], dtype=np.float64)))
        except ValueError as e:
            out.append((n, ParseError(path, f"line {n} holds a non-number ({e})")))
    return out


def parse_pose_file(text: str, path: str | Path = "<pose>") -> np.ndarray:
    """``XX.pose`` -> (N, 7) array of ``qw qx qy qz tx ty tz`` rows (blank lines ignored); the
    first line that does not parse raises its :class:`ParseError`."""
    rows = []
    for _, row in parse_pose_lines(text, path):
        if isinstance(row, ParseError):
            raise row
        rows.append(row)
    return np.asarray(rows, dtype=np.float64).reshape(-1, 7)


def format_pose_file(T_world_cam: list[np.ndarray]) -> str:
    lines = []
    for T in T_world_cam:
        qx, qy, qz, qw = R_to_quat(T[:3, :3])
        lines.append(" ".join(f"{v:.10f}" for v in (qw, qx, qy, qz, *T[:3, 3])))
    return "\n".join(lines) + "\n"


def pose_from_row(row: np.ndarray, path: str | Path, line: int) -> np.ndarray:
    if not np.all(np.isfinite(row)):
        raise InvalidPoseError(path, f"line {line} holds nan/inf")
    q_wxyz = row[:4]
    norm = float(np.linalg.norm(q_wxyz))
    if norm < 1e-6:
        raise InvalidPoseError(path, f"line {line}: quaternion has zero norm")
    if abs(norm - 1.0) > QUAT_NORM_ATOL:
        raise InvalidPoseError(
            path,
            f"line {line}: quaternion norm is {norm:.6g}, not 1 (tolerance {QUAT_NORM_ATOL:g})",
        )
    T = make_T(quat_to_R(np.r_[q_wxyz[1:], q_wxyz[0]]), row[4:7])
    return check_pose(T, f"{path} line {line}")


def index_sequence(
    root: Path, sequence: str, on_bad_frame: str = "skip", skips: SkipCounter | None = None
) -> list[FrameRef]:
    m = _SEQ_RE.match(sequence)
    if m is None:
        raise ValueError(f"RGB-D Scenes v2 sequences are named scene_XX, got {sequence!r}")
    seq_dir = Path(root) / "imgs" / sequence
    pose_file = Path(root) / "pc" / f"{m.group(1)}.pose"
    K_file = seq_dir / INTRINSICS_FILE
    files: dict[int, set[str]] = {}
    try:  # problems of the whole sequence
        if not seq_dir.is_dir():
            raise MissingSequenceError(seq_dir, "RGB-D Scenes v2 sequence folder is missing")
        for p in seq_dir.iterdir():
            fm = _FRAME_RE.match(p.name)
            if fm:
                files.setdefault(int(fm.group(1)), set()).add(fm.group(2))
        if not files:
            raise EmptySequenceError(seq_dir, "RGB-D Scenes v2 sequence folder holds no frames")
        if not pose_file.is_file():
            raise MissingFileError(pose_file, "RGB-D Scenes v2 pose file is missing")
        poses = parse_pose_lines(
            pose_file.read_bytes().decode("utf-8", errors="replace"), pose_file
        )
        K_override = read_K_file(K_file) if K_file.is_file() else None
    except DatasetError as err:
        handle(err, on_bad_frame, skips)
        return []
    refs = []
    for k in sorted(files):
        stem = seq_dir / f"{k:05d}"
        try:
            for kind in ("color", "depth"):
                if kind not in files[k]:
                    raise MissingFileError(f"{stem}-{kind}.png", f"{kind} image file is missing")
            if k >= len(poses):
                raise MissingFileError(
                    pose_file, f"has {len(poses)} lines, no pose for frame {k:05d}"
                )
            line, row = poses[k]
            if isinstance(row, ParseError):
                raise row
            T = pose_from_row(row, pose_file, line)
        except DatasetError as err:
            handle(err, on_bad_frame, skips)
            continue
        refs.append(
            FrameRef(
                frame_id=f"{k:05d}",
                rgb_path=f"{stem}-color.png",
                depth_path=f"{stem}-depth.png",
                K=None,  # set by settle_sizes
                T_world_cam=T,
                depth_scale=DEPTH_SCALE,
                depth_invalid=(0,),
            )
        )

    def K_for_size(hw):
        return K_override if K_override is not None else nominal_K(K_640, hw)

    return settle_sizes(refs, K_for_size, on_bad_frame, skips)


def write_sequence(root: Path, sequence: str, frames: Iterable[Frame]) -> None:
    m = _SEQ_RE.match(sequence)
    if m is None:
        raise ValueError(f"RGB-D Scenes v2 sequences are named scene_XX, got {sequence!r}")
    seq_dir = Path(root) / "imgs" / sequence
    seq_dir.mkdir(parents=True, exist_ok=True)
    poses, first = [], None
    for k, f in enumerate(frames):
        first = first or f
        poses.append(f.T_world_cam)
        write_png(seq_dir / f"{k:05d}-color.png", f.rgb)
        write_png(seq_dir / f"{k:05d}-depth.png", encode_depth(f.depth_m, DEPTH_SCALE))
    pc = Path(root) / "pc"
    pc.mkdir(parents=True, exist_ok=True)
    (pc / f"{m.group(1)}.pose").write_text(format_pose_file(poses))
    if first is not None and not np.allclose(
        first.K, nominal_K(K_640, first.depth_m.shape), atol=1e-9
    ):
        write_K_file(seq_dir / INTRINSICS_FILE, first.K)
