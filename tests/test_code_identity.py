"""No stale numbers after a code change or a retrain: the code's digest in every key, evaluations
keyed by the weights they test, a planted checkpoint with a matching checksum quarantined, a gone
checkpoint named. Smoke scale, tiny synthetic data (issue 23, cases 1, 5, 13)."""

import hashlib
import json
import logging
import pickle
import shutil

import pytest
import torch
from e2e_utils import FAST, compose_cfg, runs_of

from oca_bench.run import code_identity as ci
from oca_bench.run.checkpoints import load_stage_module
from oca_bench.run.evaluation import check_shared_weights
from oca_bench.run.experiment import run_experiment
from oca_bench.run.stage_cache import StageCache
from oca_bench.util.determinism import state_dict_sha256
from oca_bench.util.keys import file_sha256

TINY = ["+experiment=standard", *FAST, "experiment.baselines=[matr]"]
VARIANTS = "experiment.variants=[ref,zero_oca]"
REF, ZERO = "matr+ref@seven_scenes", "matr+zero-oca@seven_scenes"


def run(out, *extra):
    return run_experiment(compose_cfg([*TINY, VARIANTS, f"paths.outputs={out}", *extra]))


@pytest.fixture
def other_code(monkeypatch):
    """This process's code identity replaced by another commit's (a real digest of other
    bytes); restored afterwards."""

    def use(train: str, evaluate: str):
        ci.code_identity.cache_clear()
        monkeypatch.setattr(ci, "digests", lambda: {"train": train, "eval": evaluate})

    yield use
    ci.code_identity.cache_clear()


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    out = tmp_path_factory.mktemp("store")
    first = run(out)
    assert {r["status"] for r in first["cells"].values()} == {"finished"}
    return out, first


def copy_store(store, tmp_path):
    out = tmp_path / "out"
    shutil.copytree(store[0], out)
    return out


# ---------------------------------------------------------------------------- the digest


def _tree(tmp_path):
    root = tmp_path / "pkg"
    shutil.copytree(ci.PACKAGE_ROOT, root, ignore=shutil.ignore_patterns("__pycache__", "conf"))
    return root


def _digest_literal(root, names, libs):
    """The digest written out: sha256 over 'rel\\0len\\0bytes' per file, then 'lib=v\\0'."""
    h = hashlib.sha256()
    for rel in sorted(names):
        data = (root / rel).read_bytes()
        h.update(f"{rel}\0{len(data)}\0".encode() + data)
    for k in sorted(libs):
        h.update(f"{k}={libs[k]}\0".encode())
    return h.hexdigest()[:16]


def test_digest_follows_training_and_evaluation_code_not_reporting(tmp_path):
    root, libs = _tree(tmp_path), {"torch": "x"}
    base = ci.digests(root, libs)
    (root / "models" / "losses.py").write_text(
        (root / "models" / "losses.py").read_text().replace("fine", "f1ne", 1)
    )
    changed = ci.digests(root, libs)
    assert changed["train"] != base["train"] and changed["eval"] != base["eval"]
    (root / "metrics.py").write_text((root / "metrics.py").read_text() + "\n# x\n")
    evaluated = ci.digests(root, libs)
    assert evaluated["train"] == changed["train"] and evaluated["eval"] != changed["eval"]
    (root / "report" / "tables.py").write_text("# a reporting module\n")
    assert ci.digests(root, libs) == evaluated
    (root / "models" / "new_layer.py").write_text("X = 1\n")  # a new module counts by default
    assert ci.digests(root, libs)["train"] != evaluated["train"]
    assert ci.digests(root, {"torch": "y"})["train"] != ci.digests(root, libs)["train"]
    names = [
        r
        for r, _ in ci.source_files(root)
        if not ci._matches(r, ci.REPORTING) and not ci._matches(r, ci.EVAL_ONLY)
    ]
    assert "models/losses.py" in names and "models/new_layer.py" in names
    assert "report/tables.py" not in names
    assert ci.digests(root, libs)["train"] == _digest_literal(root, names, libs)


def test_the_packages_own_split_modules_are_hashed_where_they_compute():
    """The synthetic generator's modules make the data, so the numbers: every one is hashed
    (REPORTING lists none of them); the tables' plots and the shared drawing style are not."""
    names = {r for r, _ in ci.source_files() if not ci._matches(r, ci.REPORTING)}
    synthetic = [r for r, _ in ci.source_files() if r.startswith("data/synthetic/")]
    assert len(synthetic) >= 9 and set(synthetic) <= names
    assert {"data/synthetic/writers.py", "data/synthetic/cache.py"} <= names
    assert not {"report/plots.py", "viz/style.py", "viz/dashboard.py"} & names
    # what the layout moved out of hashed modules into new ones still changes numbers: the
    # Trainer's arguments, the loss guard, the checkpoint cache, the OCA choices, the batches
    computing = {
        "config/trainer.py",
        "run/callbacks.py",
        "run/stage_cache.py",
        "run/checkpoints.py",
        "run/stages.py",
        "run/chain.py",
        "run/runtime.py",
        "oca/settings.py",
        "oca/attention.py",
        "data/collate.py",
        "data/build.py",
        "data/pair_dataset.py",
        "util/keys.py",
        "util/determinism.py",
    }
    assert computing <= names, sorted(computing - names)


# ---------------------------------------------------------------------------- case 1


def test_a_code_change_retrains_and_reevaluates(store, tmp_path, other_code):
    out = copy_store(store, tmp_path)
    again = run(out)  # same code: everything reused, and counted
    assert again["stages_trained"] == [] and len(again["stages_reused"]) == 2
    assert {r["status"] for r in again["cells"].values()} == {"reused"}
    other_code("0" * 16, "1" * 16)  # e.g. the fine loss weight changed in losses.py
    changed = run(out)
    assert len(changed["stages_trained"]) == 2 and changed["stages_reused"] == []
    assert {r["status"] for r in changed["cells"].values()} == {"finished"}
    other_code("0" * 16, "2" * 16)  # only the code that evaluates changed
    evaluated = run(out)
    assert evaluated["stages_trained"] == [] and len(evaluated["stages_reused"]) == 2
    assert {r["status"] for r in evaluated["cells"].values()} == {"finished"}


def test_code_identity_false_reuses_across_code_and_says_so(store, tmp_path, other_code):
    out = copy_store(store, tmp_path)
    other_code("3" * 16, "4" * 16)  # a cosmetic change
    summary = run(out, "cache.code_identity=false")
    assert summary["stages_trained"] == []
    assert {r["status"] for r in summary["cells"].values()} == {"reused"}
    assert len(summary["reused_across_code"]) == 2 + 2  # 2 stages, 2 evaluations
    _, parents = runs_of(out, "standard", "table")
    newest = max(parents, key=lambda r: r.info.start_time)
    assert newest.data.tags["oca_bench.reused_across_code"] == "2 stage(s), 2 evaluation(s)"
    assert newest.data.metrics["run/reused_across_code"] == 4
    table = summary["table"]
    assert "cache.code_identity=false: 2 stage(s), 2 evaluation(s) were reused" in table
    assert f"Checkpoints trained with {torch.get_num_threads()} torch thread(s)." in table


# ---------------------------------------------------------------------------- case 5


def _replace_weights(cache: StageCache, key: str) -> str:
    """The stage retrained elsewhere: other weights under the same key, a consistent meta."""
    obj = cache.load(key)
    state = {k: v + 0.01 if v.is_floating_point() else v for k, v in obj["state_dict"].items()}
    meta = {**cache.meta(key), "weights_sha256": state_dict_sha256(state)}
    meta.pop("sha256")
    cache.save(key, state, meta)
    return meta["weights_sha256"]


def test_evaluations_follow_the_weights_not_the_stage_key(store, tmp_path):
    out = copy_store(store, tmp_path)
    first = store[1]["cells"]
    assert first[REF]["weights"] == first[ZERO]["weights"]  # Zero-OCA tests Ref's checkpoint
    cache = StageCache(out / "cache" / "stages")
    key = first[REF]["chain"][-1][0]
    new = _replace_weights(cache, key)
    summary = run(out)
    assert summary["stages_trained"] == []
    cells = summary["cells"]
    # main: both reused (keyed by stage key), or one re-evaluated and paired with the other's
    # old numbers; now both are evaluated again, on the same new weights
    assert cells[REF]["status"] == cells[ZERO]["status"] == "finished"
    assert cells[REF]["weights"] == cells[ZERO]["weights"] == new != first[REF]["weights"]


def test_cells_sharing_a_stage_must_share_its_weights():
    ok = {"a": {"chain": [["k1", "w1"], ["k2", "w2"]]}, "b": {"chain": [["k1", "w1"]]}}
    check_shared_weights({**ok, "failed": {"status": "failed"}})
    bad = {**ok, "c": {"chain": [["k1", "w9"], ["k3", "w3"]]}}
    with pytest.raises(RuntimeError, match="cells a and c share stage k1"):
        check_shared_weights(bad)


# ---------------------------------------------------------------------------- case 13 and co


def test_planted_file_with_a_matching_meta_checksum_is_quarantined(store, tmp_path):
    out = copy_store(store, tmp_path)
    key = store[1]["cells"][REF]["chain"][-1][0]
    d = out / "cache" / "stages" / key
    marker = tmp_path / "pwned"

    class Payload:
        def __reduce__(self):
            return (open, (str(marker), "w"))

    (d / "model.pt").write_bytes(pickle.dumps({"state_dict": Payload()}))
    meta = json.loads((d / "meta.json").read_text())
    meta["sha256"] = file_sha256(d / "model.pt")  # the checksum planted too
    (d / "meta.json").write_text(json.dumps(meta))
    summary = run(out)  # main: CheckpointError on every rerun
    assert not marker.exists()
    assert summary["checkpoints_quarantined"] == [key] and summary["stages_trained"] == [key]
    assert len(list((out / "cache" / "stages" / "quarantine").glob(f"{key}-*"))) == 1


def test_a_gone_checkpoint_is_named_and_its_retrain_still_loads_by_run(store, tmp_path):
    out = copy_store(store, tmp_path)
    key = store[1]["cells"][REF]["chain"][-1][0]
    cache = StageCache(out / "cache" / "stages")
    old_run = cache.meta(key)["run_id"]
    assert cache.meta(key)["env"]["torch_threads"] == torch.get_num_threads()
    (out / "cache" / "stages" / key / "model.pt").unlink()
    seen: list[str] = []
    handler = logging.Handler(logging.WARNING)
    handler.emit = lambda record: seen.append(record.getMessage())
    logging.getLogger("oca_bench.run.stages").addHandler(handler)
    try:
        summary = run(out)
    finally:
        logging.getLogger("oca_bench.run.stages").removeHandler(handler)
    assert summary["checkpoints_missing"] == [key] and summary["stages_trained"] == [key]
    assert any("is gone" in m and old_run in m for m in seen), (old_run, seen)
    # the same key retrained to the same weights (same seed, same threads): a new file, so the
    # old run's file checksum no longer matches, yet its weights do
    assert summary["cells"][REF]["weights"] == store[1]["cells"][REF]["weights"]
    uri = f"sqlite:///{out / 'mlflow.db'}"
    module = load_stage_module(old_run, tracking_uri=uri)
    assert state_dict_sha256(module.state_dict()) == summary["cells"][REF]["weights"]


def test_footer_names_mixed_thread_counts():
    import pandas as pd

    from oca_bench.report.tables import provenance_notes

    runs = pd.DataFrame({"param:train.torch_threads": ["1", "1,2", None]})
    (line,) = provenance_notes({}, runs)
    assert line.startswith("Checkpoints trained with 1, 2 torch thread(s): thread counts differ")
    assert provenance_notes({}, pd.DataFrame({"x": [1]})) == []


def test_a_moved_store_still_loads_its_stages_by_run(store, tmp_path):
    out = copy_store(store, tmp_path)
    key = store[1]["cells"][REF]["chain"][-1][0]
    run_id = StageCache(out / "cache" / "stages").meta(key)["run_id"]
    moved = tmp_path / "moved"
    shutil.move(out, moved)  # the tag oca_bench.checkpoint still names out/cache/...
    module = load_stage_module(run_id, tracking_uri=f"sqlite:///{moved / 'mlflow.db'}")
    assert state_dict_sha256(module.state_dict()) == store[1]["cells"][REF]["weights"]
