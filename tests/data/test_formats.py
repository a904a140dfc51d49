"""Readers per raw format: generated data read back, writer round trips, cross-view geometry."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import FORMATS, HW, random_frames

from oca_bench.data.formats import rgbd_v2, scannet, seven_scenes, tum
from oca_bench.data.frames import (
    list_sequences,
    make_K,
    nominal_K,
    read_rgb,
    read_sequence,
    scale_K,
)
from oca_bench.geometry import invert_T, is_rigid, project, transform

EXPECTED_SEQS = {
    "seven_scenes": ["scene00/seq-01", "scene00/seq-02"],
    "tum": ["rgbd_dataset_synthetic_s00_01", "rgbd_dataset_synthetic_s00_02"],
    "scannet": ["scene0000_00", "scene0000_01"],
    "rgbd_v2": ["scene_01", "scene_02"],
}


@pytest.mark.parametrize("fmt", FORMATS)
def test_generated_dataset_reads_back(tiny_datasets, fmt):
    root = tiny_datasets[fmt]
    seqs = list_sequences(fmt, root)
    assert seqs == EXPECTED_SEQS[fmt]
    frames = read_sequence(fmt, root, seqs[0], on_bad_frame="raise")
    assert len(frames) == 14
    K_expected = nominal_K(make_K(585.0, 585.0, 320.0, 240.0), HW)
    for f in frames:
        assert f.rgb.shape == (*HW, 3) and f.rgb.dtype == np.uint8
        assert f.depth_m.shape == HW and f.depth_m.dtype == np.float32
        assert is_rigid(f.T_world_cam)
        np.testing.assert_allclose(f.K, K_expected, atol=1e-6)
        assert 0.5 < (f.depth_m > 0).mean() <= 1.0
        assert f.depth_m.max() < 8.0
    # poses are a smooth trajectory: consecutive frames close, not identical
    steps = [
        np.linalg.norm(a.T_world_cam[:3, 3] - b.T_world_cam[:3, 3])
        for a, b in zip(frames, frames[1:])
    ]
    assert 0.001 < np.median(steps) < 0.1


@pytest.mark.parametrize("fmt", FORMATS)
def test_cross_view_geometry(tiny_datasets, fmt):
    """A pixel back-projected with its depth and carried by the poses lands where the other
    view's depth says."""
    root = tiny_datasets[fmt]
    frames = read_sequence(fmt, root, list_sequences(fmt, root)[1], on_bad_frame="raise")
    a, b = frames[3], frames[5]
    v, u = np.nonzero(a.depth_m > 0)
    z = a.depth_m[v, u].astype(np.float64)
    pa = np.stack([(u - a.K[0, 2]) * z / a.K[0, 0], (v - a.K[1, 2]) * z / a.K[1, 1], z], 1)
    pb = transform(invert_T(b.T_world_cam) @ a.T_world_cam, pa)
    uv = project(pb, b.K)
    ui, vi = np.rint(uv[:, 0]).astype(int), np.rint(uv[:, 1]).astype(int)
    inside = (ui >= 0) & (ui < HW[1]) & (vi >= 0) & (vi < HW[0]) & (pb[:, 2] > 0)
    assert inside.mean() > 0.5
    zb = b.depth_m[vi[inside], ui[inside]]
    ok = zb > 0
    err = np.abs(zb[ok] - pb[inside][ok, 2])
    # rounding to the nearest pixel and depth noise; occlusion edges are the tail
    assert np.median(err) < 0.02
    assert np.mean(err < 0.05) > 0.85


def test_seven_scenes_round_trip(tmp_path):
    frames = random_frames(3)
    seven_scenes.write_sequence(tmp_path, "chess/seq-03", frames)
    back = read_sequence("seven_scenes", tmp_path, "chess/seq-03", on_bad_frame="raise")
    assert [f.frame_id for f in back] == ["000000", "000001", "000002"]
    for f, g in zip(frames, back):
        np.testing.assert_allclose(g.T_world_cam, f.T_world_cam, atol=1e-9)
        np.testing.assert_array_equal(g.rgb, f.rgb)
        np.testing.assert_allclose(g.depth_m, f.depth_m, atol=0.0005 + 1e-6)
        assert np.array_equal(g.depth_m > 0, f.depth_m > 0)  # 65535 read back as invalid
        np.testing.assert_allclose(g.K, f.K)
    assert not (tmp_path / "chess" / "camera-intrinsics.txt").exists()
    raw = tmp_path / "chess/seq-03/frame-000000.depth.png"
    import cv2

    d = cv2.imread(str(raw), cv2.IMREAD_UNCHANGED)
    assert d.dtype == np.uint16 and (d[frames[0].depth_m == 0] == 65535).all()


def test_seven_scenes_nominal_intrinsics_at_640(tmp_path):
    frames = random_frames(1, hw=(480, 640))
    seven_scenes.write_sequence(tmp_path, "fire/seq-01", frames)
    (f,) = read_sequence("seven_scenes", tmp_path, "fire/seq-01", on_bad_frame="raise")
    np.testing.assert_allclose(f.K, [[585, 0, 320], [0, 585, 240], [0, 0, 1]])


def test_intrinsics_override_file(tmp_path):
    frames = random_frames(2, K640=(500.0, 510.0, 300.0, 250.0))
    seven_scenes.write_sequence(tmp_path, "office/seq-01", frames)
    assert (tmp_path / "office" / "camera-intrinsics.txt").is_file()
    back = read_sequence("seven_scenes", tmp_path, "office/seq-01", on_bad_frame="raise")
    np.testing.assert_allclose(back[0].K, frames[0].K, atol=1e-7)


def test_seven_scenes_official_split(tmp_path):
    for q in (1, 2, 3):
        seven_scenes.write_sequence(tmp_path, f"heads/seq-{q:02d}", random_frames(1))
    seven_scenes.write_split(tmp_path, "heads", [1, 3], [2])
    assert seven_scenes.official_split(tmp_path) == {
        "heads/seq-01": "train",
        "heads/seq-03": "train",
        "heads/seq-02": "test",
    }


def test_tum_round_trip_with_association_and_interpolation(tmp_path):
    frames = random_frames(4, K640=(525.0, 525.0, 319.5, 239.5))
    times = 100.0 + np.arange(4) / 30.0
    name = "rgbd_dataset_freiburg2_xyz"
    tum.write_sequence(tmp_path, name, frames, times, depth_offset_s=0.01)
    back = read_sequence("tum", tmp_path, name, on_bad_frame="raise")
    assert len(back) == 4
    for f, g in zip(frames, back):
        np.testing.assert_allclose(g.T_world_cam, f.T_world_cam, atol=1e-7)
        np.testing.assert_allclose(g.depth_m, f.depth_m, atol=0.0001 + 1e-6)  # 1/5000 m steps
        np.testing.assert_array_equal(g.rgb, f.rgb)
    # fr2 -> the ROS default camera, scaled to 48x64
    np.testing.assert_allclose(back[0].K, nominal_K(tum.ROS_DEFAULT, HW))


def test_tum_drops_frames_without_depth_or_pose(tmp_path):
    from oca_bench.data.errors import SkipCounter

    frames = random_frames(4, K640=(525.0, 525.0, 319.5, 239.5))
    times = 100.0 + np.arange(4) / 30.0
    name = "rgbd_dataset_freiburg1_desk"
    # ground truth starts after the first frame (interpolated poses for the rest)
    gt_t = np.array([times[1] - 0.01, times[3] + 0.01])
    from oca_bench.geometry import R_to_quat

    gt = (gt_t, np.array([[0, 0, 0], [1.0, 0, 0]]), np.array([R_to_quat(np.eye(3))] * 2))
    tum.write_sequence(tmp_path, name, frames, times, gt=gt)
    # one depth entry far away in time: no association for the last colour frame
    lines = (tmp_path / name / "depth.txt").read_text().splitlines()
    last = lines[-1].split()
    lines[-1] = f"{float(last[0]) + 1.0:.6f} {last[1]}"
    (tmp_path / name / "depth.txt").write_text("\n".join(lines) + "\n")
    skips = SkipCounter()
    back = read_sequence("tum", tmp_path, name, on_bad_frame="raise", skips=skips)
    assert len(back) == 2
    assert skips.as_dict() == {"no_pose": 1, "unassociated": 1}
    # linear interpolation of the position at the colour time
    r = [float(f"{t:.6f}") for t in (times[1], *gt_t)]  # as written in the text files
    alpha = (r[0] - r[1]) / (r[2] - r[1])
    np.testing.assert_allclose(back[0].T_world_cam[:3, 3], [alpha, 0, 0], atol=1e-9)


def test_tum_intrinsics_by_camera():
    np.testing.assert_allclose(
        tum.tum_intrinsics("rgbd_dataset_freiburg3_long_office")[0, 0], 535.4
    )
    np.testing.assert_allclose(tum.tum_intrinsics("rgbd_dataset_freiburg1_xyz")[0, 0], 525.0)
    np.testing.assert_allclose(
        tum.tum_intrinsics("rgbd_dataset_freiburg1_xyz", "calibrated")[0, 0], 517.3
    )


def test_scannet_round_trip(tmp_path):
    frames = random_frames(2, K640=(577.87, 577.87, 319.5, 239.5))
    for f in frames:  # smooth colour survives JPEG + resize
        f.rgb = np.broadcast_to(
            np.linspace(0, 255, HW[1]).astype(np.uint8)[None, :, None], (*HW, 3)
        ).copy()
    scannet.write_sequence(tmp_path, "scene0042_01", frames)
    big = read_rgb(tmp_path / "scene0042_01" / "color" / "0.jpg")
    assert big.shape == (HW[0] * 2, HW[1] * 2, 3)
    back = read_sequence("scannet", tmp_path, "scene0042_01", on_bad_frame="raise")
    assert [g.frame_id for g in back] == ["0", "1"]
    for f, g in zip(frames, back):
        assert g.rgb.shape == (*HW, 3)  # colour resized to the depth resolution
        assert np.abs(g.rgb.astype(int) - f.rgb.astype(int)).mean() < 4
        np.testing.assert_allclose(g.T_world_cam, f.T_world_cam, atol=1e-9)
        np.testing.assert_allclose(g.depth_m, f.depth_m, atol=0.0005 + 1e-6)
        np.testing.assert_allclose(g.K, f.K, atol=1e-7)
    assert scannet.scene_of("scene0042_01") == "scene0042"


def test_rgbd_v2_round_trip(tmp_path):
    frames = random_frames(3, K640=(570.3, 570.3, 320.0, 240.0))
    rgbd_v2.write_sequence(tmp_path, "scene_07", frames)
    assert (tmp_path / "pc" / "07.pose").read_text().count("\n") == 3
    back = read_sequence("rgbd_v2", tmp_path, "scene_07", on_bad_frame="raise")
    assert [g.frame_id for g in back] == ["00000", "00001", "00002"]
    for f, g in zip(frames, back):
        np.testing.assert_allclose(g.T_world_cam, f.T_world_cam, atol=1e-8)
        np.testing.assert_allclose(g.depth_m, f.depth_m, atol=0.0005 + 1e-6)
        np.testing.assert_allclose(g.K, nominal_K(rgbd_v2.K_640, HW))


def test_scale_K_keeps_pixel_centres():
    K = make_K(585.0, 585.0, 320.0, 240.0)
    K4 = scale_K(K, 0.25, 0.25)
    # the centre of source pixel block [4u, 4u+3] is 4u + 1.5 -> target pixel u
    X = np.array([[0.3, -0.2, 2.0]])
    u_src = project(X, K)[0]
    u_dst = project(X, K4)[0]
    np.testing.assert_allclose(u_dst, (u_src + 0.5) * 0.25 - 0.5)
