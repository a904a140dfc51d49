"""Public copies of 7-Scenes read in place: the 3DMatch layout (``camera-intrinsics.txt`` beside
the sequences, no split files) and a flat folder of frames (``andyzeng/tsdf-fusion-python``'s
``data/``: ``frame-NNNNNN.{color.jpg,depth.png,pose.txt}`` + ``camera-intrinsics.txt``), and the
``temporal`` split protocol that a one-sequence dataset needs."""

import shutil

import cv2
import numpy as np
import pytest

from oca_bench.data.build import build_pair_datasets
from oca_bench.data.frames import list_sequences, read_sequence
from oca_bench.data.pairs import split_segments
from oca_bench.data.synthetic.generator import generate

K_COPY = np.array([[580.0, 0, 318.0], [0, 582.0, 241.0], [0, 0, 1]])  # not the 7-Scenes default


def _flat_copy(tmp_path, frames=60):
    """One synthetic 7-Scenes sequence re-saved as a tsdf-fusion ``data/`` folder (JPEG colour,
    intrinsics file at 640x480 scaled to the images' size)."""
    src = tmp_path / "src"
    generate(src, "seven_scenes", scenes=1, frames=frames, seed=4, sequences_per_scene=1)
    seq_dir = next(p.parent for p in src.rglob("frame-000000.pose.txt"))
    flat = tmp_path / "redkitchen-copy"
    flat.mkdir()
    for f in sorted(seq_dir.iterdir()):
        if f.name.endswith(".color.png"):
            img = cv2.imread(str(f), cv2.IMREAD_COLOR)
            cv2.imwrite(str(flat / f.name.replace(".png", ".jpg")), img)
        else:
            shutil.copy(f, flat / f.name)
    np.savetxt(flat / "camera-intrinsics.txt", K_COPY)
    return src, seq_dir, flat


def test_flat_folder_is_one_sequence_named_after_it(tmp_path):
    src, seq_dir, flat = _flat_copy(tmp_path, frames=6)
    assert list_sequences("seven_scenes", flat) == ["redkitchen-copy"]
    ours = read_sequence("seven_scenes", flat, "redkitchen-copy", on_bad_frame="raise")
    orig = read_sequence("seven_scenes", src, str(seq_dir.relative_to(src)), on_bad_frame="raise")
    assert [f.frame_id for f in ours] == [f.frame_id for f in orig]
    for a, b in zip(ours, orig):
        np.testing.assert_array_equal(a.depth_m, b.depth_m)
        np.testing.assert_array_equal(a.T_world_cam, b.T_world_cam)
        np.testing.assert_array_equal(a.K, K_COPY)  # the folder's own intrinsics file
    assert not list(flat.glob("*.color.png"))  # read in place, nothing converted


def test_3dmatch_layout_takes_intrinsics_beside_the_sequences(tmp_path):
    generate(tmp_path, "seven_scenes", scenes=1, frames=3, seed=2, sequences_per_scene=2)
    scene = next(p for p in tmp_path.iterdir() if p.is_dir())
    for f in scene.glob("*Split.txt"):
        f.unlink()  # 3DMatch's copies have no split files
    np.savetxt(scene / "camera-intrinsics.txt", K_COPY)
    seqs = list_sequences("seven_scenes", tmp_path)
    assert len(seqs) == 2
    for s in seqs:
        for f in read_sequence("seven_scenes", tmp_path, s, on_bad_frame="raise"):
            np.testing.assert_array_equal(f.K, K_COPY)
    # a sequence's own file wins over the scene's
    own = K_COPY * np.array([[1.01], [1.0], [1.0]])
    np.savetxt(tmp_path / seqs[0] / "camera-intrinsics.txt", own)
    f0 = read_sequence("seven_scenes", tmp_path, seqs[0], on_bad_frame="raise")[0]
    np.testing.assert_allclose(f0.K, own)


def test_temporal_split_literal():
    seg = split_segments({"a": 1000, "b": 100}, "temporal", val_fraction=0.1, gap=5)
    assert seg["train"] == [("a", 0, 630), ("b", 0, 63)]
    assert seg["val"] == [("a", 630, 700), ("b", 63, 70)]
    assert seg["test"] == [("a", 705, 1000), ("b", 75, 100)]
    # the fractions are configurable; a gap the parts leave between them is kept
    seg = split_segments({"a": 100}, "temporal", train_fraction=0.5, test_fraction=0.2, gap=5)
    assert seg["test"] == [("a", 80, 100)] and seg["val"] == [("a", 45, 50)]
    # official split files do not apply
    seg = split_segments({"a": 100}, "temporal", official={"a": "test"}, gap=0)
    assert seg["train"] and seg["test"] == [("a", 70, 100)]


@pytest.mark.parametrize(
    "train,test,match",
    [(0.0, 0.3, "train_fraction"), (0.7, 1.0, "test_fraction"), (0.8, 0.3, "> 1")],
)
def test_temporal_fractions_are_checked(train, test, match):
    with pytest.raises(ValueError, match=match):
        split_segments({"a": 10}, "temporal", train_fraction=train, test_fraction=test)


def test_temporal_split_of_a_flat_copy_shares_no_frame(tmp_path):
    _, _, flat = _flat_copy(tmp_path, frames=60)
    ds = build_pair_datasets(
        "seven_scenes",
        flat,
        split_protocol="temporal",
        image_hw=(60, 80),
        fragment_frames=5,
        image_stride=2,
        max_image_offset=6,
        overlap_threshold=0.3,
        cache_dir=tmp_path / "cache",
        on_bad_frame="raise",
    )
    recs = {s: ds[s].records for s in ("train", "val", "test")}
    assert recs["train"] and recs["test"], {s: len(r) for s, r in recs.items()}
    assert {r["scene"] for s in recs for r in recs[s]} == {"redkitchen-copy"}

    def frames(records):  # frame numbers used by the pairs: fragment windows and images
        out = set()
        for r in records:
            first, last = (int(f) for f in r["fragment"])
            out |= set(range(first, last + 1)) | {int(r["image"]["frame_id"])}
        return out

    used_train = frames(recs["train"] + recs["val"])
    used_test = frames(recs["test"])
    assert max(used_train) + 5 < min(used_test)  # at least a fragment's frames between them
    assert min(used_test) >= 42  # the last 30 % of 60 frames
    train_frags = {r["cloud_file"] for r in recs["train"]}
    assert not train_frags & {r["cloud_file"] for r in recs["test"]}


def test_bench_pairs_builds_then_reuses(tmp_path, monkeypatch):
    import json

    from oca_bench.bench.pairs import main

    monkeypatch.setenv("OCA_BENCH_OUTPUTS", str(tmp_path / "out"))
    out = main(["--frames", "16", "--reps", "1", "--scale", "smoke"])
    written = json.loads((tmp_path / "out" / "bench" / "pairs.json").read_text())
    assert written["pairs"] == out["pairs"] and sum(out["pairs"].values()) > 0
    assert out["reuse_median_s"] < out["build_median_s"]
    assert written["params"]["fragment_frames"] == 3  # scale=smoke's pair settings


def test_threaded_frame_reading_gives_the_sequential_index(tmp_path, monkeypatch):
    import oca_bench.data.pairs as pairs

    _, _, flat = _flat_copy(tmp_path, frames=40)
    (flat / "frame-000007.depth.png").write_bytes(b"\x89PNG\r\n\x1a\n truncated")  # a bad frame
    out = {}
    for workers in (1, 2):
        monkeypatch.setattr(pairs, "PAIR_WORKERS", workers)
        index = pairs.build_pair_index(
            "seven_scenes",
            flat,
            split_protocol="temporal",
            params=pairs.PairParams(fragment_frames=4, image_stride=2, max_image_offset=6),
            cache_dir=tmp_path / f"cache{workers}",
        )
        out[workers] = (index["records"], index["skips"])
    assert out[1][1] == out[2][1] == {"corrupt_image": 1}, out[1][1]
    assert out[1][0] == out[2][0] and out[1][0]
