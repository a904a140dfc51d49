"""TUM RGB-D (Freiburg) raw format.

Layout per sequence folder ``<root>/<sequence>/``: ``rgb/``, ``depth/`` (PNG named by timestamp),
``rgb.txt`` and ``depth.txt`` (``timestamp filename`` lines, ``#`` comments) and
``groundtruth.txt`` (``timestamp tx ty tz qx qy qz qw``: pose of the colour camera in the mocap
world, quaternion scalar-last). Sequences are the folders holding an ``rgb.txt``.

- depth: 16-bit PNG, 5000 units per metre, 0 = missing; already registered to the colour image.
- association: colour and depth are paired greedily by the smallest time difference below
  0.02 s, each entry used once (the TUM ``associate.py`` rule); colour frames without a depth
  match are dropped and counted, apart: ``unassociated`` (no depth within 0.02 s at all) and
  ``depth_taken`` (depths lie within 0.02 s, but the one-to-one rule gave each of them to
  another colour frame at least as near to it in time).
- pose: interpolated at the colour timestamp (linear position, slerp rotation) between the two
  bracketing ground-truth samples; frames before or after the ground truth's time span are
  dropped and counted as ``no_pose``, frames inside it that fall in a gap of more than
  ``MAX_POSE_GAP_S`` (0.1 s) between two ground-truth samples as ``pose_gap``. Such drops are
  normal for TUM and are counted whatever ``on_bad_frame`` says; NaN / zero quaternions are
  bad input.
- a line of ``rgb.txt``, ``depth.txt`` or ``groundtruth.txt`` that does not parse is one bad
  entry (``parse_error``, the file and line named): that line is left out, the rest of the
  sequence is kept. A sequence folder that is missing is ``missing_sequence``; an ``rgb.txt``
  listing no frames is ``empty_sequence``.
- image sizes and K are settled per sequence by :func:`~oca_bench.data.frames.settle_sizes`.
- intrinsics (``intrinsics=`` of :func:`index_sequence`, the data config's ``intrinsics``; see
  :func:`tum_intrinsics`): ``by_camera`` (the default): the depth maps are registered to the
  colour camera by OpenNI's factory calibration, and fr1 / fr2 colour images are distorted; TUM
  recommends the ROS default fx = fy = 525, cx = 319.5, cy = 239.5 for turning their depth into
  3D, so fr1 / fr2 (and any unrecognised camera) use it. fr3 images are undistorted and come with
  their calibrated pinhole 535.4 / 539.2 / 320.1 / 247.6, which fr3 uses. ``calibrated`` gives
  the calibrated colour intrinsics of every camera (without undistorting the images),
  ``ros_default`` the ROS default for every camera (fr3 included). A sequence name without
  ``freiburgN`` gets the ROS default under all three. A ``camera-intrinsics.txt`` (3x3) in the
  sequence folder overrides all of this.
"""

from __future__ import annotations

import logging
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
    encode_depth,
    make_K,
    nominal_K,
    read_K_file,
    settle_sizes,
    write_png,
)
from oca_bench.geometry import make_T, quat_to_R, slerp

DEPTH_SCALE = 5000.0
MAX_DIFFERENCE_S = 0.02
MAX_POSE_GAP_S = 0.1
ROS_DEFAULT = make_K(525.0, 525.0, 319.5, 239.5)
CALIBRATED = {
    "1": make_K(517.3, 516.5, 318.6, 255.3),
    "2": make_K(520.9, 521.0, 325.1, 249.7),
    "3": make_K(535.4, 539.2, 320.1, 247.6),
}
_FR_RE = re.compile(r"freiburg(\d)")
INTRINSICS = ("by_camera", "calibrated", "ros_default")  # the choices of ``intrinsics``
DEFAULT_INTRINSICS = "by_camera"
# bump when the frames or the skip counts the reader gives change for the same files (it enters
# the pair index key, oca_bench.data.pairs): 2 = drops split into no_pose / pose_gap and
# unassociated / depth_taken
READER_VERSION = 2


def check_intrinsics(which: str) -> str:
    """``which`` if it is one of :data:`INTRINSICS`, else a one-line ``ValueError``."""
    if which not in INTRINSICS:
        raise ValueError(f"TUM intrinsics must be one of {', '.join(INTRINSICS)}, got {which!r}")
    return which


def tum_intrinsics(sequence: str, which: str = DEFAULT_INTRINSICS) -> np.ndarray:
    """640x480 intrinsics of a TUM sequence, from the ``freiburgN`` in its name (module doc)."""
    check_intrinsics(which)
    m = _FR_RE.search(sequence)
    cam = m.group(1) if m else None
    if which == "ros_default":
        return ROS_DEFAULT.copy()
    if which == "calibrated":
        return CALIBRATED.get(cam, ROS_DEFAULT).copy()
    return (CALIBRATED["3"] if cam == "3" else ROS_DEFAULT).copy()  # by_camera


def list_sequences(root: Path) -> list[str]:
    return sorted(p.name for p in Path(root).iterdir() if (p / "rgb.txt").is_file())


def sequence_folder_parent(root: Path) -> Path | None:
    """The folder to give as root where ``root`` is one sequence folder itself (it holds an
    ``rgb.txt``): its parent; None otherwise."""
    root = Path(root)
    return root.resolve().parent if (root / "rgb.txt").is_file() else None


def scene_of(sequence: str) -> str:
    return sequence


def official_split(root: Path) -> dict[str, str]:
    return {}


# ----------------------------------------------------------------------------- text files


def _data_lines(text: str):
    for n, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        if s and not s.startswith("#"):
            yield n, s.split()


def parse_file_list(
    text: str,
    path: str | Path = "<list>",
    on_bad_frame: str = "raise",
    skips: SkipCounter | None = None,
) -> list[tuple[float, str]]:
    """``rgb.txt`` / ``depth.txt`` -> [(timestamp, relative filename)] in file order.

    A line that does not parse is a :class:`ParseError` naming the file and line, raised
    (``on_bad_frame="raise"``, the default) or counted in ``skips`` and left out (``"skip"``)."""
    out = []
    for n, parts in _data_lines(text):
        try:
            if len(parts) != 2:
                raise ParseError(
                    path, f"line {n} has {len(parts)} fields, expected 'timestamp filename'"
                )
            try:
                t = float(parts[0])
            except ValueError as e:
                raise ParseError(path, f"line {n}: timestamp {parts[0]!r} is not a number") from e
            if not np.isfinite(t):
                raise ParseError(path, f"line {n}: timestamp {parts[0]!r} is not finite")
        except ParseError as err:
            handle(err, on_bad_frame, skips)
            continue
        out.append((t, parts[1]))
    return out


def parse_groundtruth(
    text: str,
    path: str | Path = "<groundtruth>",
    on_bad_frame: str = "raise",
    skips: SkipCounter | None = None,
):
    """``groundtruth.txt`` -> (t (N,), positions (N, 3), quaternions xyzw (N, 4)), sorted by t.

    Bad lines as in :func:`parse_file_list`. NaN / inf pose values are kept (the reader rejects
    the poses interpolated from them); a timestamp must be finite."""
    rows = []
    for n, parts in _data_lines(text):
        try:
            if len(parts) != 8:
                raise ParseError(
                    path, f"line {n} has {len(parts)} fields, expected 't tx ty tz qx qy qz qw'"
                )
            try:
                row = [float(v) for v in parts]
            except ValueError as e:
                raise ParseError(path, f"line {n} holds a non-number ({e})") from e
            if not np.isfinite(row[0]):
                raise ParseError(path, f"line {n}: timestamp {parts[0]!r} is not finite")
        except ParseError as err:
            handle(err, on_bad_frame, skips)
            continue
        rows.append(row)
    arr = np.asarray(rows, dtype=np.float64).reshape(-1, 8)
    order = np.argsort(arr[:, 0], kind="stable")
    arr = arr[order]
    return arr[:, 0], arr[:, 1:4], arr[:, 4:8]


def format_file_list(entries: list[tuple[float, str]], what: str) -> str:
    head = f"# {what}\n# file: 'oca_bench'\n# timestamp filename\n"
    return head + "".join(f"{t:.6f} {name}\n" for t, name in entries)


def format_groundtruth(t: np.ndarray, pos: np.ndarray, quat_xyzw: np.ndarray) -> str:
    head = "# ground truth trajectory\n# file: 'oca_bench'\n# timestamp tx ty tz qx qy qz qw\n"
    rows = [
        f"{ti:.6f} " + " ".join(f"{v:.10f}" for v in (*p, *q))
        for ti, p, q in zip(t, pos, quat_xyzw)
    ]
    return head + "\n".join(rows) + "\n"


# ----------------------------------------------------------------------------- association


def associate(
    a: np.ndarray, b: np.ndarray, max_difference: float = MAX_DIFFERENCE_S, offset: float = 0.0
) -> list[tuple[int, int]]:
    """Greedy one-to-one matching of timestamps a and b with |a - (b + offset)| < max_difference,
    smallest differences first (TUM ``associate.py``). Returns (i, j) pairs sorted by i."""
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64) + offset
    order = np.argsort(b, kind="stable")
    bs = b[order]
    cands = []
    for i, ta in enumerate(a):
        lo = np.searchsorted(bs, ta - max_difference, side="left")
        hi = np.searchsorted(bs, ta + max_difference, side="right")
        for k in range(lo, hi):
            d = abs(ta - bs[k])
            if d < max_difference:
                cands.append((d, i, int(order[k])))
    cands.sort()
    used_a, used_b, out = set(), set(), []
    for _, i, j in cands:
        if i not in used_a and j not in used_b:
            used_a.add(i)
            used_b.add(j)
            out.append((i, j))
    return sorted(out)


def interpolate_pose(
    t: float, gt_t: np.ndarray, gt_pos: np.ndarray, gt_q: np.ndarray, max_gap_s: float
) -> np.ndarray | None:
    """T_world_cam at time t from bracketing samples, or None outside / in a gap. Raises
    ValueError on non-finite or zero quaternions."""
    n = len(gt_t)
    if n == 0 or t < gt_t[0] or t > gt_t[-1]:
        return None
    k = int(np.searchsorted(gt_t, t, side="right")) - 1
    if gt_t[k] == t or k == n - 1:
        idx, alpha = (k, k), 0.0
    else:
        if gt_t[k + 1] - gt_t[k] > max_gap_s:
            return None
        idx, alpha = (k, k + 1), (t - gt_t[k]) / (gt_t[k + 1] - gt_t[k])
    for i in idx:
        if not (np.all(np.isfinite(gt_pos[i])) and np.all(np.isfinite(gt_q[i]))):
            raise ValueError(f"ground-truth sample at t={gt_t[i]:.6f} holds nan/inf")
        if np.linalg.norm(gt_q[i]) < 1e-6:
            raise ValueError(f"ground-truth quaternion at t={gt_t[i]:.6f} has zero norm")
    p = (1 - alpha) * gt_pos[idx[0]] + alpha * gt_pos[idx[1]]
    q = slerp(gt_q[idx[0]], gt_q[idx[1]], alpha)
    return make_T(quat_to_R(q), p)


# ----------------------------------------------------------------------------- reader


def _read_text(path: Path, what: str) -> str:
    if not path.is_file():
        raise MissingFileError(path, f"TUM {what} is missing")
    return path.read_bytes().decode("utf-8", errors="replace")  # bad bytes -> a bad line


def index_sequence(
    root: Path,
    sequence: str,
    on_bad_frame: str = "skip",
    skips: SkipCounter | None = None,
    intrinsics: str = DEFAULT_INTRINSICS,
) -> list[FrameRef]:
    """Frame references of one TUM sequence (module doc); ``intrinsics``: one of
    :data:`INTRINSICS` (a ``ValueError`` otherwise), the K of a sequence without its own
    ``camera-intrinsics.txt``."""
    check_intrinsics(intrinsics)
    seq_dir = Path(root) / sequence
    rgb_file = seq_dir / "rgb.txt"
    depth_file = seq_dir / "depth.txt"
    gt_file = seq_dir / "groundtruth.txt"
    K_file = seq_dir / INTRINSICS_FILE
    try:  # problems of the whole sequence
        if not seq_dir.is_dir():
            raise MissingSequenceError(seq_dir, "TUM sequence folder is missing")
        rgb_text = _read_text(rgb_file, "rgb.txt")
        if next(_data_lines(rgb_text), None) is None:
            raise EmptySequenceError(rgb_file, "lists no colour images")
        rgb_list = parse_file_list(rgb_text, rgb_file, on_bad_frame, skips)
        depth_list = parse_file_list(
            _read_text(depth_file, "depth.txt"), depth_file, on_bad_frame, skips
        )
        gt_t, gt_pos, gt_q = parse_groundtruth(
            _read_text(gt_file, "groundtruth.txt"), gt_file, on_bad_frame, skips
        )
        K_override = read_K_file(K_file) if K_file.is_file() else None
    except DatasetError as err:
        handle(err, on_bad_frame, skips)
        return []
    rgb_t = np.array([t for t, _ in rgb_list], np.float64)
    depth_t = np.array([t for t, _ in depth_list], np.float64)
    pairs = associate(rgb_t, depth_t)
    if skips is not None:
        _count_unassociated(rgb_t, depth_t, pairs, rgb_file, skips)
    refs, outside, in_gap = [], [], []
    for i, j in pairs:
        t_rgb, rgb_name = rgb_list[i]
        depth_path = seq_dir / depth_list[j][1]
        try:
            try:
                T = interpolate_pose(t_rgb, gt_t, gt_pos, gt_q, MAX_POSE_GAP_S)
            except ValueError as e:
                raise InvalidPoseError(gt_file, f"pose at colour time {t_rgb:.6f}: {e}") from e
            if T is None:
                inside = len(gt_t) > 0 and gt_t[0] <= t_rgb <= gt_t[-1]
                (in_gap if inside else outside).append(t_rgb)
                continue
            if not depth_path.is_file():
                raise MissingFileError(depth_path, "depth image file is missing")
        except DatasetError as err:
            handle(err, on_bad_frame, skips)
            continue
        refs.append(
            FrameRef(
                frame_id=f"{t_rgb:.6f}",
                rgb_path=str(seq_dir / rgb_name),
                depth_path=str(depth_path),
                K=None,  # set by settle_sizes
                T_world_cam=T,
                depth_scale=DEPTH_SCALE,
                depth_invalid=(0,),
            )
        )
    if skips is not None:
        _count_without_pose(outside, in_gap, gt_t, gt_file, skips)

    def K_for_size(hw):
        if K_override is not None:
            return K_override
        return nominal_K(tum_intrinsics(sequence, intrinsics), hw)

    return settle_sizes(refs, K_for_size, on_bad_frame, skips)


def _count_unassociated(
    rgb_t: np.ndarray, depth_t: np.ndarray, pairs: list, rgb_file: Path, skips: SkipCounter
) -> None:
    """Counts the colour frames :func:`associate` left without a depth, by why: no depth within
    ``MAX_DIFFERENCE_S`` at all (``unassociated``), or every depth within it matched to another
    colour frame at least as near to it (``depth_taken``: an unused one in reach would have been
    matched)."""
    matched = np.zeros(len(rgb_t), bool)
    matched[[i for i, _ in pairs]] = True
    left = rgb_t[~matched]
    if not len(left):
        return
    ds = np.sort(depth_t)
    k = np.searchsorted(ds, left)
    nearest = np.full(len(left), np.inf)
    for kk in (k - 1, k):  # the neighbours on either side in time
        ok = (kk >= 0) & (kk < len(ds))
        nearest[ok] = np.minimum(nearest[ok], np.abs(left[ok] - ds[kk[ok]]))
    taken = int(np.sum(nearest < MAX_DIFFERENCE_S))
    none = len(left) - taken
    within = f"within {MAX_DIFFERENCE_S:g} s"
    if none:
        problem = f"{none} colour frames with no depth {within}"
        skips.add("unassociated", rgb_file, problem, n=none, level=logging.INFO)
    if taken:
        problem = (
            f"{taken} colour frames whose nearest depth ({within}) was matched to another colour"
            " frame (one-to-one association, TUM associate.py)"
        )
        skips.add("depth_taken", rgb_file, problem, n=taken, level=logging.INFO)


def _count_without_pose(
    outside: list[float], in_gap: list[float], gt_t: np.ndarray, gt_file: Path, skips: SkipCounter
) -> None:
    """Counts the associated colour frames without a pose, by why: before / after the ground
    truth's time span (``no_pose``) or inside it, in a gap of more than ``MAX_POSE_GAP_S``
    between two ground-truth samples (``pose_gap``)."""
    if outside:
        if len(gt_t) == 0:
            problem = f"{len(outside)} colour frames without a pose: the ground truth is empty"
        else:
            before = sum(t < gt_t[0] for t in outside)
            problem = (
                f"{len(outside)} colour frames before or after the ground truth's time span "
                f"{gt_t[0]:.6f}..{gt_t[-1]:.6f} ({before} before, {len(outside) - before} after)"
            )
        skips.add("no_pose", gt_file, problem, n=len(outside), level=logging.INFO)
    if in_gap:
        k = np.searchsorted(gt_t, np.asarray(in_gap), side="right") - 1
        gaps = gt_t[k + 1] - gt_t[k]
        g = int(np.argmax(gaps))
        problem = (
            f"{len(in_gap)} colour frames in a gap of more than {MAX_POSE_GAP_S:g} s between "
            f"ground-truth samples ({len(set(k.tolist()))} such gaps inside its time span, the "
            f"longest {gaps[g]:.3f} s from {gt_t[k[g]]:.6f})"
        )
        skips.add("pose_gap", gt_file, problem, n=len(in_gap), level=logging.INFO)


def write_sequence(
    root: Path,
    sequence: str,
    frames: Iterable[Frame],
    times: np.ndarray,
    depth_offset_s: float = 0.007,
    gt: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    intrinsics: str = DEFAULT_INTRINSICS,
) -> None:
    """Write frames as a TUM sequence; colour at ``times``, depth stamped ``depth_offset_s``
    later, ground truth ``gt`` = (t, positions, quaternions xyzw) or the frames' own poses. A
    ``camera-intrinsics.txt`` is written where the frames' K is not the one the reader gives the
    sequence with ``intrinsics`` (the reader's default: the synthetic data's)."""
    from oca_bench.geometry import R_to_quat

    seq_dir = Path(root) / sequence
    rgb_entries, depth_entries, poses, first = [], [], [], None
    for f, t in zip(frames, times):
        first = first or f
        poses.append(f.T_world_cam)
        rgb_name, depth_name = f"rgb/{t:.6f}.png", f"depth/{t + depth_offset_s:.6f}.png"
        write_png(seq_dir / rgb_name, f.rgb)
        write_png(seq_dir / depth_name, encode_depth(f.depth_m, DEPTH_SCALE))
        rgb_entries.append((t, rgb_name))
        depth_entries.append((t + depth_offset_s, depth_name))
    (seq_dir / "rgb.txt").write_text(format_file_list(rgb_entries, "color images"))
    (seq_dir / "depth.txt").write_text(format_file_list(depth_entries, "depth maps"))
    if gt is None:
        t = np.asarray(times, np.float64)
        pos = np.stack([T[:3, 3] for T in poses])
        q = np.stack([R_to_quat(T[:3, :3]) for T in poses])
        gt = (t[: len(poses)], pos, q)
    (seq_dir / "groundtruth.txt").write_text(format_groundtruth(*gt))
    if first is not None:
        hw = first.depth_m.shape
        if not np.allclose(first.K, nominal_K(tum_intrinsics(sequence, intrinsics), hw), atol=1e-9):
            from oca_bench.data.frames import write_K_file

            write_K_file(seq_dir / INTRINSICS_FILE, first.K)
