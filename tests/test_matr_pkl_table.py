"""2D3D-MATR's preprocessed 7-Scenes (``data@source=matr_pkl``) gives a full Table 1: its runs
are tagged with the dataset they read (``seven_scenes``), not with the format (``matr_pkl``);
its metadata is filtered at MATR's own overlap (0.5 for 7-Scenes, none for RGB-D V2); a bad
``dataset`` is a usage error naming the key."""

from __future__ import annotations

import json
import pickle
import shutil
import time
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest
from e2e_utils import FAST, cli_inproc, compose_cfg, runs_of

from oca_bench.config.options import UsageError, plain
from oca_bench.config.schema import validate
from oca_bench.data.build import build_source_datasets
from oca_bench.data.formats.matr_pkl import overlap_threshold
from oca_bench.data.frames import FrameRef

LOW = 0.2  # an overlap under MATR's 7-Scenes threshold (0.5): such test pairs are filtered out
HIGH = 0.9
MATR = ["+experiment=standard", "data@source=matr_pkl", "experiment.baselines=[matr]"]


def _low(i: int) -> bool:
    """Every third test pair is written with a low overlap."""
    return i % 3 == 2


@pytest.fixture(scope="module")
def matr_root(tmp_path_factory) -> Path:
    """A 2D3D-MATR 7-Scenes root made from the pairs of a small synthetic 7-Scenes dataset at
    the smoke scale: ``metadata/{train,val,test}-full.pkl`` (lists of dicts with MATR's fields),
    ``data/<scene>/camera-intrinsics.txt``, colour PNGs, 16-bit depth PNGs in millimetres and
    ``.npy`` clouds. Overlaps are written as HIGH, except every third test pair's (LOW); val
    holds one pair."""
    base = tmp_path_factory.mktemp("matr")
    scale = plain(compose_cfg(["+experiment=standard", "scale=smoke"]).scale)
    source = {
        "format": "seven_scenes",
        "root": str(base / "raw"),
        "synthetic": True,
        "domain": "seven_scenes_like",
        "scenes": 1,
        "frames": 30,
        "sequences_per_scene": 2,
        "seed": 0,
        "split_protocol": "official",
        "on_bad_frame": "skip",
        "pairs": {"augment_train": False},
    }
    ds = build_source_datasets(source, scale["data"], cache_dir=base / "cache")
    root = base / "matr"
    for split in ("train", "val", "test"):
        # (a dataset this small may have no val pairs: then MATR's val holds one train pair)
        part = ds[split] if len(ds[split]) or split != "val" else ds["train"]
        entries = []
        for i, rec in enumerate(part.records[: len(part) if split != "val" else 1]):
            scene = rec["scene"].replace("/", "-")
            rel = f"{scene}/seq-{split}"
            (root / "data" / rel).mkdir(parents=True, exist_ok=True)
            ref = FrameRef.from_dict(rec["image"])
            shutil.copy(ref.rgb_path, root / "data" / rel / f"color_{i:03d}.png")
            depth = cv2.imread(ref.depth_path, cv2.IMREAD_UNCHANGED)  # mm, 65535 = invalid
            assert depth.dtype == np.uint16
            cv2.imwrite(str(root / "data" / rel / f"depth_{i:03d}.png"), depth)
            np.save(root / "data" / rel / f"cloud_{i:03d}.npy", np.load(part.cloud_path(i)))
            np.savetxt(root / "data" / scene / "camera-intrinsics.txt", ref.K)
            low = split == "test" and _low(i)
            entries.append(
                {
                    "scene_name": scene,
                    "image_file": f"{rel}/color_{i:03d}.png",
                    "depth_file": f"{rel}/depth_{i:03d}.png",
                    "cloud_file": f"{rel}/cloud_{i:03d}.npy",
                    "overlap": LOW if low else HIGH,
                    "cloud_to_image": np.asarray(rec["T_cam_cloud"], np.float64),
                }
            )
        assert entries, f"the synthetic dataset has no {split} pairs"
        (root / "metadata").mkdir(exist_ok=True)
        with open(root / "metadata" / f"{split}-full.pkl", "wb") as f:
            pickle.dump(entries, f)
    return root


def _test_pairs(root: Path) -> tuple[int, int]:
    """(all test pairs, those at overlap >= 0.5) of the metadata."""
    with open(root / "metadata" / "test-full.pkl", "rb") as f:
        entries = pickle.load(f)
    return len(entries), sum(e["overlap"] >= 0.5 for e in entries)


# ---------------------------------------------------------------------------- fast checks


def test_overlap_threshold_follows_the_dataset():
    assert overlap_threshold("auto", "seven_scenes") == 0.5
    assert overlap_threshold("auto", "rgbd_v2") is None
    assert overlap_threshold(0.3, "seven_scenes") == 0.3 and overlap_threshold(None, "x") is None
    with pytest.raises(ValueError, match="no filter for dataset 'tum'"):
        overlap_threshold("auto", "tum")


@pytest.mark.parametrize("dataset, kept", [("seven_scenes", "high"), ("rgbd_v2", "all")])
def test_matr_pkl_runs_are_named_and_tagged_by_dataset(matr_root, tmp_path, dataset, kept):
    """The plan names and tags the cells with the dataset; the default filter is MATR's own
    for it; the dataset and the resolved filter enter the data identity."""
    from oca_bench.run.experiment import Experiment

    cfg = compose_cfg(
        [
            *MATR,
            *FAST,
            f"paths.outputs={tmp_path}",
            f"source.root={matr_root}",
            f"source.dataset={dataset}",
        ]
    )
    validate(cfg)
    exp = Experiment(cfg)
    threshold = {"seven_scenes": 0.5, "rgbd_v2": None}[dataset]
    assert exp.data.config("source")["pairs"]["overlap_threshold"] == threshold
    ident = exp.data.identity("source")
    assert ident["data"]["dataset"] == dataset and ident["data"]["format"] == "matr_pkl"
    assert ident["data"]["pairs"]["overlap_threshold"] == threshold
    n_all, n_high = _test_pairs(matr_root)
    assert n_high < n_all
    test = exp.data.datasets("source", "official")["test"]
    assert len(test) == {"high": n_high, "all": n_all}[kept]
    cell = exp.cells[0]
    tags = exp.plan.cell_tags(cell, "Matr")
    assert tags["target"] == tags["source"] == dataset
    assert exp.plan.eval_run_name(cell) == f"eval matr@{dataset}"
    assert exp.plan.chain(cell).tags["source"] == dataset


def test_raw_and_synthetic_identities_leave_the_implied_dataset_out(tmp_path):
    """``dataset`` equal to ``format`` goes without saying: those identities (and so the stage
    and evaluation keys of the raw and synthetic configs) are what they were."""
    from oca_bench.run.experiment import Experiment

    raw = tmp_path / "raw"
    (raw / "chess").mkdir(parents=True)
    (raw / "chess" / "TestSplit.txt").write_text("sequence1\n")
    for over in ([], ["data@source=seven_scenes", f"source.root={raw}"]):
        exp = Experiment(compose_cfg([*MATR[:1], *FAST, f"paths.outputs={tmp_path}", *over]))
        assert exp.data.dataset("source") == "seven_scenes"
        node = exp.data.config("source")
        assert node["dataset"] == node["format"] == "seven_scenes"
        data = exp.data.identity("source")["data"]
        assert data == {k: v for k, v in node.items() if k not in ("root", "dataset")}
        assert exp.plan.target_name(exp.cells[0]) == "seven_scenes"


def test_table_1_keeps_the_runs_of_the_dataset_whatever_its_format():
    """Table 1 filters on the runs' target tag: seven_scenes runs (read from MATR's pickles or
    the raw download) fill it; runs tagged with a format would leave it empty."""
    from oca_bench.report.tables import build_table

    def runs(target):
        return pd.DataFrame(
            [
                {
                    "run_id": f"{v}-{target}",
                    "status": "FINISHED",
                    "start_time": 0,
                    "baseline": "matr",
                    "variant": v,
                    "target": target,
                    "reason": "",
                    "IR": 0.4,
                    "RR": 0.5,
                    "FMR": 0.9,
                }
                for v in ("base", "ref", "oca")
            ]
        )

    ok = build_table("standard", runs("seven_scenes"), n_boot=10)
    matr = ok[ok["baseline"] == "matr"]
    assert list(matr["status"]) == ["ok"] * 3 and set(matr["target"]) == {"seven_scenes"}
    empty = build_table("standard", runs("matr_pkl"), n_boot=10)
    assert set(empty[empty["baseline"] == "matr"]["status"]) == {"missing"}


@pytest.mark.parametrize(
    "overrides, message",
    [
        (
            ["source.dataset=kitti"],
            "source.dataset='kitti': expected one of seven_scenes, tum, scannet, rgbd_v2 "
            "(which dataset it is; format: how it is read)",
        ),
        (
            ["data@source=matr_pkl", "source.root=/d", "source.dataset=tum"],
            "source.dataset='tum': expected one of seven_scenes, rgbd_v2 (the datasets "
            "2D3D-MATR ships as source.format=matr_pkl)",
        ),
        (
            ["+source.pairs.overlap_threshold=auto"],
            "source.pairs.overlap_threshold='auto': only source.format=matr_pkl has a filter "
            "of its own; expected a number or null",
        ),
    ],
)
def test_bad_dataset_settings_are_usage_errors(overrides, message):
    cfg = compose_cfg(["+experiment=standard", *overrides])
    with pytest.raises(UsageError) as info:
        validate(cfg)
    assert str(info.value) == message


def test_targets_read_the_dataset_they_are_named_after():
    over = ["+experiment=zero_shot", "data@targets.scannet=matr_pkl", "targets.scannet.root=/d"]
    over += ["targets.scannet.format=matr_pkl"]
    with pytest.raises(UsageError, match=r"^targets\.scannet\.dataset='seven_scenes': the targ"):
        validate(compose_cfg(over))
    over = ["+experiment=fine_tuning", "data@targets.rgbd_v2=matr_pkl", "targets.rgbd_v2.root=/d"]
    over += ["targets.rgbd_v2.format=matr_pkl", "targets.rgbd_v2.dataset=rgbd_v2"]
    validate(compose_cfg(over))
    two = ["+experiment=standard", "+data@targets.x=synthetic", "experiment.targets=[source,x]"]
    with pytest.raises(UsageError, match=r"source and targets\.x both read dataset seven_scenes"):
        validate(compose_cfg(two))


def test_a_bad_dataset_exits_2_with_one_line(tmp_path):
    args = ["+experiment=standard", "source.dataset=kitti", f"paths.outputs={tmp_path}"]
    r = cli_inproc(args, None, fast=False)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: source.dataset='kitti': expected one")


# ---------------------------------------------------------------------------- end to end


def test_matr_pkl_source_regenerates_a_full_table_1(matr_root, tmp_path):
    from oca_bench.run.experiment import run_experiment

    out = tmp_path / "out"
    cfg = compose_cfg([*MATR, *FAST, f"paths.outputs={out}", f"source.root={matr_root}"])
    validate(cfg)
    t0 = time.time()
    summary = run_experiment(cfg)
    elapsed = time.time() - t0
    names = {"matr@seven_scenes", "matr+ref@seven_scenes", "matr+oca@seven_scenes"}
    assert set(summary["cells"]) == names, summary["cells"]
    assert all(r["status"] == "finished" for r in summary["cells"].values()), summary["cells"]
    assert not (out / "data").exists()  # nothing generated: the pickles are read in place
    client, evals = runs_of(out, "standard", "eval")
    assert len(evals) == 3
    for r in evals:
        t = r.data.tags
        assert t["oca_bench.target"] == t["oca_bench.source"] == "seven_scenes"
        assert t["mlflow.runName"].endswith("@seven_scenes")
        [inp] = r.inputs.dataset_inputs
        assert inp.dataset.name == "seven_scenes/test"
        assert "paper/RR" in r.data.metrics  # Table 1's numbers beside ours
    ident = json.loads(
        Path(
            client.download_artifacts(
                evals[0].info.run_id, "config/eval_identity.json", str(tmp_path)
            )
        ).read_text()
    )
    data = ident["test"]["data"]
    assert data["format"] == "matr_pkl" and data["dataset"] == "seven_scenes"
    assert data["pairs"]["overlap_threshold"] == 0.5
    _, trains = runs_of(out, "standard", "train")
    assert {i.dataset.name for r in trains for i in r.inputs.dataset_inputs} == {
        "seven_scenes/train"
    }
    parent = client.get_run(summary["parent_run_id"])
    assert parent.data.params["source"] == "seven_scenes"
    assert parent.data.params["source_format"] == "matr_pkl"
    csv = client.download_artifacts(parent.info.run_id, "tables/standard.csv", str(tmp_path))
    df = pd.read_csv(csv)
    matr = df[df["baseline"] == "matr"].set_index("variant")
    assert set(matr.index) == {"base", "ref", "oca"}
    assert (matr["status"] == "ok").all(), matr["status"]
    assert (matr["target"] == "seven_scenes").all()
    assert (matr["pairs"] > 0).all() and (matr["pairs"] <= _test_pairs(matr_root)[1]).all()
    assert matr["RR"].notna().all() and matr["IR"].notna().all()
    assert "Table 1" in summary["table"]
    print(f"matr_pkl Table 1 in {elapsed:.1f} s")
