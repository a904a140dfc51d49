"""``python -m oca_bench.evaluate`` end to end at ``scale=paper`` on an authors' checkpoint.

The fixture of ``tests/test_matr_official.py`` (their 2D3D-MATR code's seeded random weights at
reduced widths, their forward's outputs; ``fixtures/matr_official/PROVENANCE.md``) also holds
the two real redkitchen pairs in 2D3D-MATR's layout (``dataset/``). The entry point reads them
with our ``matr_pkl`` reader, builds the point pyramid with our collate (at their neighbour
limits, ``scale.data.neighbor_limits``), imports the weights (``ckpt_format=matr_official``)
and evaluates base and Zero-OCA: the base records hold their forward's node pairs, fine pairs
and PnP pose, pair by pair; the table prints the paired gain and Table 1's Matr row.
Slow (about 30 s of CPU: 480 x 640 images, two evaluations)."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from e2e_utils import ENV, runs_of

from oca_bench import REPO_ROOT

pytestmark = pytest.mark.slow

FIXTURE = Path(__file__).parent / "fixtures" / "matr_official"
POSE_TOL = 1e-3


def width_overrides(config: dict) -> list[str]:
    """scale.model overrides giving our skeleton their reduced config's widths."""
    m = config["full_config"]["model"]
    ib, pb, tf = m["image_backbone"], m["point_backbone"], m["transformer"]
    c = ib["init_dim"]
    return [
        f"scale.model.image_channels=[{c},{2 * c},{4 * c}]",
        f"scale.model.fine_dim={ib['output_dim']}",
        f"scale.model.point_init_dim={pb['init_dim']}",
        f"scale.model.transformer_dim={tf['hidden_dim']}",
    ]


@pytest.fixture(scope="module")
def evaluated(tmp_path_factory):
    if not (FIXTURE / "dataset" / "metadata" / "test-full.pkl").is_file():
        pytest.skip("fixtures/matr_official lacks dataset/")
    work = tmp_path_factory.mktemp("matr_eval")
    root = shutil.copytree(FIXTURE / "dataset", work / "7scenes")
    config = json.loads((FIXTURE / "config.json").read_text())
    limits = ",".join(str(v) for v in config["neighbor_limits_calibrated"])
    cmd = [
        sys.executable,
        "-m",
        "oca_bench.evaluate",
        f"ckpt_path={FIXTURE / 'weights.pt'}",
        "ckpt_format=matr_official",
        "trained_on=seven_scenes",
        "scale=paper",
        "recipe=matr",
        "scale.model.grayscale=true",
        *width_overrides(config),
        f"scale.data.neighbor_limits=[{limits}]",
        "data@target=matr_pkl",
        f"target.root={root}",
        "variants=[base,zero_oca]",
        f"paths.outputs={work / 'out'}",
        "trainer.enable_progress_bar=false",
    ]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=900, env=ENV, cwd=REPO_ROOT)
    assert r.returncode == 0, r.stderr[-3000:]
    client, evals = runs_of(work / "out", "evaluate", "eval")
    records = {}
    for run in evals:
        path = client.download_artifacts(run.info.run_id, "records/pairs.json", str(work))
        records[run.data.tags["oca_bench.variant"]] = json.loads(Path(path).read_text())
    _, parents = runs_of(work / "out", "evaluate", "table")
    (parent,) = parents
    table = client.download_artifacts(parent.info.run_id, "tables/evaluate.csv", str(work))
    return evals, records, table, r.stdout


def test_runs_are_tagged_as_the_standard_protocol_on_7_scenes(evaluated):
    evals, records, _, _ = evaluated
    assert sorted(records) == ["base", "zero_oca"]
    for run in evals:
        t = run.data.tags
        assert t["oca_bench.ckpt_format"] == "matr_official" and t["oca_bench.scale"] == "paper"
        assert t["oca_bench.protocol"] == "standard"
        assert t["oca_bench.source"] == t["oca_bench.target"] == "seven_scenes"
        assert "train.torch_threads" not in run.data.params  # a foreign checkpoint has no record


def test_base_records_hold_their_forward_pair_by_pair(evaluated):
    _, records, _, _ = evaluated
    theirs = torch.load(FIXTURE / "outputs.pt", weights_only=True)
    ours = {r["pair_id"].rsplit("_", 1)[-1]: r for r in records["base"]}
    assert sorted(ours) == ["000420", "000440"]  # the metadata's clouds, in their order
    for frame, o in zip(["000420", "000440"], theirs):
        r = ours[frame]
        assert r["n_coarse"] == len(o["img_node_corr_indices"])
        assert r["n_corr"] == len(o["img_corr_indices"])
        if o["estimated_transform"] is None:  # fewer than 4 fine pairs: no PnP
            assert r["T_est"] is None and not r["registered"]
        else:
            est = np.asarray(r["T_est"])
            assert np.abs(est - o["estimated_transform"].numpy()).max() <= POSE_TOL


def test_zero_oca_records_and_the_paired_gain(evaluated):
    import pandas as pd

    _, records, table, stdout = evaluated
    zero = records["zero_oca"]
    assert len(zero) == 2 and all(np.isfinite(r["IR"]) and r["n_coarse"] > 0 for r in zero)
    df = pd.read_csv(table)
    base = df[df["variant"] == "base"].iloc[0]
    row = df[df["variant"] == "zero_oca"].iloc[0]
    assert pd.notna(row["RR_gain"]) and pd.notna(row["RR_gain_lo"]) and pd.notna(row["IR_gain"])
    assert base["IR_paper"] == pytest.approx(0.453) and base["RR_paper"] == pytest.approx(0.472)
    assert "paper numbers of Table 1" in " ".join(stdout.split())  # the console wraps at 100
