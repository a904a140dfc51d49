"""RGB-D frames with poses, read from the raw formats of 7-Scenes, TUM, ScanNet, RGB-D Scenes v2.

Public contract (docs/design.md "Public names"):

- :class:`Frame`: ``rgb`` (H, W, 3) uint8, ``depth_m`` (H, W) float32 with 0 = invalid,
  ``K`` (3, 3) float64 for that image, ``T_world_cam`` (4, 4) float64 camera -> world,
  ``frame_id`` str.
- ``list_sequences(fmt, root) -> list[str]`` and
  ``read_sequence(fmt, root, sequence) -> list[Frame]`` for ``fmt`` in :data:`FORMATS`.

Each format module (``seven_scenes``, ``tum``, ``scannet``, ``rgbd_v2``) provides
``list_sequences(root)``, ``index_sequence(root, sequence, on_bad_frame, skips) -> list[FrameRef]``
(cheap: text files and PNG headers only; poses validated, image sizes settled; a missing or
empty sequence is a ``missing_sequence`` / ``empty_sequence`` error, raised or counted like a
bad frame), ``scene_of(sequence)``, ``official_split(root)`` and ``write_sequence(...)`` (used by
the synthetic generator). :func:`load_frame` turns a
:class:`FrameRef` into a :class:`Frame`, checking the images. Images are decoded with OpenCV;
truncated PNG / JPEG files are detected from their end markers (a decoder may otherwise return a
partly grey image without complaint).

Intrinsics of formats with a fixed camera (7-Scenes, TUM, RGB-D v2) are the published values for
640x480, scaled to the stored image size with :func:`scale_K`. A sequence may carry an optional
``camera-intrinsics.txt`` (3x3, the file 2D3D-MATR's preprocessed data uses) that overrides them;
the synthetic generator writes it only when its camera differs from the format's.

Image sizes are settled per sequence at index time, from the PNG headers
(:func:`settle_sizes`): a frame whose depth and colour sizes differ is skipped (``wrong_size``);
the sequence's size is then the most common depth size of the frames left (the earliest on a
tie), frames of another size are skipped (``wrong_size``, never rescaled), and K is made for that
size. So K never comes from a frame that is itself skipped.
"""

from __future__ import annotations

import importlib
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from oca_bench.data.errors import (
    CorruptImageError,
    DatasetError,
    ImageSizeError,
    InvalidPoseError,
    MissingFileError,
    ParseError,
    SkipCounter,
    check_on_bad_frame,
    handle,
)
from oca_bench.geometry import is_rigid

# the raw formats, one reader module each: the one list of dataset keys (oca_bench.report.paper
# checks the paper tables' source / target against it)
FORMATS = ("seven_scenes", "tum", "scannet", "rgbd_v2")
INTRINSICS_FILE = "camera-intrinsics.txt"
RIGID_ATOL = 5e-3


@dataclass
class Frame:
    rgb: np.ndarray  # (H, W, 3) uint8
    depth_m: np.ndarray  # (H, W) float32, 0 = invalid
    K: np.ndarray  # (3, 3) float64
    T_world_cam: np.ndarray  # (4, 4) float64, camera -> world
    frame_id: str


@dataclass
class FrameRef:
    """Where one frame lives on disk and how to decode it (no pixels loaded).

    ``depth_scale``: raw units per metre; ``depth_invalid``: raw values meaning "no depth";
    ``rgb_to_depth_size``: resize colour to the depth resolution (ScanNet); ``K`` is for the depth
    resolution.
    """

    frame_id: str
    rgb_path: str
    depth_path: str
    K: np.ndarray
    T_world_cam: np.ndarray
    depth_scale: float = 1000.0
    depth_invalid: tuple[int, ...] = (0,)
    rgb_to_depth_size: bool = False
    extra: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {
            "frame_id": self.frame_id,
            "rgb_path": self.rgb_path,
            "depth_path": self.depth_path,
            "K": np.asarray(self.K).tolist(),
            "T_world_cam": np.asarray(self.T_world_cam).tolist(),
            "depth_scale": float(self.depth_scale),
            "depth_invalid": list(self.depth_invalid),
            "rgb_to_depth_size": bool(self.rgb_to_depth_size),
        }

    @classmethod
    def from_dict(cls, d: dict) -> FrameRef:
        return cls(
            frame_id=d["frame_id"],
            rgb_path=d["rgb_path"],
            depth_path=d["depth_path"],
            K=np.asarray(d["K"], dtype=np.float64),
            T_world_cam=np.asarray(d["T_world_cam"], dtype=np.float64),
            depth_scale=float(d["depth_scale"]),
            depth_invalid=tuple(int(v) for v in d["depth_invalid"]),
            rgb_to_depth_size=bool(d["rgb_to_depth_size"]),
        )


# ----------------------------------------------------------------------------- dispatch


def format_module(fmt: str):
    if fmt not in FORMATS:
        raise ValueError(f"unknown raw format {fmt!r}; expected one of {FORMATS}")
    return importlib.import_module(f"oca_bench.data.formats.{fmt}")


def list_sequences(fmt: str, root: str | Path) -> list[str]:
    """Sequence names of a dataset in raw format ``fmt`` under ``root`` (sorted)."""
    root = Path(root)
    if not root.is_dir():
        raise MissingFileError(root, f"dataset root for format {fmt!r} does not exist")
    return format_module(fmt).list_sequences(root)


def index_sequence(
    fmt: str,
    root: str | Path,
    sequence: str,
    on_bad_frame: str = "skip",
    skips: SkipCounter | None = None,
) -> list[FrameRef]:
    """Frame references of one sequence in time order (poses parsed and validated)."""
    check_on_bad_frame(on_bad_frame)
    return format_module(fmt).index_sequence(Path(root), sequence, on_bad_frame, skips)


def read_sequence(
    fmt: str,
    root: str | Path,
    sequence: str,
    on_bad_frame: str = "skip",
    skips: SkipCounter | None = None,
) -> list[Frame]:
    """All frames of ``sequence`` in time order.

    Bad frames raise a :class:`~oca_bench.data.errors.DatasetError` naming the file
    (``on_bad_frame="raise"``) or are left out, counted in ``skips`` and logged (``"skip"``).
    """
    refs = index_sequence(fmt, root, sequence, on_bad_frame, skips)
    return [f for _, f in iter_frames(refs, on_bad_frame, skips)]


def iter_frames(
    refs: list[FrameRef], on_bad_frame: str = "skip", skips: SkipCounter | None = None
) -> Iterator[tuple[int, Frame]]:
    """Load frames one by one, yielding ``(position in refs, Frame)``; checks that every depth
    map has the sequence's size (``ref.extra["depth_hw"]`` when the reader settled it, else the
    size of the first good frame)."""
    expected_hw = None
    for i, ref in enumerate(refs):
        try:
            frame = load_frame(ref, expected_hw=ref.extra.get("depth_hw", expected_hw))
        except DatasetError as err:
            handle(err, on_bad_frame, skips)
            continue
        expected_hw = frame.depth_m.shape
        yield i, frame


# ----------------------------------------------------------------------------- images

_PNG_SIG = b"\x89PNG\r\n\x1a\n"


def _read_bytes(path: str | Path, what: str) -> bytes:
    p = Path(path)
    if not p.is_file():
        raise MissingFileError(p, f"{what} file is missing")
    data = p.read_bytes()
    if len(data) == 0:
        raise CorruptImageError(p, f"{what} file is empty")
    return data


def _check_complete(data: bytes, path: str | Path, what: str) -> None:
    if data.startswith(_PNG_SIG):
        if b"IEND" not in data[-16:]:
            raise CorruptImageError(path, f"{what} PNG is truncated (no IEND chunk)")
    elif data.startswith(b"\xff\xd8"):
        if b"\xff\xd9" not in data.rstrip(b"\x00")[-16:]:
            raise CorruptImageError(path, f"{what} JPEG is truncated (no end-of-image marker)")
    else:
        raise CorruptImageError(path, f"{what} file is neither a PNG nor a JPEG")


def read_rgb(path: str | Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB from a PNG / JPEG, with truncation and decode checks."""
    data = _read_bytes(path, "colour image")
    _check_complete(data, path, "colour image")
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if img is None or img.ndim != 3 or img.shape[2] != 3 or img.size == 0:
        raise CorruptImageError(path, "colour image cannot be decoded")
    return np.ascontiguousarray(img[:, :, ::-1])


def read_depth_raw(path: str | Path) -> np.ndarray:
    """(H, W) uint16 raw depth from a 16-bit single-channel PNG."""
    data = _read_bytes(path, "depth image")
    _check_complete(data, path, "depth image")
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None or img.size == 0:
        raise CorruptImageError(path, "depth image cannot be decoded")
    if img.ndim != 2 or img.dtype != np.uint16:
        raise CorruptImageError(
            path,
            f"depth image is {img.dtype} with shape {img.shape}, expected 16-bit single channel",
        )
    return img


def decode_depth(raw: np.ndarray, depth_scale: float, invalid: tuple[int, ...]) -> np.ndarray:
    """Raw uint16 depth -> float32 metres with 0 = invalid."""
    bad = np.isin(raw, np.asarray(invalid, dtype=raw.dtype))
    depth = raw.astype(np.float32) / np.float32(depth_scale)
    depth[bad] = 0.0
    return depth


def write_png(path: str | Path, img: np.ndarray) -> None:
    """Write an RGB uint8 (H, W, 3) or uint16 (H, W) image as PNG."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arr = img[:, :, ::-1] if img.ndim == 3 else img
    if not cv2.imwrite(str(path), np.ascontiguousarray(arr), [cv2.IMWRITE_PNG_COMPRESSION, 1]):
        raise OSError(f"could not write {path}")


def encode_depth(depth_m: np.ndarray, depth_scale: float, invalid_value: int = 0) -> np.ndarray:
    """float metres (0 = invalid) -> uint16 raw, rounding; out-of-range values become invalid."""
    raw = np.round(np.asarray(depth_m, np.float64) * depth_scale)
    bad = ~(np.asarray(depth_m) > 0) | (raw >= 65535) | ~np.isfinite(raw)
    raw = np.where(bad, invalid_value, raw)
    return raw.astype(np.uint16)


def load_frame(ref: FrameRef, expected_hw: tuple[int, int] | None = None) -> Frame:
    """Decode the images of ``ref`` into a :class:`Frame` (checks sizes; see module doc)."""
    depth_raw = read_depth_raw(ref.depth_path)
    rgb = read_rgb(ref.rgb_path)
    h, w = depth_raw.shape
    if expected_hw is not None and (h, w) != tuple(expected_hw):
        raise ImageSizeError(
            ref.depth_path,
            f"depth is {w}x{h}, the sequence's depth maps are {expected_hw[1]}x{expected_hw[0]}",
        )
    if ref.rgb_to_depth_size:
        rh, rw = rgb.shape[:2]
        if abs(rw / rh - w / h) > 0.02 * (w / h):
            raise ImageSizeError(
                ref.rgb_path, f"colour {rw}x{rh} does not have the aspect of the depth {w}x{h}"
            )
        if (rh, rw) != (h, w):
            interp = cv2.INTER_AREA if rw > w else cv2.INTER_LINEAR
            rgb = cv2.resize(rgb, (w, h), interpolation=interp)
    elif rgb.shape[:2] != (h, w):
        raise ImageSizeError(
            ref.depth_path,
            f"depth is {w}x{h} but the colour image {Path(ref.rgb_path).name} is "
            f"{rgb.shape[1]}x{rgb.shape[0]}",
        )
    depth = decode_depth(depth_raw, ref.depth_scale, ref.depth_invalid)
    return Frame(
        rgb=rgb,
        depth_m=depth,
        K=np.asarray(ref.K, np.float64),
        T_world_cam=np.asarray(ref.T_world_cam, np.float64),
        frame_id=ref.frame_id,
    )


def png_size(path: str | Path) -> tuple[int, int] | None:
    """(H, W) from a PNG's IHDR header; None when the file is missing or has no PNG header."""
    try:
        with open(path, "rb") as f:
            data = f.read(24)
    except OSError:
        return None
    if not data.startswith(_PNG_SIG) or len(data) < 24 or data[12:16] != b"IHDR":
        return None
    return int.from_bytes(data[20:24], "big"), int.from_bytes(data[16:20], "big")


def settle_sizes(
    refs: list[FrameRef],
    K_for_size: Callable[[tuple[int, int]], np.ndarray],
    on_bad_frame: str = "skip",
    skips: SkipCounter | None = None,
    colour_matches_depth: bool = True,
) -> list[FrameRef]:
    """The frames of one sequence whose image sizes agree, each given the sequence's K.

    From the PNG headers (no decoding): with ``colour_matches_depth``, a frame whose depth and
    colour sizes differ is an :class:`ImageSizeError`. The sequence's depth size is the most
    common one among the frames left (the earliest on a tie); a frame of another size is an
    :class:`ImageSizeError` (reason ``wrong_size``), raised or counted per ``on_bad_frame``, never
    rescaled. K = ``K_for_size((H, W))`` for that size; ``ref.extra["depth_hw"]`` records it for
    :func:`iter_frames`. Frames whose headers cannot be read are kept: :func:`load_frame`
    rejects them with the precise problem (a depth map must be a PNG, so when no header can be
    read no frame will load and the 640x480 K given to them is never used).
    """
    kept, sizes = [], []
    for ref in refs:
        hw = png_size(ref.depth_path)
        if hw is not None and colour_matches_depth:
            chw = png_size(ref.rgb_path)
            if chw is not None and chw != hw:
                err = ImageSizeError(
                    ref.depth_path,
                    f"depth is {hw[1]}x{hw[0]} but the colour image {Path(ref.rgb_path).name} "
                    f"is {chw[1]}x{chw[0]}",
                )
                handle(err, on_bad_frame, skips)
                continue
        kept.append(ref)
        sizes.append(hw)
    votes = Counter(hw for hw in sizes if hw is not None)
    if votes:
        top = max(votes.values())
        seq_hw = next(hw for hw in sizes if hw is not None and votes[hw] == top)
    else:
        seq_hw = (480, 640)
    K = np.asarray(K_for_size(seq_hw), np.float64)
    out = []
    for ref, hw in zip(kept, sizes):
        if hw is not None and hw != seq_hw:
            err = ImageSizeError(
                ref.depth_path,
                f"depth is {hw[1]}x{hw[0]}, the sequence's depth maps are {seq_hw[1]}x{seq_hw[0]}",
            )
            handle(err, on_bad_frame, skips)
            continue
        ref.K = K
        if votes:
            ref.extra["depth_hw"] = seq_hw
        out.append(ref)
    return out


# ----------------------------------------------------------------------------- intrinsics


def make_K(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def scale_K(K: np.ndarray, sx: float, sy: float) -> np.ndarray:
    """Intrinsics after resizing the image by (sx, sy), pixel centres kept consistent:
    u' = (u + 0.5) sx - 0.5."""
    K2 = np.array(K, dtype=np.float64, copy=True)
    K2[0, 0] *= sx
    K2[1, 1] *= sy
    K2[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
    K2[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
    return K2


def nominal_K(K640: np.ndarray, hw: tuple[int, int]) -> np.ndarray:
    """A 640x480 camera's intrinsics for images of size ``hw`` = (H, W)."""
    return scale_K(K640, hw[1] / 640.0, hw[0] / 480.0)


def read_matrix(path: str | Path, shape: tuple[int, int], what: str) -> np.ndarray:
    """A whitespace-separated numeric matrix of exactly ``shape`` from a text file."""
    p = Path(path)
    if not p.is_file():
        raise MissingFileError(p, f"{what} file is missing")
    try:
        text = p.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise ParseError(p, f"{what} file cannot be read as text ({e})") from e
    return parse_matrix(text, shape, p, what)


def parse_matrix(text: str, shape: tuple[int, int], path: str | Path, what: str) -> np.ndarray:
    try:
        vals = [float(t) for t in text.split()]
    except ValueError as e:
        raise ParseError(path, f"{what} holds a non-number ({e})") from e
    n = shape[0] * shape[1]
    if len(vals) != n:
        raise ParseError(
            path, f"{what} has {len(vals)} numbers, expected {n} ({shape[0]}x{shape[1]})"
        )
    return np.asarray(vals, dtype=np.float64).reshape(shape)


def read_K_file(path: str | Path) -> np.ndarray:
    """3x3 intrinsics, or the top-left 3x3 of a 4x4 (ScanNet ``intrinsic_depth.txt``)."""
    p = Path(path)
    if not p.is_file():
        raise MissingFileError(p, "intrinsics file is missing")
    vals = p.read_text().split()
    shape = (4, 4) if len(vals) == 16 else (3, 3)
    M = parse_matrix(" ".join(vals), shape, p, "intrinsics")
    K = M[:3, :3]
    if not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ParseError(p, f"intrinsics are not a valid camera matrix: {K.tolist()}")
    return K


def write_K_file(path: str | Path, K: np.ndarray, homogeneous: bool = False) -> None:
    M = np.eye(4) if homogeneous else np.eye(3)
    M[:3, :3] = K
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    np.savetxt(path, M, fmt="%.8f")


def check_pose(T: np.ndarray, path: str | Path) -> np.ndarray:
    """Raise :class:`InvalidPoseError` unless T is a finite rigid transform."""
    T = np.asarray(T, dtype=np.float64)
    if not np.all(np.isfinite(T)):
        bad = "nan" if np.any(np.isnan(T)) else "inf"
        raise InvalidPoseError(path, f"pose holds {bad} values")
    if not is_rigid(T, atol=RIGID_ATOL):
        R = T[:3, :3]
        err = float(np.abs(R.T @ R - np.eye(3)).max())
        raise InvalidPoseError(
            path,
            f"pose is not rigid (|R^T R - I| = {err:.3g}, det R = {np.linalg.det(R):.4f}, "
            f"last row {T[3].tolist()})",
        )
    return T
