"""Pairs: splits, fragment / image geometry, overlap, the cached index, the dataset samples,
2D3D-MATR metadata and the data module."""

from __future__ import annotations

import os
import pickle
import shutil

import numpy as np
import pytest
import torch
from conftest import HW

from oca_bench.data import pairs as pairs_mod
from oca_bench.data.build import build_pair_datasets, build_source_datasets
from oca_bench.data.collate import PyramidCollate
from oca_bench.data.errors import EmptyFragmentError, MissingFileError, ParseError
from oca_bench.data.frames import FrameRef, load_frame
from oca_bench.data.pair_dataset import PairDataset, gt_correspondences
from oca_bench.data.pairs import PairParams, build_pair_index, finetune_split, split_segments
from oca_bench.geometry import invert_T, project, transform

PARAMS = dict(
    fragment_frames=4,
    fragment_voxel_m=0.04,
    image_stride=1,
    max_image_offset=4,
    overlap_threshold=0.3,
    max_pairs_per_fragment=3,
    min_fragment_points=50,
)


def pp(**kw):
    return PairParams(**{**PARAMS, **kw})


@pytest.fixture(scope="module")
def seven_index(tiny_datasets, tmp_path_factory):
    cache = tmp_path_factory.mktemp("cache")
    return build_pair_index(
        "seven_scenes", tiny_datasets["seven_scenes"], params=pp(), cache_dir=cache
    )


# ----------------------------------------------------------------------------- splits


def test_split_official_with_split_files():
    seg = split_segments(
        {"a/seq-01": 100, "a/seq-02": 50},
        "official",
        official={"a/seq-01": "train", "a/seq-02": "test"},
        val_fraction=0.1,
    )
    assert seg == {
        "train": [("a/seq-01", 0, 90)],
        "val": [("a/seq-01", 90, 100)],
        "test": [("a/seq-02", 0, 50)],
    }


def test_split_official_by_sequence():
    lengths = {f"scene_{i:02d}": 10 for i in range(1, 15)}
    seg = split_segments(lengths, "official")
    assert [s for s, _, _ in seg["train"]] == [f"scene_{i:02d}" for i in range(1, 9)]
    assert [s for s, _, _ in seg["val"]] == ["scene_09", "scene_10"]
    assert [s for s, _, _ in seg["test"]] == [f"scene_{i:02d}" for i in range(11, 15)]


def test_split_official_few_sequences_by_frames_with_gap():
    seg = split_segments({"x": 100}, "official", gap=5)
    assert seg == {"train": [("x", 0, 70)], "val": [("x", 70, 80)], "test": [("x", 85, 100)]}


def test_split_finetune_one_to_ten():
    assert split_segments({"x": 110, "y": 220}, "finetune") == {
        "all": [("x", 0, 110), ("y", 0, 220)]
    }
    with pytest.raises(ValueError, match="split protocol"):
        split_segments({"x": 1}, "random")
    # 20 fragments of 5 frames, 2 images each, per sequence (images 3 frames after the window)
    recs = []
    for seq in ("a", "b"):
        for f in range(20):
            for k in range(2):
                j = 5 * f + 5 + 3 * k
                recs.append(
                    {
                        "sequence": seq,
                        "fragment": [f"{5 * f:06d}", f"{5 * f + 4:06d}"],
                        "frame_span": [5 * f, j],
                        "pair_id": f"{seq}{f}-{k}",
                    }
                )
    out = finetune_split(recs, ratio=10)
    for seq in ("a", "b"):
        train = [r for r in out if r["split"] == "train" and r["sequence"] == seq]
        test = [r for r in out if r["split"] == "test" and r["sequence"] == seq]
        val = [r for r in out if r["split"] == "val" and r["sequence"] == seq]
        assert [r["pair_id"] for r in train] == [f"{seq}0-0", f"{seq}0-1", f"{seq}1-0", f"{seq}1-1"]
        assert [r["pair_id"] for r in val] == [r["pair_id"] for r in train]
        last = max(r["frame_span"][1] for r in train)
        assert last == 13  # fragments 0, 1 and their images (frames 0..13)
        assert all(r["frame_span"][0] > last for r in test)
        assert len(test) == 34  # fragments 3..19; fragment 2 starts at frame 10 <= 13


# ----------------------------------------------------------------------------- geometry


def test_index_uses_official_split_and_scene(seven_index):
    recs = seven_index["records"]
    assert recs, "no pairs built"
    assert {r["split"] for r in recs} == {"train", "test"}  # 14 frames: val tail too short
    assert all(r["sequence"] == "scene00/seq-01" for r in recs if r["split"] == "train")
    assert all(r["sequence"] == "scene00/seq-02" for r in recs if r["split"] == "test")
    assert {r["scene"] for r in recs} == {"scene00"}
    assert len({r["pair_id"] for r in recs}) == len(recs)


def test_pairs_geometry_and_overlap_literal(seven_index):
    """The cloud moved by T_cam_cloud lies on the image's depth; the overlap is the literal
    fraction of the image's sampled depth pixels near the cloud."""
    frag = os.path.join(seven_index["dir"], "fragments")
    p = PairParams(**PARAMS)
    for rec in seven_index["records"][:6]:
        frame = load_frame(FrameRef.from_dict(rec["image"]))
        cloud = np.load(os.path.join(frag, rec["cloud_file"])).astype(np.float64)
        T = np.asarray(rec["T_cam_cloud"])
        cam = transform(T, cloud)
        uv = np.rint(project(cam, frame.K)).astype(int)
        inside = (uv[:, 0] >= 0) & (uv[:, 0] < HW[1]) & (uv[:, 1] >= 0) & (uv[:, 1] < HW[0])
        zi = frame.depth_m[uv[inside, 1], uv[inside, 0]]
        ok = zi > 0
        front = cam[inside][ok, 2] - zi[ok]  # >= 0 behind occluders, ~0 on visible surfaces
        assert np.mean(np.abs(front) < 0.05) > 0.5
        # literal overlap
        d = frame.depth_m.copy()
        mask = np.zeros_like(d, bool)
        mask[:: p.overlap_pixel_stride, :: p.overlap_pixel_stride] = True
        v, u = np.nonzero(mask & (d > 0) & (d <= p.max_depth_m))
        z = d[v, u].astype(np.float64)
        K = frame.K
        pts = np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z], 1)
        pts = transform(invert_T(T), pts)
        dmin = np.sqrt(((pts[:, None] - cloud[None]) ** 2).sum(-1)).min(1)
        assert abs(np.mean(dmin < p.overlap_radius_m) - rec["overlap"]) < 1e-9
        assert rec["overlap"] >= p.overlap_threshold


def test_fragment_is_fused_in_first_frame(seven_index, tiny_datasets):
    from oca_bench.data.frames import read_sequence

    rec = next(r for r in seven_index["records"] if r["fragment"][0] == "000000")
    frames = read_sequence("seven_scenes", tiny_datasets["seven_scenes"], rec["sequence"])
    cloud = np.load(os.path.join(seven_index["dir"], "fragments", rec["cloud_file"]))
    f0 = frames[0]
    uv = np.rint(project(cloud.astype(np.float64), f0.K)).astype(int)
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < HW[1]) & (uv[:, 1] >= 0) & (uv[:, 1] < HW[0])
    assert inside.mean() > 0.3  # first frame sees a good part of its own fragment
    zi = f0.depth_m[uv[inside, 1], uv[inside, 0]]
    ok = zi > 0
    assert np.median(np.abs(cloud[inside][ok, 2] - zi[ok])) < 0.03


# ----------------------------------------------------------------------------- cache


def test_cache_reused_rebuilt_when_stale_and_atomic(tiny_datasets, tmp_path, monkeypatch):
    root = tmp_path / "data"
    shutil.copytree(tiny_datasets["seven_scenes"], root)
    cache = tmp_path / "cache"
    a = build_pair_index("seven_scenes", root, params=pp(), cache_dir=cache)
    calls = []
    real_build = pairs_mod._build
    monkeypatch.setattr(pairs_mod, "_build", lambda *a, **k: calls.append(1) or real_build(*a, **k))
    b = build_pair_index("seven_scenes", root, params=pp(), cache_dir=cache)
    assert calls == [] and b["key"] == a["key"] and b["records"] == a["records"]
    # other parameters -> another index next to it
    c = build_pair_index("seven_scenes", root, params=pp(overlap_threshold=0.6), cache_dir=cache)
    assert calls == [1] and c["key"] != a["key"]
    assert all(r["overlap"] >= 0.6 for r in c["records"])
    # a changed input file makes the index stale: rebuilt, the stale one removed (once no
    # process reads it: this one lets go of its indexes first; tests/data/test_stale_data.py
    # has a second process hold it)
    pose = root / "scene00" / "seq-01" / "frame-000003.pose.txt"
    st = pose.stat()
    os.utime(pose, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    pairs_mod.release_pair_indexes()
    d = build_pair_index("seven_scenes", root, params=pp(), cache_dir=cache)
    assert calls == [1, 1] and d["key"] != a["key"]
    assert not os.path.exists(a["dir"]) and os.path.exists(c["dir"])
    # a crash while building leaves no index and no temporary folder behind
    os.utime(pose, ns=(st.st_atime_ns, st.st_mtime_ns + 2 * 10**9))

    def boom(*args, **kw):
        raise RuntimeError("crash")

    monkeypatch.setattr(pairs_mod, "build_segment", boom)
    with pytest.raises(RuntimeError, match="crash"):
        build_pair_index("seven_scenes", root, params=pp(), cache_dir=cache)
    kept = [p.name for p in cache.iterdir() if not p.name.endswith((".lock", ".json"))]
    assert sorted(kept) == sorted(  # (less the lock files and the fingerprint's sidecar)
        [os.path.basename(c["dir"]), os.path.basename(d["dir"])]
    )
    # an incomplete index folder (fragment missing) is rebuilt
    monkeypatch.undo()
    os.utime(pose, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    frag = os.path.join(d["dir"], "fragments", d["records"][0]["cloud_file"])
    os.remove(frag)
    e = build_pair_index("seven_scenes", root, params=pp(), cache_dir=cache)
    assert e["key"] == d["key"] and os.path.exists(frag)


def test_pair_building_shows_a_progress_bar(tiny_datasets, tmp_path, monkeypatch):
    """One bar over the frames read (tqdm.auto, as the experiment's cell bar), on a terminal
    only (``disable=None``; forced on here); a cached index shows none."""
    import io
    import re

    import tqdm.auto

    made, out, real = [], io.StringIO(), tqdm.auto.tqdm

    def forced(*args, **kw):
        made.append(kw)
        return real(*args, **{**kw, "disable": False, "file": out})

    monkeypatch.setattr(tqdm.auto, "tqdm", forced)
    index = build_pair_index(
        "seven_scenes", tiny_datasets["seven_scenes"], params=pp(), cache_dir=tmp_path
    )
    assert len(made) == 1 and made[0]["disable"] is None and made[0]["unit"] == "frame"
    text = out.getvalue()
    assert "pairs of seven_scenes" in text and "overlaps of" in text
    done = re.findall(r"(\d+)/(\d+) ", text)[-1]
    assert done[0] == done[1] and 0 < int(done[1]) <= 28  # 2 sequences x 14 frames
    again = build_pair_index(
        "seven_scenes", tiny_datasets["seven_scenes"], params=pp(), cache_dir=tmp_path
    )
    assert again["key"] == index["key"] and len(made) == 1


# ----------------------------------------------------------------------------- dataset


def literal_gt_corr(points, depth, K, T, r3, r2):
    """docs/reference.md M1.3 by brute force: mutual nearest neighbours, 3D and 2D gates."""
    v, u = np.nonzero(depth > 0)
    z = depth[v, u].astype(np.float64)
    pix = np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z], 1)
    cam = points @ T[:3, :3].T + T[:3, 3]
    D = np.sqrt(((pix[:, None] - cam[None]) ** 2).sum(-1))
    a, b = D.argmin(1), D.argmin(0)
    out = []
    for i in range(len(pix)):
        j = a[i]
        if b[j] != i or D[i, j] >= r3:
            continue
        pu = int(cam[j, 0] / cam[j, 2] * K[0, 0] + K[0, 2])
        pv = int(cam[j, 1] / cam[j, 2] * K[1, 1] + K[1, 2])
        if np.hypot(u[i] - pu, v[i] - pv) < r2:
            out.append((u[i], v[i], j))
    return sorted(out)


def test_gt_correspondences_match_literal():
    rng = np.random.default_rng(0)
    K = np.array([[40.0, 0, 15.5], [0, 40.0, 11.5], [0, 0, 1]])
    depth = rng.uniform(1, 2, (24, 32)).astype(np.float32)
    depth[rng.random((24, 32)) < 0.2] = 0
    v, u = np.nonzero(depth > 0)
    z = depth[v, u]
    cam = np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z], 1)
    cam = cam[rng.random(len(cam)) < 0.5] + rng.normal(0, 0.01, (1, 3))
    T = np.eye(4)
    T[:3, 3] = [0.05, -0.02, 0.1]
    points = cam - T[:3, 3]
    uv, idx = gt_correspondences(points, depth, K, T, 0.0375, 2.0)
    got = sorted((int(a), int(b), int(c)) for (a, b), c in zip(uv, idx))
    assert got == literal_gt_corr(points, depth, K, T, 0.0375, 2.0)
    assert len(got) > 20


@pytest.fixture(scope="module")
def seven_datasets(tiny_datasets, tmp_path_factory):
    return build_pair_datasets(
        "seven_scenes",
        tiny_datasets["seven_scenes"],
        image_hw=HW,
        max_points=512,
        cache_dir=tmp_path_factory.mktemp("c2"),
        corr_radius_3d_m=0.08,
        corr_radius_2d_px=3.0,
        **{k: v for k, v in PARAMS.items()},
    )


def test_sample_contract(seven_datasets):
    ds = seven_datasets["test"]
    s = ds[0]
    assert s["image"].shape == (3, *HW) and s["image"].dtype == np.float32
    assert 0 <= s["image"].min() and s["image"].max() <= 1
    assert s["depth_m"].shape == HW and s["depth_m"].max() <= 6.0
    assert s["K"].dtype == np.float32 and s["T_cam_cloud"].shape == (4, 4)
    assert s["points"].shape[0] <= 512 and s["points"].dtype == np.float32
    assert s["feats"].shape == (len(s["points"]), 1) and (s["feats"] == 1).all()
    assert s["gt_corr_uv"].dtype == np.int64 and s["gt_corr_idx"].dtype == np.int64
    assert len(s["gt_corr_uv"]) == len(s["gt_corr_idx"]) > 10
    assert isinstance(s["scene"], str) and isinstance(s["pair_id"], str)
    got = sorted((int(a), int(b), int(c)) for (a, b), c in zip(s["gt_corr_uv"], s["gt_corr_idx"]))
    want = literal_gt_corr(
        s["points"].astype(np.float64),
        s["depth_m"],
        s["K"].astype(np.float64),
        s["T_cam_cloud"].astype(np.float64),
        0.08,
        3.0,
    )
    assert got == want
    # evaluation samples are deterministic
    np.testing.assert_array_equal(ds[0]["points"], s["points"])
    assert ds.skips == {}


def test_gt_correspondences_can_be_left_out(seven_datasets):
    """For losses that do not use them; the rest of the sample and the collate are unchanged."""
    from oca_bench.data.pair_dataset import PairDataset

    ds = seven_datasets["test"]
    lean = PairDataset(
        ds.records,
        fragment_dir=ds.fragment_dir,
        image_hw=HW,
        max_points=512,
        gt_correspondences=False,
    )
    s, full = lean[0], ds[0]
    assert set(full) - set(s) == {"gt_corr_uv", "gt_corr_idx"}
    for k in s:
        np.testing.assert_array_equal(s[k], full[k])
    batch = PyramidCollate(4, 0.08, 2.5, [8, 8, 8, 8])([s])
    assert "gt_corr_uv" not in batch and len(batch["points_list"]) == 4


def test_augmentation_keeps_the_geometry(seven_datasets):
    train = seven_datasets["train"]
    assert train.augment and not seven_datasets["test"].augment
    rec = train.records[0]
    full = np.load(train.cloud_path(0)).astype(np.float64)
    cam_full = transform(np.asarray(rec["T_cam_cloud"]), full)
    from scipy.spatial import cKDTree

    moved = []
    for _ in range(2):
        s = train[0]
        cam = transform(s["T_cam_cloud"].astype(np.float64), s["points"].astype(np.float64))
        d, _ = cKDTree(cam_full).query(cam)
        assert d.max() < 0.0025 * np.sqrt(3) + 1e-4  # only the jitter remains
        moved.append(s["points"])
    assert not np.allclose(moved[0][:10], moved[1][:10])  # a new draw each time


def test_loaders_with_the_pyramid_collate(seven_datasets):
    from torch.utils.data import DataLoader

    collate = PyramidCollate(4, 0.08, 2.5, [8, 8, 8, 8])
    test = DataLoader(seven_datasets["test"], batch_size=1, collate_fn=collate)
    batch = next(iter(test))
    assert batch["image"].shape == (1, 3, *HW) and isinstance(batch["points_list"][3], torch.Tensor)
    train = DataLoader(seven_datasets["train"], batch_size=1, shuffle=True, collate_fn=collate)
    assert len(list(train)) == len(seven_datasets["train"])


def test_matr_pkl_reads_the_same_pairs(seven_datasets, tmp_path):
    """A 2D3D-MATR layout made from our own pairs gives the same samples."""
    test = seven_datasets["test"]
    entries = []
    for i, rec in enumerate(test.records[:3]):
        scene = "chess"
        d = tmp_path / "data" / scene / "seq-01"
        d.mkdir(parents=True, exist_ok=True)
        ref = FrameRef.from_dict(rec["image"])
        import cv2

        shutil.copy(ref.rgb_path, d / f"color_{i:03d}.png")
        raw = cv2.imread(ref.depth_path, cv2.IMREAD_UNCHANGED)
        cv2.imwrite(str(d / f"depth_{i:03d}.png"), raw)  # 7-Scenes mm with 65535 = invalid
        np.save(d / f"cloud_{i:03d}.npy", np.load(test.cloud_path(i)))
        np.savetxt(tmp_path / "data" / scene / "camera-intrinsics.txt", ref.K)
        entries.append(
            {
                "scene_name": scene,
                "image_file": f"{scene}/seq-01/color_{i:03d}.png",
                "depth_file": f"{scene}/seq-01/depth_{i:03d}.png",
                "cloud_file": f"{scene}/seq-01/cloud_{i:03d}.npy",
                "overlap": rec["overlap"],
                "cloud_to_image": np.asarray(rec["T_cam_cloud"]),
            }
        )
    (tmp_path / "metadata").mkdir()
    for subset in ("train", "val", "test"):
        with open(tmp_path / "metadata" / f"{subset}-full.pkl", "wb") as f:
            pickle.dump(entries if subset == "test" else entries[:1], f)
    ds = build_pair_datasets(
        "matr_pkl",
        tmp_path,
        image_hw=HW,
        max_points=512,
        cache_dir=tmp_path / "unused",
        corr_radius_3d_m=0.08,
        corr_radius_2d_px=3.0,
        overlap_threshold=None,
    )
    assert [len(ds[s]) for s in ("train", "val", "test")] == [1, 1, 3]
    for i in range(3):
        a, b = test[i], ds["test"][i]
        np.testing.assert_array_equal(a["points"], b["points"])
        np.testing.assert_allclose(a["T_cam_cloud"], b["T_cam_cloud"])
        np.testing.assert_allclose(a["depth_m"], b["depth_m"])
        np.testing.assert_array_equal(a["gt_corr_idx"], b["gt_corr_idx"])
        assert b["scene"] == "chess"


def test_build_source_datasets_generates_synthetic(tmp_path):
    source = {
        "format": "rgbd_v2",
        "root": str(tmp_path / "syn"),
        "synthetic": True,
        "domain": "rgbd_v2_like",
        "scenes": 1,
        "frames": 10,
        "sequences_per_scene": 1,
        "seed": 0,
        "split_protocol": "official",
        "on_bad_frame": "skip",
        "pairs": {
            "fragment_frames": 3,
            "image_stride": 1,
            "max_image_offset": 3,
            "overlap_threshold": 0.2,
            "fragment_voxel_m": 0.04,
            "min_fragment_points": 20,
        },
    }
    scale = {"image_hw": [48, 64], "max_points": 256, "corr_radius_3d_m": 0.1}
    ds = build_source_datasets(source, scale, cache_dir=tmp_path / "cache")
    assert set(ds) == {"train", "val", "test"}
    assert sum(len(d) for d in ds.values()) > 0
    assert ds["train"].corr_radius_3d_m == 0.1 and ds["train"].max_points == 256
    assert (tmp_path / "syn" / ".oca_bench_synthetic.json").is_file()
    ds2 = build_source_datasets(
        source, scale, cache_dir=tmp_path / "cache", split_protocol="finetune"
    )
    assert ds2["val"].records == [{**r, "split": "val"} for r in ds2["train"].records]


def test_pair_dataset_direct_records_error_on_missing_cloud(seven_datasets, tmp_path):
    rec = dict(seven_datasets["test"].records[0], cloud_file=str(tmp_path / "nope.npy"))
    with pytest.raises(MissingFileError, match="nope.npy"):
        PairDataset([rec], image_hw=HW)[0]
    bad = tmp_path / "bad.npy"
    np.save(bad, np.full((5, 3), np.nan))
    with pytest.raises(ParseError, match="nan"):
        PairDataset([dict(rec, cloud_file=str(bad))], image_hw=HW)[0]
    np.save(bad, np.zeros((0, 3)))
    with pytest.raises(EmptyFragmentError, match="bad.npy"):
        PairDataset([dict(rec, cloud_file=str(bad))], image_hw=HW)[0]


def test_gt_correspondences_give_the_pose_back_through_pnp(seven_datasets):
    """The GT pairs use the project's pixel convention: PnP on them recovers T_cam_cloud."""
    from oca_bench.geometry import pnp_ransac, rre_deg, rte_m

    s = seven_datasets["test"][1]
    T = pnp_ransac(
        s["points"][s["gt_corr_idx"]], s["gt_corr_uv"], s["K"], iterations=2000, reprojection_px=2.0
    )
    assert T is not None
    T_gt = s["T_cam_cloud"].astype(np.float64)
    assert rre_deg(T_gt[:3, :3], T[:3, :3]) < 3.0
    assert rte_m(T_gt[:3, 3], T[:3, 3]) < 0.1
