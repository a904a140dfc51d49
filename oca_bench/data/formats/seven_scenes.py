"""Microsoft 7-Scenes raw format.

Layout: ``<root>/<scene>/seq-XX/frame-NNNNNN.{color.png,depth.png,pose.txt}`` (colour also as
``color.jpg``, as many public copies re-encode it; read in place) plus
``<root>/<scene>/TrainSplit.txt`` / ``TestSplit.txt`` (lines ``sequence1``, ``sequence2`` ... =
``seq-01``, ``seq-02`` ...). Sequences are named ``<scene>/seq-XX``.

Also read in place:

- the 3DMatch layout (``<root>/7-scenes-redkitchen/seq-01/...`` with a
  ``camera-intrinsics.txt`` beside the sequences and no split files: the split then comes from
  ``split_protocol``, see :mod:`.pairs`);
- a flat folder of frames (``<root>/frame-NNNNNN.*`` + ``<root>/camera-intrinsics.txt``, as
  ``andyzeng/tsdf-fusion-python``'s ``data/`` holds 1000 redkitchen frames): one sequence, and
  scene, named after the folder (:func:`flat_sequence`). A folder named like a 7-Scenes
  sequence (``seq-01``) or generically (:data:`GENERIC_FOLDERS`: ``data``, ``frames``, ...)
  says nothing of its scene: its sequence is then ``<parent>/<folder>`` and its scene the
  nearest enclosing folder with a telling name (``redkitchen/seq-01`` -> scene
  ``redkitchen``; ``tsdf-fusion-python/data`` -> scene ``tsdf-fusion-python``), so per-scene
  metrics read ``test/redkitchen/IR``, never ``test/data/IR``. A one-sequence dataset wants
  ``split_protocol: temporal``.

- depth: 16-bit PNG in millimetres; 0 and 65535 mean "no depth".
- pose: 4x4 camera-to-world (``T_world_cam``) as text.
- a sequence named in a split file whose folder is missing is reported by the reader
  (:func:`list_sequences` lists it; ``missing_sequence``), as is a folder without frames
  (``empty_sequence``): raised with ``on_bad_frame="raise"``, else counted.
- intrinsics: fx = fy = 585, cx = 320, cy = 240 at 640x480 -- the **depth** camera's. 7-Scenes'
  colour images are *not registered* to the depth (a second camera with a visible horizontal
  offset). oca_bench, like the published 2D3D-MATR pairs it follows, uses the depth camera's
  intrinsics for both images and accepts the small misregistration of the raw colour; users with
  RGB-registered rendered depth can drop a ``<scene>/camera-intrinsics.txt`` (3x3) next to the
  sequences and it overrides the default (the synthetic generator writes one when its camera
  differs). The file is looked up in the sequence folder first, then in the scene folder (the
  3DMatch layout); a flat folder's own file is used.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from oca_bench.data.errors import (
    DatasetError,
    EmptySequenceError,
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
    read_matrix,
    settle_sizes,
    write_K_file,
    write_png,
)

K_640 = make_K(585.0, 585.0, 320.0, 240.0)
DEPTH_SCALE = 1000.0
INVALID = (0, 65535)
# colour as PNG (the official archives) or JPEG (many public copies of 7-Scenes / 3DMatch)
_FRAME_RE = re.compile(r"^frame-(\d+)\.(color\.png|color\.jpg|depth\.png|pose\.txt)$")
COLOUR_KINDS = ("color.png", "color.jpg")  # the PNG wins where a frame has both
_SPLIT_RE = re.compile(r"^sequence(\d+)$")
_SEQ_DIR_RE = re.compile(r"^seq-\d+$")
# folder names that say nothing of the scene whose frames a flat folder holds (compared
# lower-case): such a folder, or a seq-XX one, is named after the nearest telling parent
GENERIC_FOLDERS = frozenset(
    {"data", "dataset", "datasets", "frames", "images", "imgs", "raw", "rgbd", "sequence"}
    | {"sequences", "seq", "scene", "scenes", "color", "colour", "train", "test", "input"}
)


def _is_flat(root: Path) -> bool:
    """Does ``root`` hold frames itself (a flat folder, see module doc)?"""
    return any(_FRAME_RE.match(p.name) for p in Path(root).glob("frame-*.pose.txt"))


def _telling(name: str) -> bool:
    """Does a folder name say which scene it holds (not generic, not ``seq-XX``, not empty)?"""
    return bool(name) and name.lower() not in GENERIC_FOLDERS and not _SEQ_DIR_RE.match(name)


def flat_sequence(root: Path) -> str:
    """The sequence name of a flat folder (module doc): its own name where that tells the
    scene (``redkitchen-copy``), else ``<parent>/<name>`` with ``<parent>`` the nearest
    enclosing folder whose name does (``.../redkitchen/seq-01`` -> ``redkitchen/seq-01``,
    ``.../tsdf-fusion-python/data`` -> ``tsdf-fusion-python/data``); the folder's own name
    where no enclosing folder does (``/data``). Names as given (symbolic links not followed)."""
    root = Path(os.path.abspath(root))
    if _telling(root.name):
        return root.name
    parent = next((p.name for p in root.parents if _telling(p.name)), None)
    return f"{parent}/{root.name}" if parent else root.name


def sequence_dir(root: Path, sequence: str) -> Path:
    """The folder of ``sequence``: ``root`` itself for a flat folder's one sequence."""
    root = Path(root)
    if sequence == flat_sequence(root) and _is_flat(root):
        return root
    return root / sequence


def list_sequences(root: Path) -> list[str]:
    """``<scene>/seq-XX`` of every sequence folder, and of every sequence a scene's split file
    names even when its folder is missing (the reader then reports it, see module doc); a flat
    folder gives its one sequence, :func:`flat_sequence`."""
    root = Path(root)
    if _is_flat(root):
        return [flat_sequence(root)]
    out = set()
    for scene in sorted(p for p in Path(root).iterdir() if p.is_dir()):
        for seq in sorted(p for p in scene.iterdir() if p.is_dir() and p.name.startswith("seq-")):
            out.add(f"{scene.name}/{seq.name}")
        for i in _split_listing(scene):
            out.add(f"{scene.name}/seq-{i:02d}")
    return sorted(out)


def _split_listing(scene_dir: Path) -> dict[int, str]:
    """sequence number -> split file naming it; lines that do not parse are left to
    :func:`official_split`, which raises on them."""
    out: dict[int, str] = {}
    for fname in ("TrainSplit.txt", "TestSplit.txt"):
        f = scene_dir / fname
        if not f.is_file():
            continue
        for line in f.read_bytes().decode("utf-8", errors="replace").splitlines():
            m = _SPLIT_RE.match(line.strip())
            if m:
                out.setdefault(int(m.group(1)), fname)
    return out


def scene_of(sequence: str) -> str:
    """``<scene>/seq-XX`` -> ``<scene>``; a flat folder's sequence (:func:`flat_sequence`)
    -> its folder's name or the telling parent's."""
    return sequence.split("/")[0]


def parse_split_file(text: str, path: str | Path = "<split>") -> list[int]:
    """``sequence1\\nsequence3`` -> [1, 3]. Blank lines are ignored; anything else is an error."""
    ids = []
    for n, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        if not s:
            continue
        m = _SPLIT_RE.match(s)
        if m is None:
            raise ParseError(path, f"line {n} is {s!r}, expected 'sequence<number>'")
        ids.append(int(m.group(1)))
    return ids


def format_split_file(ids: list[int]) -> str:
    return "".join(f"sequence{i}\n" for i in ids)


def official_split(root: Path) -> dict[str, str]:
    """sequence -> "train" | "test" from the scenes' TrainSplit.txt / TestSplit.txt ({} if none)."""
    out: dict[str, str] = {}
    for scene in sorted(p for p in Path(root).iterdir() if p.is_dir()):
        for fname, split in (("TrainSplit.txt", "train"), ("TestSplit.txt", "test")):
            f = scene / fname
            if f.is_file():
                for i in parse_split_file(f.read_text(), f):
                    out[f"{scene.name}/seq-{i:02d}"] = split
    return out


def index_sequence(
    root: Path, sequence: str, on_bad_frame: str = "skip", skips: SkipCounter | None = None
) -> list[FrameRef]:
    seq_dir = sequence_dir(root, sequence)
    flat = seq_dir == Path(root)
    K_files = [seq_dir / INTRINSICS_FILE] + ([] if flat else [seq_dir.parent / INTRINSICS_FILE])
    K_file = next((f for f in K_files if f.is_file()), None)
    files: dict[int, set[str]] = {}
    try:
        if not seq_dir.is_dir():
            m = re.match(r"^seq-(\d+)$", seq_dir.name)
            listed = _split_listing(seq_dir.parent).get(int(m.group(1))) if m else None
            where = f" (listed in {seq_dir.parent / listed})" if listed else ""
            raise MissingSequenceError(seq_dir, f"7-Scenes sequence folder is missing{where}")
        for p in seq_dir.iterdir():
            m = _FRAME_RE.match(p.name)
            if m:
                files.setdefault(int(m.group(1)), set()).add(m.group(2))
        if not files:
            raise EmptySequenceError(seq_dir, "7-Scenes sequence folder holds no frame files")
        K_override = read_K_file(K_file) if K_file is not None else None
    except DatasetError as err:
        handle(err, on_bad_frame, skips)
        return []
    refs = []
    for idx in sorted(files):
        stem = seq_dir / f"frame-{idx:06d}"
        try:
            colour = next((k for k in COLOUR_KINDS if k in files[idx]), None)
            if colour is None:
                raise MissingFileError(
                    f"{stem}.color.png",
                    "colour image file is missing (no .color.png or .color.jpg)",
                )
            if "depth.png" not in files[idx]:
                raise MissingFileError(f"{stem}.depth.png", "depth image file is missing")
            pose_file = f"{stem}.pose.txt"
            T = check_pose(read_matrix(pose_file, (4, 4), "7-Scenes pose"), pose_file)
        except DatasetError as err:
            handle(err, on_bad_frame, skips)
            continue
        refs.append(
            FrameRef(
                frame_id=f"{idx:06d}",
                rgb_path=f"{stem}.{colour}",
                depth_path=f"{stem}.depth.png",
                K=None,  # set by settle_sizes
                T_world_cam=T,
                depth_scale=DEPTH_SCALE,
                depth_invalid=INVALID,
            )
        )

    def K_for_size(hw):
        return K_override if K_override is not None else nominal_K(K_640, hw)

    return settle_sizes(refs, K_for_size, on_bad_frame, skips)


def write_sequence(root: Path, sequence: str, frames: Iterable[Frame]) -> None:
    """Write frames as a 7-Scenes sequence ``<scene>/seq-XX`` (invalid depth stored as 65535).

    Writes ``<scene>/camera-intrinsics.txt`` when the frames' camera is not the 7-Scenes one.
    """
    seq_dir = Path(root) / sequence
    seq_dir.mkdir(parents=True, exist_ok=True)
    first = None
    for i, f in enumerate(frames):
        first = first or f
        stem = seq_dir / f"frame-{i:06d}"
        write_png(f"{stem}.color.png", f.rgb)
        write_png(f"{stem}.depth.png", encode_depth(f.depth_m, DEPTH_SCALE, invalid_value=65535))
        np.savetxt(f"{stem}.pose.txt", f.T_world_cam, fmt="%.12g")
    if first is not None:
        if not np.allclose(first.K, nominal_K(K_640, first.depth_m.shape), atol=1e-9):
            write_K_file(seq_dir.parent / INTRINSICS_FILE, first.K)


def write_split(root: Path, scene: str, train_ids: list[int], test_ids: list[int]) -> None:
    d = Path(root) / scene
    d.mkdir(parents=True, exist_ok=True)
    (d / "TrainSplit.txt").write_text(format_split_file(train_ids))
    (d / "TestSplit.txt").write_text(format_split_file(test_ids))
