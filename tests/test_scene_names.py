"""Scene names of a 7-Scenes flat folder (frames in the root itself): a folder named generically
(``data``, as ``andyzeng/tsdf-fusion-python``'s copy of redkitchen) or like a sequence
(``seq-01``) takes the scene name of its nearest telling parent, so per-scene metrics read
``test/<scene>/IR`` with a name that says something, never ``test/data/IR``."""

import shutil
from pathlib import Path

import pytest

from oca_bench import metrics
from oca_bench.data.formats import seven_scenes
from oca_bench.data.frames import list_sequences, read_sequence
from oca_bench.data.pairs import PairParams, build_pair_index
from oca_bench.data.synthetic.generator import generate


@pytest.fixture(scope="module")
def sequence_src(tmp_path_factory):
    """One synthetic 7-Scenes sequence of 24 frames at 48x64: its folder."""
    src = tmp_path_factory.mktemp("src")
    generate(
        src, "seven_scenes", scenes=1, frames=24, seed=4, sequences_per_scene=1, image_hw=(48, 64)
    )
    return next(p.parent for p in src.rglob("frame-000000.pose.txt"))


def _flat(seq_dir: Path, where: Path) -> Path:
    """The sequence's frames copied into ``where`` itself (a flat folder, no scene folder)."""
    where.mkdir(parents=True)
    for f in seq_dir.iterdir():
        if f.name.startswith("frame-"):
            shutil.copy(f, where / f.name)
    return where


@pytest.mark.parametrize(
    "layout,sequence,scene",
    [
        ("tsdf-fusion-python/data", "tsdf-fusion-python/data", "tsdf-fusion-python"),
        ("redkitchen/seq-01", "redkitchen/seq-01", "redkitchen"),
        ("chess/data/frames", "chess/frames", "chess"),  # the nearest telling parent
        ("redkitchen-copy", "redkitchen-copy", "redkitchen-copy"),  # a telling name: itself
    ],
)
def test_flat_folder_scene_is_never_a_generic_name(tmp_path, sequence_src, layout, sequence, scene):
    flat = _flat(sequence_src, tmp_path / layout)
    assert list_sequences("seven_scenes", flat) == [sequence]
    assert seven_scenes.scene_of(sequence) == scene
    assert seven_scenes.sequence_dir(flat, sequence) == flat  # the name finds the folder again
    frames = read_sequence("seven_scenes", flat, sequence, on_bad_frame="raise")
    assert len(frames) == 24


def test_pairs_and_metric_names_of_a_data_folder(tmp_path, sequence_src):
    """The reproduction: a flat copy whose folder is literally ``data`` gave scene ``data`` and
    the metric ``test/data/IR``; now its pairs carry the parent's name."""
    flat = _flat(sequence_src, tmp_path / "tsdf-fusion-python" / "data")
    index = build_pair_index(
        "seven_scenes",
        flat,
        split_protocol="temporal",
        params=PairParams(
            fragment_frames=4, image_stride=2, max_image_offset=6, overlap_threshold=0.3
        ),
        cache_dir=tmp_path / "cache",
        on_bad_frame="raise",
    )
    recs = index["records"]
    assert recs and {r["scene"] for r in recs} == {"tsdf-fusion-python"}
    assert {r["sequence"] for r in recs} == {"tsdf-fusion-python/data"}
    assert all(r["pair_id"].startswith("tsdf-fusion-python") for r in recs)
    # the per-scene metric names the evaluation logs (test/<key> of metrics.aggregate)
    pm = {"IR": 0.5, "FMR": 1.0, "PIR": 0.5, "RR": 1.0, "RRE": 1.0, "RTE": 0.1}
    agg = metrics.aggregate([{**pm, "scene": r["scene"], "registered": True} for r in recs])
    assert "tsdf-fusion-python/IR" in agg and not any(k.startswith("data/") for k in agg)


def test_no_telling_parent_keeps_the_folder_name():
    assert seven_scenes.flat_sequence(Path("/data")) == "data"
    assert seven_scenes.flat_sequence(Path("/seq-01")) == "seq-01"
    assert seven_scenes.flat_sequence(Path("/DATA/Frames/kitchen")) == "kitchen"
