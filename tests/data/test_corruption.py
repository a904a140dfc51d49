"""Bad input: each corruption raises its named DatasetError (file + problem) or is counted as a
skip with on_bad_frame="skip"."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import HW, random_frames

from oca_bench.data.errors import (
    CorruptImageError,
    DatasetError,
    EmptyFragmentError,
    ImageSizeError,
    InvalidPoseError,
    MissingFileError,
    ParseError,
    SkipCounter,
)
from oca_bench.data.formats import rgbd_v2, scannet, seven_scenes, tum
from oca_bench.data.frames import encode_depth, read_sequence, write_png

SEQ = "chess/seq-01"


@pytest.fixture
def seven(tmp_path):
    seven_scenes.write_sequence(tmp_path, SEQ, random_frames(3))
    return tmp_path


def frame_file(root, i, kind):
    return root / SEQ / f"frame-{i:06d}.{kind}"


def check(root, fmt, seq, err_cls, file_part, problem_part, n_good):
    with pytest.raises(err_cls) as ei:
        read_sequence(fmt, root, seq, on_bad_frame="raise")
    assert isinstance(ei.value, DatasetError)
    assert file_part in ei.value.path, ei.value
    assert problem_part in ei.value.problem, ei.value
    skips = SkipCounter()
    frames = read_sequence(fmt, root, seq, on_bad_frame="skip", skips=skips)
    assert len(frames) == n_good
    assert skips.as_dict() == {err_cls.reason: 1}
    assert file_part in skips.examples[err_cls.reason][0]


def test_truncated_colour_png(seven):
    p = frame_file(seven, 1, "color.png")
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 2])
    check(seven, "seven_scenes", SEQ, CorruptImageError, "frame-000001.color.png", "truncated", 2)


def test_garbage_depth(seven):
    frame_file(seven, 2, "depth.png").write_bytes(b"not an image at all" * 10)
    check(seven, "seven_scenes", SEQ, CorruptImageError, "frame-000002.depth.png", "neither", 2)


def test_corrupt_png_body(seven):
    p = frame_file(seven, 0, "depth.png")
    data = bytearray(p.read_bytes())
    data[60:200] = b"\x00" * 140  # keeps signature and IEND, breaks the compressed data
    p.write_bytes(bytes(data))
    check(seven, "seven_scenes", SEQ, CorruptImageError, "frame-000000.depth.png", "decoded", 2)


def test_eight_bit_depth(seven):
    write_png(frame_file(seven, 1, "depth.png"), np.zeros((*HW, 3), np.uint8))
    check(seven, "seven_scenes", SEQ, CorruptImageError, "frame-000001.depth.png", "16-bit", 2)


def test_missing_depth(seven):
    frame_file(seven, 1, "depth.png").unlink()
    check(seven, "seven_scenes", SEQ, MissingFileError, "frame-000001.depth.png", "missing", 2)


def test_missing_pose(seven):
    frame_file(seven, 2, "pose.txt").unlink()
    check(seven, "seven_scenes", SEQ, MissingFileError, "frame-000002.pose.txt", "missing", 2)


@pytest.mark.parametrize("value, word", [("nan", "nan"), ("inf", "inf"), ("-inf", "inf")])
def test_non_finite_pose(seven, value, word):
    p = frame_file(seven, 1, "pose.txt")
    T = np.loadtxt(p).astype(object)
    T[0, 3] = value
    p.write_text("\n".join(" ".join(str(v) for v in row) for row in T))
    check(seven, "seven_scenes", SEQ, InvalidPoseError, "frame-000001.pose.txt", word, 2)


def test_non_rigid_pose(seven):
    p = frame_file(seven, 0, "pose.txt")
    T = np.loadtxt(p)
    T[:3, :3] *= 1.1
    np.savetxt(p, T)
    check(seven, "seven_scenes", SEQ, InvalidPoseError, "frame-000000.pose.txt", "not rigid", 2)


def test_pose_with_wrong_count(seven):
    frame_file(seven, 0, "pose.txt").write_text("1 0 0\n0 1 0\n")
    check(seven, "seven_scenes", SEQ, ParseError, "frame-000000.pose.txt", "expected 16", 2)


def test_depth_wrong_size(seven):
    write_png(frame_file(seven, 2, "depth.png"), np.full((HW[0] // 2, HW[1] // 2), 1000, np.uint16))
    check(seven, "seven_scenes", SEQ, ImageSizeError, "frame-000002.depth.png", "32x24", 2)


def test_depth_size_differs_from_sequence(tmp_path):
    """ScanNet colour is resized, so a depth of another size is caught against the sequence."""
    scannet.write_sequence(tmp_path, "scene0001_00", random_frames(3))
    d = tmp_path / "scene0001_00" / "depth" / "1.png"
    write_png(d, np.full((HW[0] * 2, HW[1] * 2), 1000, np.uint16))
    check(tmp_path, "scannet", "scene0001_00", ImageSizeError, "depth/1.png", "sequence", 2)


def test_scannet_inf_poses_are_skipped_and_counted(tmp_path):
    scannet.write_sequence(tmp_path, "scene0002_00", random_frames(3))
    np.savetxt(tmp_path / "scene0002_00" / "pose" / "1.txt", np.full((4, 4), -np.inf))
    skips = SkipCounter()
    frames = read_sequence("scannet", tmp_path, "scene0002_00", on_bad_frame="raise", skips=skips)
    assert [f.frame_id for f in frames] == ["0", "2"]
    assert skips.as_dict() == {"invalid_pose": 1}
    assert "pose/1.txt" in skips.examples["invalid_pose"][0]


def test_scannet_missing_intrinsics(tmp_path):
    scannet.write_sequence(tmp_path, "scene0003_00", random_frames(1))
    (tmp_path / "scene0003_00" / "intrinsic" / "intrinsic_depth.txt").unlink()
    with pytest.raises(MissingFileError, match="intrinsic_depth.txt"):
        read_sequence("scannet", tmp_path, "scene0003_00", on_bad_frame="raise")


def test_truncated_scannet_jpeg(tmp_path):
    scannet.write_sequence(tmp_path, "scene0004_00", random_frames(2))
    p = tmp_path / "scene0004_00" / "color" / "0.jpg"
    p.write_bytes(p.read_bytes()[:-200])
    check(tmp_path, "scannet", "scene0004_00", CorruptImageError, "color/0.jpg", "truncated", 1)


def test_rgbd_v2_missing_pose_lines_and_bad_quaternion(tmp_path):
    rgbd_v2.write_sequence(tmp_path, "scene_03", random_frames(3))
    pose = tmp_path / "pc" / "03.pose"
    lines = pose.read_text().splitlines()
    pose.write_text("\n".join(lines[:2]) + "\n")
    check(
        tmp_path, "rgbd_v2", "scene_03", MissingFileError, "03.pose", "no pose for frame 00002", 2
    )
    lines[0] = "0 0 0 0 1 2 3"
    pose.write_text("\n".join(lines) + "\n")
    check(tmp_path, "rgbd_v2", "scene_03", InvalidPoseError, "03.pose", "zero norm", 2)


def test_rgbd_v2_missing_pose_file(tmp_path):
    rgbd_v2.write_sequence(tmp_path, "scene_04", random_frames(2))
    (tmp_path / "pc" / "04.pose").unlink()
    with pytest.raises(MissingFileError, match="04.pose"):
        read_sequence("rgbd_v2", tmp_path, "scene_04", on_bad_frame="raise")
    skips = SkipCounter()
    assert read_sequence("rgbd_v2", tmp_path, "scene_04", skips=skips) == []
    assert skips.as_dict() == {"missing_file": 1}


def test_tum_nan_groundtruth(tmp_path):
    frames = random_frames(3)
    times = 10.0 + np.arange(3) / 30.0
    tum.write_sequence(tmp_path, "rgbd_dataset_freiburg1_x", frames, times)
    gt = tmp_path / "rgbd_dataset_freiburg1_x" / "groundtruth.txt"
    lines = gt.read_text().splitlines()
    parts = lines[4].split()  # 3 header lines; line 4 = second sample
    parts[1] = "nan"
    lines[4] = " ".join(parts)
    gt.write_text("\n".join(lines) + "\n")
    check(
        tmp_path, "tum", "rgbd_dataset_freiburg1_x", InvalidPoseError, "groundtruth.txt", "nan", 2
    )


def test_tum_missing_depth_file(tmp_path):
    frames = random_frames(2)
    tum.write_sequence(tmp_path, "rgbd_dataset_freiburg1_y", frames, 10.0 + np.arange(2) / 30.0)
    next((tmp_path / "rgbd_dataset_freiburg1_y" / "depth").iterdir()).unlink()
    check(tmp_path, "tum", "rgbd_dataset_freiburg1_y", MissingFileError, "depth/", "missing", 1)


def test_empty_fragment(tmp_path):
    from oca_bench.data.frames import index_sequence
    from oca_bench.data.pairs import PairParams, build_segment

    frames = random_frames(4)
    for f in frames[:2]:
        f.depth_m[:] = 0  # the first fragment has no points
    seven_scenes.write_sequence(tmp_path, SEQ, frames)
    refs = index_sequence("seven_scenes", tmp_path, SEQ, on_bad_frame="raise")
    params = PairParams(
        fragment_frames=2,
        min_fragment_points=10,
        image_stride=1,
        max_image_offset=2,
        overlap_threshold=0.0,
    )
    kw = dict(sequence=SEQ, scene="chess", split="train", params=params, fragment_dir=tmp_path)
    with pytest.raises(EmptyFragmentError) as ei:
        build_segment(refs, 0, 4, on_bad_frame="raise", skips=SkipCounter(), **kw)
    assert "frame-000000.depth.png" in ei.value.path and "0 points" in ei.value.problem
    skips = SkipCounter()
    recs = build_segment(refs, 0, 4, on_bad_frame="skip", skips=skips, **kw)
    assert skips.as_dict() == {"empty_fragment": 1}
    assert recs and all(r["fragment"] == ["000002", "000003"] for r in recs)


def test_encode_depth_marks_out_of_range_invalid():
    d = np.array([[0.0, 1.0, 70.0, np.nan]], np.float32)
    raw = encode_depth(d, 1000.0)
    assert raw.tolist() == [[0, 1000, 0, 0]]
