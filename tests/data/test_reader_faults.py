"""Reproduced reader faults, each a test that failed before its fix.

1. K (and the sequence's image size) taken from a frame that is itself skipped.
2. One garbage line of a TUM ``rgb.txt`` / ``depth.txt`` / ``groundtruth.txt`` dropping the
   whole sequence.
3. A sequence named in a split file (or a sequence folder) that is missing or empty: a crash or
   nothing at all instead of a counted skip.
4. An RGB-D Scenes v2 quaternion far from unit norm silently normalised.
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from conftest import HW, random_frames

from oca_bench.data.errors import (
    DatasetError,
    EmptySequenceError,
    ImageSizeError,
    InvalidPoseError,
    MissingSequenceError,
    ParseError,
    SkipCounter,
)
from oca_bench.data.formats import rgbd_v2, scannet, seven_scenes, tum
from oca_bench.data.frames import (
    list_sequences,
    make_K,
    nominal_K,
    read_sequence,
    write_png,
)
from oca_bench.data.synthetic import generator as synthetic

HALF = (HW[0] // 2, HW[1] // 2)
TUM_SEQ = "rgbd_dataset_freiburg1_desk"


# each format's own 640x480 camera, so that no camera-intrinsics.txt is written and K is the
# nominal one scaled to the image size (TUM: fr1 -> the ROS default)
K640 = {
    "seven_scenes": (585.0, 585.0, 320.0, 240.0),
    "tum": (525.0, 525.0, 319.5, 239.5),
    "rgbd_v2": (570.3, 570.3, 320.0, 240.0),
    "scannet": (585.0, 585.0, 320.0, 240.0),  # K from intrinsic_depth.txt
}


def expected_K(fmt):
    return nominal_K(make_K(*K640[fmt]), HW)


def write(fmt, root, n=3):
    """A sequence of ``n`` random frames in ``fmt``; returns (sequence, frames, file of frame i)."""
    frames = random_frames(n, K640=K640[fmt])
    if fmt == "seven_scenes":
        seq = "chess/seq-01"
        seven_scenes.write_sequence(root, seq, frames)

        def path(i, kind):
            return root / seq / f"frame-{i:06d}.{'color' if kind == 'rgb' else kind}.png"

    elif fmt == "tum":
        seq = TUM_SEQ
        times = 10.0 + np.arange(n) / 30.0
        tum.write_sequence(root, seq, frames, times)

        def path(i, kind):
            sub, t = ("rgb", times[i]) if kind == "rgb" else ("depth", times[i] + 0.007)
            return root / seq / sub / f"{t:.6f}.png"

    elif fmt == "rgbd_v2":
        seq = "scene_03"
        rgbd_v2.write_sequence(root, seq, frames)

        def path(i, kind):
            return root / "imgs" / seq / f"{i:05d}-{'color' if kind == 'rgb' else kind}.png"

    else:
        seq = "scene0001_00"
        scannet.write_sequence(root, seq, frames)

        def path(i, kind):
            return root / seq / (f"color/{i}.jpg" if kind == "rgb" else f"depth/{i}.png")

    assert not list(root.rglob("camera-intrinsics.txt"))
    return seq, frames, path


# ----------------------------------------------------------------------------- 1. intrinsics


@pytest.mark.parametrize("fmt", ["seven_scenes", "tum", "rgbd_v2"])
def test_K_not_taken_from_skipped_first_frame(tmp_path, fmt):
    """Frame 0's depth has half the size (its colour does not): frame 0 is skipped and every
    other frame keeps the full-size K (it used to get frame 0's half-scale K)."""
    seq, _, path = write(fmt, tmp_path, n=3)
    write_png(path(0, "depth"), np.full(HALF, 1000, np.uint16))
    skips = SkipCounter()
    frames = read_sequence(fmt, tmp_path, seq, on_bad_frame="skip", skips=skips)
    assert len(frames) == 2
    assert skips.as_dict() == {"wrong_size": 1}
    assert path(0, "depth").name in skips.examples["wrong_size"][0]
    for f in frames:
        np.testing.assert_allclose(f.K, expected_K(fmt), atol=1e-9)
    with pytest.raises(ImageSizeError) as ei:
        read_sequence(fmt, tmp_path, seq, on_bad_frame="raise")
    assert path(0, "depth").name in ei.value.path and "32x24" in ei.value.problem


@pytest.mark.parametrize("fmt", ["seven_scenes", "tum", "rgbd_v2", "scannet"])
def test_first_frame_of_other_size_is_skipped_not_the_sequence(tmp_path, fmt):
    """Frame 0's depth (and colour) have another size than the rest: frame 0 is skipped as
    ``wrong_size``; it used to set the sequence's size, so the other frames were skipped (and
    frame 0 kept with a K for another size)."""
    seq, _, path = write(fmt, tmp_path, n=3)
    other = (HW[0] * 2, HW[1] * 2)
    write_png(path(0, "depth"), np.full(other, 1000, np.uint16))
    if fmt != "scannet":  # ScanNet colour is resized to the depth anyway
        write_png(path(0, "rgb"), np.zeros((*other, 3), np.uint8))
    skips = SkipCounter()
    frames = read_sequence(fmt, tmp_path, seq, on_bad_frame="skip", skips=skips)
    assert len(frames) == 2
    assert all(f.depth_m.shape == HW for f in frames)
    assert skips.as_dict() == {"wrong_size": 1}
    for f in frames:
        np.testing.assert_allclose(f.K, expected_K(fmt), atol=1e-7)
    with pytest.raises(ImageSizeError) as ei:
        read_sequence(fmt, tmp_path, seq, on_bad_frame="raise")
    assert path(0, "depth").name in ei.value.path
    assert "128x96" in ei.value.problem and "sequence" in ei.value.problem


# ----------------------------------------------------------------------------- 2. TUM lines


@pytest.mark.parametrize(
    "fname, garbage",
    [
        ("rgb.txt", b"this is not a timestamp line\n"),
        ("depth.txt", b"\xff\xfe\x00 binary junk\n"),
        ("groundtruth.txt", b"1.0 2.0 three 4 5 6 7 8\n"),
    ],
)
def test_tum_garbage_line_skips_only_that_line(tmp_path, fname, garbage):
    seq, _, _ = write("tum", tmp_path, n=4)
    f = tmp_path / seq / fname
    lines = f.read_bytes().splitlines(keepends=True)
    lines.insert(4, garbage)  # after the 3 header lines and the first entry: line 5
    f.write_bytes(b"".join(lines))
    skips = SkipCounter()
    frames = read_sequence("tum", tmp_path, seq, on_bad_frame="skip", skips=skips)
    assert len(frames) == 4
    assert skips.as_dict() == {"parse_error": 1}
    assert (
        fname in skips.examples["parse_error"][0] and "line 5" in skips.examples["parse_error"][0]
    )
    with pytest.raises(ParseError) as ei:
        read_sequence("tum", tmp_path, seq, on_bad_frame="raise")
    assert ei.value.path.endswith(fname) and "line 5" in ei.value.problem


def test_tum_garbage_line_replacing_an_entry_drops_that_frame(tmp_path):
    seq, frames, _ = write("tum", tmp_path, n=4)
    f = tmp_path / seq / "rgb.txt"
    lines = f.read_text().splitlines()
    lines[5] = "1.2.3 rgb/x.png"  # frame 2's entry
    f.write_text("\n".join(lines) + "\n")
    skips = SkipCounter()
    back = read_sequence("tum", tmp_path, seq, skips=skips)
    assert len(back) == 3 and skips.as_dict() == {"parse_error": 1}
    np.testing.assert_allclose(back[2].T_world_cam, frames[3].T_world_cam, atol=1e-7)


def test_rgbd_v2_garbage_pose_line_skips_only_that_frame(tmp_path):
    seq, _, _ = write("rgbd_v2", tmp_path, n=3)
    pose = tmp_path / "pc" / "03.pose"
    lines = pose.read_text().splitlines()
    lines[1] = "garbage " * 7
    pose.write_text("\n".join(lines) + "\n")
    skips = SkipCounter()
    frames = read_sequence("rgbd_v2", tmp_path, seq, skips=skips)
    assert [f.frame_id for f in frames] == ["00000", "00002"]
    assert skips.as_dict() == {"parse_error": 1}
    with pytest.raises(ParseError) as ei:
        read_sequence("rgbd_v2", tmp_path, seq, on_bad_frame="raise")
    assert ei.value.path.endswith("03.pose") and "line 2" in ei.value.problem


# ----------------------------------------------------------------------------- 3. sequences

PAIRS = dict(
    fragment_frames=3,
    min_fragment_points=10,
    image_stride=1,
    max_image_offset=3,
    overlap_threshold=0.0,
)


@pytest.fixture
def seven_two_seqs(tmp_path):
    root = tmp_path / "data"
    synthetic.generate(
        root, "seven_scenes", scenes=1, frames=8, seed=1, image_hw=HW, sequences_per_scene=2
    )
    return root  # scene00/seq-01 (TrainSplit), scene00/seq-02 (TestSplit)


@pytest.mark.parametrize("how", ["missing", "empty"])
def test_seven_scenes_split_sequence_missing_or_empty(seven_two_seqs, tmp_path, how):
    from oca_bench.data.pairs import PairParams, build_pair_index

    root, seq = seven_two_seqs, "scene00/seq-02"
    if how == "missing":
        shutil.rmtree(root / seq)
    else:
        for p in (root / seq).iterdir():
            p.unlink()
    reason = "missing_sequence" if how == "missing" else "empty_sequence"
    err_cls = MissingSequenceError if how == "missing" else EmptySequenceError
    assert seq in list_sequences("seven_scenes", root)
    skips = SkipCounter()
    assert read_sequence("seven_scenes", root, seq, skips=skips) == []
    assert skips.as_dict() == {reason: 1}
    with pytest.raises(err_cls) as ei:
        read_sequence("seven_scenes", root, seq, on_bad_frame="raise")
    assert ei.value.path.endswith("seq-02")
    if how == "missing":
        assert "TestSplit.txt" in ei.value.problem
    # the pair index counts it and keeps the other sequence's pairs
    index = build_pair_index(
        "seven_scenes", root, params=PairParams(**PAIRS), cache_dir=tmp_path / "c1"
    )
    assert index["skips"] == {reason: 1}
    assert index["records"] and {r["sequence"] for r in index["records"]} == {"scene00/seq-01"}
    with pytest.raises(err_cls):
        build_pair_index(
            "seven_scenes",
            root,
            params=PairParams(**PAIRS),
            cache_dir=tmp_path / "c2",
            on_bad_frame="raise",
        )


def test_seven_scenes_split_names_a_sequence_never_written(seven_two_seqs):
    root = seven_two_seqs
    (root / "scene00" / "TestSplit.txt").write_text("sequence2\nsequence3\n")
    assert list_sequences("seven_scenes", root)[-1] == "scene00/seq-03"
    skips = SkipCounter()
    assert read_sequence("seven_scenes", root, "scene00/seq-03", skips=skips) == []
    assert skips.as_dict() == {"missing_sequence": 1}


@pytest.mark.parametrize("fmt", ["tum", "rgbd_v2", "scannet"])
@pytest.mark.parametrize("how", ["missing", "empty"])
def test_other_formats_sequence_missing_or_empty(tmp_path, fmt, how):
    seq, _, _ = write(fmt, tmp_path, n=2)
    folder = tmp_path / "imgs" / seq if fmt == "rgbd_v2" else tmp_path / seq
    if how == "missing":
        shutil.rmtree(folder)
    elif fmt == "tum":  # the frame list is what makes a TUM sequence
        (folder / "rgb.txt").write_text("# color images\n# timestamp filename\n")
    else:
        for p in folder.rglob("*"):
            if p.is_file() and (p.suffix in (".png", ".jpg") or p.parent.name == "pose"):
                p.unlink()
    reason = "missing_sequence" if how == "missing" else "empty_sequence"
    err_cls = MissingSequenceError if how == "missing" else EmptySequenceError
    skips = SkipCounter()
    assert read_sequence(fmt, tmp_path, seq, skips=skips) == []
    assert skips.as_dict() == {reason: 1}
    with pytest.raises(err_cls) as ei:
        read_sequence(fmt, tmp_path, seq, on_bad_frame="raise")
    assert isinstance(ei.value, DatasetError) and seq in ei.value.path


# ----------------------------------------------------------------------------- 4. quaternions


def _scale_quaternion(pose_file, line_index, factor):
    lines = pose_file.read_text().splitlines()
    v = [float(x) for x in lines[line_index].split()]
    v[:4] = [q * factor for q in v[:4]]
    lines[line_index] = " ".join(f"{x:.10f}" for x in v)
    pose_file.write_text("\n".join(lines) + "\n")


def test_rgbd_v2_quaternion_off_unit_norm_is_a_bad_pose(tmp_path):
    seq, _, _ = write("rgbd_v2", tmp_path, n=3)
    pose = tmp_path / "pc" / "03.pose"
    _scale_quaternion(pose, 1, 1.01)
    skips = SkipCounter()
    frames = read_sequence("rgbd_v2", tmp_path, seq, skips=skips)
    assert [f.frame_id for f in frames] == ["00000", "00002"]
    assert skips.as_dict() == {"invalid_pose": 1}
    assert "03.pose" in skips.examples["invalid_pose"][0]
    with pytest.raises(InvalidPoseError) as ei:
        read_sequence("rgbd_v2", tmp_path, seq, on_bad_frame="raise")
    assert ei.value.path.endswith("03.pose")
    assert "line 2" in ei.value.problem and "norm" in ei.value.problem


def test_rgbd_v2_quaternion_near_unit_norm_is_normalised(tmp_path):
    seq, frames, _ = write("rgbd_v2", tmp_path, n=3)
    _scale_quaternion(tmp_path / "pc" / "03.pose", 1, 1.0009)
    back = read_sequence("rgbd_v2", tmp_path, seq, on_bad_frame="raise")
    assert len(back) == 3
    np.testing.assert_allclose(back[1].T_world_cam, frames[1].T_world_cam, atol=1e-7)
