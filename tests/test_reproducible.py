"""Same command, same numbers (on one machine): a chain trained twice gives the same weights,
bit for bit, and the same per-pair records and table; the pieces that make it so."""

import csv
import json

import numpy as np
import pytest
import torch
from e2e_utils import cli, cli_inproc, runs_of, shared_data
from toy_batch import skeleton_kwargs

from oca_bench.data.collate import calibrate_neighbors
from oca_bench.data.pair_dataset import PairDataset
from oca_bench.models.lit import I2PLitModule
from oca_bench.util import determinism

# a two-stage chain (pretrain -> continue) of the baseline with random draws in training
# (dropout, noise) and at test time (its seeded sampling)
CHAIN = ["+experiment=standard", "experiment.baselines=[bridge]", "experiment.variants=[ref]"]


def stage_weights(out) -> dict[str, str]:
    """stage name -> SHA-256 of its trained state dict."""
    hashes = {}
    for meta_file in sorted((out / "cache" / "stages").glob("*/meta.json")):
        name = json.loads(meta_file.read_text())["name"]
        ckpt = torch.load(meta_file.parent / "model.pt", map_location="cpu", weights_only=True)
        hashes[name] = determinism.state_dict_sha256(ckpt["state_dict"])
    return hashes


def eval_records(out, tmp) -> dict[str, list[dict]]:
    """cell name -> its per-pair records without the timings."""
    client, runs = runs_of(out, "standard", "eval")
    recs = {}
    for r in runs:
        path = client.download_artifacts(r.info.run_id, "records/pairs.json", str(tmp))
        rows = json.loads(open(path).read())
        recs[r.info.run_name] = [
            {k: v for k, v in x.items() if not k.startswith("time")} for x in rows
        ]
    return recs


def table_rows(out, tmp) -> list[dict]:
    """The table CSV's rows without the MLflow run ids (new ones every run)."""
    client, runs = runs_of(out, "standard", "table")
    (run,) = runs
    path = client.download_artifacts(run.info.run_id, "tables/standard.csv", str(tmp))
    with open(path, newline="") as f:
        return [{k: v for k, v in row.items() if k != "run_id"} for row in csv.DictReader(f)]


def _twice(tmp_path, runs) -> None:
    """The chain run by each of ``runs`` (two of ``cli`` / ``cli_inproc``): the same weights,
    bit for bit, the same per-pair records and the same table."""
    results = []
    for name, run in zip("ab", runs):
        out = tmp_path / name
        res = run([*CHAIN, *shared_data()], out, timeout=300) if run is cli else run(CHAIN, out)
        assert res.returncode == 0, res.stderr[-3000:]
        dl = tmp_path / f"dl_{name}"
        dl.mkdir()
        results.append((stage_weights(out), eval_records(out, dl), table_rows(out, dl)))
    (w_a, rec_a, tab_a), (w_b, rec_b, tab_b) = results
    assert set(w_a) == {"bridge/pretrain", "bridge+ref/continue"}, w_a
    assert w_a == w_b  # exact: the same bytes
    assert rec_a and rec_a == rec_b
    assert all(len(r) > 0 for r in rec_a.values())
    assert tab_a and tab_a == tab_b


def test_same_seed_twice_in_this_process_gives_the_same_weights_records_and_table(tmp_path):
    # both after whatever this process ran before, the second after the first as well (global
    # RNGs, caches, Lightning's state all moved on): the numbers depend on none of it
    _twice(tmp_path, (cli_inproc, cli_inproc))


@pytest.mark.slow  # a process of its own (about 50 s in all); by default: the test above
def test_same_seed_twice_gives_the_same_weights_records_and_table(tmp_path):
    # once in a process of its own, once in this one (after whatever this process ran before):
    # the numbers depend on neither
    _twice(tmp_path, (cli, cli_inproc))


def _dataset(n: int = 3, augment: bool = True) -> PairDataset:
    return PairDataset([{"cloud_file": "-"}] * n, augment=augment, seed=5)


def _draw(ds: PairDataset, i: int) -> np.ndarray:
    return ds._rng(i).random(4)


def test_augmentation_depends_on_seed_index_epoch_not_on_history():
    fresh, used = _dataset(), _dataset()
    for i in (0, 1, 2, 1):  # draws, e.g. an earlier stage or the neighbour calibration
        _draw(used, i)
    used.set_epoch(0)
    assert np.array_equal(_draw(fresh, 1), _draw(used, 1))
    fresh.set_epoch(0)
    first = _draw(fresh, 1)
    assert not np.array_equal(_draw(fresh, 0), first)  # per index
    assert not np.array_equal(_draw(fresh, 1), first)  # the same index again: a new draw
    fresh.set_epoch(1)
    assert not np.array_equal(_draw(fresh, 1), first)  # per epoch
    plain = _dataset(augment=False)
    assert np.array_equal(_draw(plain, 2), _draw(plain, 2))  # no augmentation: per index only


def test_neighbour_calibration_leaves_the_training_draws_alone(tmp_path):
    pts = np.random.default_rng(0).uniform(0, 1, (300, 3))
    np.save(tmp_path / "c.npy", pts)
    ds = PairDataset(
        [{"cloud_file": str(tmp_path / "c.npy"), "T_cam_cloud": np.eye(4).tolist()}] * 2,
        augment=True,
        max_points=200,
        seed=3,
    )
    before = ds.load_points(1)[0]
    ds.set_epoch(0)
    calibrate_neighbors(ds, {"num_stages": 2, "base_voxel_m": 0.1})
    assert np.array_equal(ds.load_points(1)[0], before)


def test_initial_weights_come_from_the_seed_not_the_global_rng():
    kw = skeleton_kwargs("smoke")
    lit = {  # optimiser and test-time settings: they draw nothing
        "lr": 1e-4, "weight_decay": 1e-6, "lr_decay": 0.95, "pnp_iterations": 100,
        "pnp_reprojection_px": 4.0, "pnp_method": "ransac", "pnp_refine": False,
        "num_examples": 0,
    }  # fmt: skip
    torch.manual_seed(1)
    a = I2PLitModule(model=kw, rng_seed=4, **lit)
    torch.rand(10)  # other global draws in between
    b = I2PLitModule(model=kw, rng_seed=4, **lit)
    c = I2PLitModule(model=kw, rng_seed=5, **lit)
    sha = [determinism.state_dict_sha256(m.state_dict()) for m in (a, b, c)]
    assert sha[0] == sha[1] != sha[2]
    torch.manual_seed(4)
    d = I2PLitModule(model=kw, rng_seed=None, **lit)  # None: the global RNG decides, as before
    assert determinism.state_dict_sha256(d.state_dict()) == sha[0]


def test_derived_seeds_are_stable_across_processes_and_machines():
    # a literal: Python's salted hash() or any per-process state would break reruns
    assert determinism.derive_seed(0, "eval", "pair-1") == 6089052697274821724
    g1, g2 = determinism.generator(11), determinism.generator(11)
    assert torch.equal(determinism.randperm(50, "cpu", g1), determinism.randperm(50, "cpu", g2))
    x = torch.ones(1000)
    y = determinism.dropout(x, 0.5, determinism.generator(3))
    assert torch.equal(y, determinism.dropout(x, 0.5, determinism.generator(3)))
    assert set(y.unique().tolist()) == {0.0, 2.0}


def test_forked_rng_draws_as_after_torch_manual_seed_and_restores_the_state():
    torch.manual_seed(123)
    outer = torch.get_rng_state()
    for seed in (0, 7, (1 << 63) - 5, (1 << 64) + 9):  # the 63-bit mask applies to both
        with determinism.forked_rng(seed):
            got = (torch.rand(4), torch.randperm(9), torch.randn(3))
        assert torch.equal(torch.get_rng_state(), outer)
        torch.manual_seed(seed & ((1 << 63) - 1))
        want = (torch.rand(4), torch.randperm(9), torch.randn(3))
        torch.set_rng_state(outer)
        assert all(torch.equal(a, b) for a, b in zip(got, want, strict=True))
