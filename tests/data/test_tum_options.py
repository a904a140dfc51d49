"""Issue 27, items 6 and 7: the TUM intrinsics as a data-config key (validated, read, in the pair
index key and the data identity) and skip reasons that say why a TUM frame was dropped.

The sequences are written in TUM's raw format (its headers, ``timestamp filename`` lists, a
4-decimal ``groundtruth.txt``, 16-bit depth PNGs) by the fixtures below."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from conftest import HW, random_frames

from oca_bench.data.errors import SkipCounter
from oca_bench.data.formats import tum
from oca_bench.data.frames import encode_depth, nominal_K, read_sequence, write_png

FR1 = "rgbd_dataset_freiburg1_xyz"
FR3 = "rgbd_dataset_freiburg3_long_office_household"
BAG = "# file: 'rgbd_dataset_freiburg1_xyz.bag'\n"


def write_raw_tum(
    root: Path, name: str, rgb_t: list[float], depth_t: list[float], gt_t: list[float]
) -> Path:
    """A TUM sequence as the dataset ships it: ``rgb/<t>.png`` (8-bit colour), ``depth/<t>.png``
    (16-bit, 5000 per metre), ``rgb.txt`` / ``depth.txt`` / ``groundtruth.txt`` with TUM's own
    three header lines; the ground truth at identity rotation moving along x."""
    seq = root / name
    rng = np.random.default_rng(0)
    lines = {"rgb": [], "depth": []}
    for kind, times in (("rgb", rgb_t), ("depth", depth_t)):
        for t in times:
            rel = f"{kind}/{t:.6f}.png"
            if kind == "rgb":
                write_png(seq / rel, rng.integers(0, 256, (*HW, 3), dtype=np.uint8))
            else:
                depth = rng.uniform(0.5, 3.0, HW).astype(np.float32)
                write_png(seq / rel, encode_depth(depth, tum.DEPTH_SCALE))
            lines[kind].append(f"{t:.6f} {rel}")
    (seq / "rgb.txt").write_text(
        "# color images\n" + BAG + "# timestamp filename\n" + "\n".join(lines["rgb"]) + "\n"
    )
    (seq / "depth.txt").write_text(
        "# depth maps\n" + BAG + "# timestamp filename\n" + "\n".join(lines["depth"]) + "\n"
    )
    gt = "".join(
        f"{t:.4f} {0.01 * k:.4f} 0.6305 1.6380 0.0000 0.0000 0.0000 1.0000\n"
        for k, t in enumerate(gt_t)
    )
    (seq / "groundtruth.txt").write_text(
        "# ground truth trajectory\n" + BAG + "# timestamp tx ty tz qx qy qz qw\n" + gt
    )
    return seq


T0 = 1305031102.0


def regular(n: int, start: float = T0, step: float = 1 / 30) -> list[float]:
    return [start + k * step for k in range(n)]


# ----------------------------------------------------------------------------- item 6: reading


@pytest.mark.parametrize(
    "name, which, fx",
    [
        (FR1, "by_camera", 525.0),  # TUM's advice for fr1 / fr2: the ROS default
        (FR1, "calibrated", 517.3),
        (FR1, "ros_default", 525.0),
        (FR3, "by_camera", 535.4),
        (FR3, "calibrated", 535.4),
        (FR3, "ros_default", 525.0),
    ],
)
def test_the_reader_takes_the_intrinsics_it_is_given(tmp_path, name, which, fx):
    times = regular(3)
    write_raw_tum(tmp_path, name, times, [t + 0.005 for t in times], regular(20, T0 - 0.05, 0.01))
    frames = read_sequence("tum", tmp_path, name, on_bad_frame="raise")  # the default
    by_camera = tum.tum_intrinsics(name, "by_camera")
    np.testing.assert_allclose(frames[0].K, nominal_K(by_camera, HW))
    refs = tum.index_sequence(tmp_path, name, on_bad_frame="raise", intrinsics=which)
    assert len(refs) == 3
    np.testing.assert_allclose(refs[0].K[0, 0], fx * HW[1] / 640)
    np.testing.assert_allclose(refs[0].K, nominal_K(tum.tum_intrinsics(name, which), HW))


def test_an_unknown_intrinsics_value_is_a_one_line_error(tmp_path):
    write_raw_tum(tmp_path, FR1, [T0], [T0], [T0])
    with pytest.raises(ValueError, match=r"^TUM intrinsics must be one of by_camera, calibrated, "):
        tum.index_sequence(tmp_path, FR1, intrinsics="calibrate")
    with pytest.raises(ValueError, match="got 'calibrate'"):
        tum.tum_intrinsics(FR1, "calibrate")


def test_the_writer_matches_the_reader_for_each_choice(tmp_path):
    """write_sequence writes a camera-intrinsics.txt only where the reader (with the same
    ``intrinsics``) would not give the frames' K: the synthetic TUM data read back right."""
    calibrated = tuple(tum.CALIBRATED["1"][[0, 1, 0, 1], [0, 1, 2, 2]])
    times = 100.0 + np.arange(2) / 30.0
    for which, K640, file_expected in (
        ("by_camera", (525.0, 525.0, 319.5, 239.5), False),
        ("calibrated", calibrated, False),
        ("by_camera", calibrated, True),
    ):
        root = tmp_path / f"{which}-{K640[0]}"
        frames = random_frames(2, K640=K640)
        tum.write_sequence(root, FR1, frames, times, intrinsics=which)
        assert (root / FR1 / "camera-intrinsics.txt").is_file() == file_expected
        refs = tum.index_sequence(root, FR1, on_bad_frame="raise", intrinsics=which)
        np.testing.assert_allclose(refs[0].K, frames[0].K, atol=1e-7)
    # the synthetic generator's TUM names carry no freiburgN: every choice gives the ROS default
    for which in tum.INTRINSICS:
        np.testing.assert_allclose(
            tum.tum_intrinsics("rgbd_dataset_synthetic_s00_01", which), tum.ROS_DEFAULT
        )


# ----------------------------------------------------------------------------- item 6: config


def _usage_error(overrides: list[str]) -> str:
    from e2e_utils import compose_cfg

    from oca_bench.config.schema import UsageError, validate

    with pytest.raises(UsageError) as info:
        validate(compose_cfg(overrides))
    msg = str(info.value)
    assert "\n" not in msg
    return msg


def test_the_tum_data_config_sets_a_valid_intrinsics():
    from e2e_utils import compose_cfg

    from oca_bench.config.schema import validate

    over = ["+experiment=fine_tuning", "data@targets.tum=tum", "targets.tum.root=/d/tum"]
    cfg = compose_cfg(over)
    assert cfg.targets.tum.intrinsics == "by_camera"
    validate(cfg)
    for which in tum.INTRINSICS:
        validate(compose_cfg([*over, f"targets.tum.intrinsics={which}"]))


def test_an_unknown_intrinsics_is_a_usage_error_naming_the_key():
    tgt = ["+experiment=fine_tuning", "data@targets.tum=tum", "targets.tum.root=/d/tum"]
    msg = _usage_error([*tgt, "targets.tum.intrinsics=calib"])
    assert msg.startswith("targets.tum.intrinsics='calib': expected one of by_camera, calibrated,")
    src = ["+experiment=standard", "data@source=tum", "source.root=/d/tum"]
    assert _usage_error([*src, "source.intrinsics=525"]).startswith("source.intrinsics=525: ")
    # another format would ignore it: an error, not a silent no-op
    seven = ["+experiment=standard", "data@source=seven_scenes", "source.root=/d/7"]
    msg = _usage_error([*seven, "+source.intrinsics=calibrated"])
    assert msg.startswith("source.intrinsics='calibrated': only source.format=tum reads it")


@pytest.fixture(scope="module")
def fr1_root(tmp_path_factory):
    """A generated TUM-like sequence (ROS-default camera, no camera-intrinsics.txt) under a
    freiburg1 name, so that the intrinsics choice changes its K."""
    from oca_bench.data.synthetic import generator

    root = tmp_path_factory.mktemp("fr1")
    generator.generate(
        root,
        "tum",
        domain="tum_like",
        scenes=1,
        frames=12,
        seed=1,
        image_hw=HW,
        sequences_per_scene=1,
    )
    (seq,) = [p for p in root.iterdir() if (p / "rgb.txt").is_file()]
    assert not (seq / "camera-intrinsics.txt").exists()
    shutil.move(seq, root / "rgbd_dataset_freiburg1_synthetic")
    return root


SMALL = dict(
    fragment_frames=3,
    fragment_voxel_m=0.04,
    image_stride=1,
    max_image_offset=3,
    overlap_threshold=0.05,
    max_pairs_per_fragment=2,
    min_fragment_points=20,
)


def _source(root: Path, **extra) -> dict:
    return {
        "format": "tum",
        "dataset": "tum",
        "root": str(root),
        "synthetic": False,
        "split_protocol": "temporal",
        "on_bad_frame": "raise",
        "pairs": dict(SMALL),
        **extra,
    }


def test_the_key_reaches_the_pairs_and_their_cache_key(fr1_root, tmp_path):
    from oca_bench.data.build import build_source_datasets

    scale = {"image_hw": list(HW), "max_points": 512}

    def build(**extra):
        ds = build_source_datasets(_source(fr1_root, **extra), scale, cache_dir=tmp_path)
        recs = [r for s in ("train", "val", "test") for r in ds[s].records]
        assert recs, "no pairs built"
        return {ds[s].fragment_dir.parent.name for s in ds}, recs

    dirs_absent, recs_absent = build()
    dirs_by_camera, recs_by_camera = build(intrinsics="by_camera")
    dirs_calibrated, recs_calibrated = build(intrinsics="calibrated")
    # absent = the reader's default: the same index; another choice: another index
    assert dirs_absent == dirs_by_camera and dirs_calibrated != dirs_by_camera
    K_ros = np.asarray(recs_by_camera[0]["image"]["K"])
    K_cal = np.asarray(recs_calibrated[0]["image"]["K"])
    np.testing.assert_allclose(K_ros, nominal_K(tum.ROS_DEFAULT, HW))
    np.testing.assert_allclose(K_cal, nominal_K(tum.CALIBRATED["1"], HW))
    assert recs_absent == recs_by_camera


def test_the_pair_index_refuses_an_option_its_reader_lacks(fr1_root, tmp_path):
    from oca_bench.data.pairs import PairParams, build_pair_index, reader_options

    assert reader_options("tum") == {"intrinsics": "by_camera"}
    assert reader_options("seven_scenes") == {}
    with pytest.raises(ValueError, match=r"^the tum reader takes no option 'intrinsic' "):
        build_pair_index(
            "tum",
            fr1_root,
            params=PairParams(**SMALL),
            cache_dir=tmp_path,
            reader={"intrinsic": "calibrated"},
        )
    with pytest.raises(ValueError, match=r"^the seven_scenes reader takes no option 'intrinsics'"):
        reader_options("seven_scenes", {"intrinsics": "calibrated"})


def test_the_key_enters_the_data_identity_and_so_the_stage_keys(fr1_root, tmp_path):
    from e2e_utils import FAST, compose_cfg, data_roles

    from oca_bench.util.keys import content_key

    def identity(which: str) -> dict:
        over = ["+experiment=standard", *FAST, "experiment.baselines=[matr]", "data@source=tum"]
        cfg = compose_cfg([*over, f"source.root={fr1_root}", f"source.intrinsics={which}"])
        return data_roles(cfg, tmp_path).identity("source")

    a, b = identity("by_camera"), identity("calibrated")
    assert a["data"]["intrinsics"] == "by_camera" and b["data"]["intrinsics"] == "calibrated"
    assert content_key(a) != content_key(b)
    assert {**a, "data": {**a["data"], "intrinsics": 0}} == {
        **b,
        "data": {**b["data"], "intrinsics": 0},
    }


# ----------------------------------------------------------------------------- item 7: skips


def _read_skips(root: Path, name: str) -> SkipCounter:
    skips = SkipCounter()
    read_sequence("tum", root, name, on_bad_frame="raise", skips=skips)
    return skips


def test_a_depth_matched_elsewhere_is_told_apart_from_no_depth(tmp_path):
    # times in ms after T0. Colour 10: its only depth in reach (4) went to colour 0 (4 ms
    # away, nearer than 6). Colour 511: depth 502 went to colour 500 (2 ms), depth 530 to colour
    # 523 (7 ms, nearer than 19). Colour 2000: no depth within 20 ms at all.
    rgb = [T0, T0 + 0.010, T0 + 0.5, T0 + 0.511, T0 + 0.523, T0 + 2.0]
    depth = [T0 + 0.004, T0 + 0.502, T0 + 0.530]
    write_raw_tum(tmp_path, FR1, rgb, depth, regular(300, T0 - 0.5, 0.01))
    skips = _read_skips(tmp_path, FR1)
    assert skips.as_dict() == {"depth_taken": 2, "unassociated": 1}
    (taken,) = skips.examples["depth_taken"]
    assert taken.endswith(
        "rgb.txt: 2 colour frames whose nearest depth (within 0.02 s) was matched to another "
        "colour frame (one-to-one association, TUM associate.py)"
    )
    (none,) = skips.examples["unassociated"]
    assert none.endswith("rgb.txt: 1 colour frames with no depth within 0.02 s")


def test_frames_outside_the_ground_truth_and_in_its_gaps_are_told_apart(tmp_path):
    # colour / depth at 30 Hz from 5 ms to 972 ms; ground truth at 100 Hz from 100 ms to 800 ms
    # with a hole of 250 ms (400 .. 650) inside it: colour 5, 38, 72 come before it, 805 ..
    # 972 (6) after, 405 .. 638 (8) in the hole
    times = regular(30, T0 + 0.005)
    gt = [t for t in regular(71, T0 + 0.1, 0.01) if not (T0 + 0.405 < t < T0 + 0.645)]
    write_raw_tum(tmp_path, FR1, times, [t + 0.003 for t in times], gt)
    gt_t = np.round(np.asarray(gt), 4)
    skips = _read_skips(tmp_path, FR1)
    assert skips.as_dict() == {"no_pose": 9, "pose_gap": 8}
    (outside,) = skips.examples["no_pose"]
    assert outside.endswith(
        f"groundtruth.txt: 9 colour frames before or after the ground truth's time span "
        f"{gt_t[0]:.6f}..{gt_t[-1]:.6f} (3 before, 6 after)"
    )
    (gap,) = skips.examples["pose_gap"]
    assert gap.endswith(
        f"groundtruth.txt: 8 colour frames in a gap of more than 0.1 s between ground-truth "
        f"samples (1 such gaps inside its time span, the longest 0.250 s from {gt_t[30]:.6f})"
    )


def test_an_empty_ground_truth_says_so(tmp_path):
    write_raw_tum(tmp_path, FR1, regular(2), regular(2), [])
    skips = _read_skips(tmp_path, FR1)
    assert skips.as_dict() == {"no_pose": 2}
    assert skips.examples["no_pose"][0].endswith(
        "2 colour frames without a pose: the ground truth is empty"
    )


def test_the_docs_name_the_reasons():
    docs = (Path(__file__).parents[2] / "docs" / "faults.md").read_text()
    for reason in ("no_pose", "pose_gap", "unassociated", "depth_taken"):
        assert f"`{reason}`" in docs


def test_the_schema_reads_the_readers_choice_list():
    from oca_bench.config import schema as S

    assert S.choices_of(S._annotated(S.DataModel.model_fields["intrinsics"]), {}) == list(
        tum.INTRINSICS
    )
