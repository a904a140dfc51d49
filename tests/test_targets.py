"""Issue 27, items 4 and 5: a zero-shot target is tested on all its pairs (``split_protocol:
auto`` = ``all`` for a real target never trained on; synthetic targets keep their test split),
and every cell's pairs are built and checked before anything trains (a target root that yields
no pairs is one line, exit 2, before any stage)."""

import pickle
import time

import numpy as np
import pytest
from e2e_utils import FAST, cli_inproc, compose_cfg, data_roles, runs_of
from omegaconf import OmegaConf

from oca_bench.data.formats.matr_pkl import read_splits
from oca_bench.data.pairs import split_segments
from oca_bench.data.synthetic import generator as synthetic
from oca_bench.run.data_roles import DataRoles
from oca_bench.run.experiment import Experiment
from oca_bench.util.errors import UsageError

# one zero-shot cell (Matr+Ref) on a TUM target
TUM = [
    "+experiment=zero_shot",
    "+data@targets.tum=tum",
    "experiment.targets=[tum]",
    "experiment.baselines=[matr]",
    "experiment.variants=[ref]",
]


@pytest.fixture(scope="module")
def tum_root(tmp_path_factory):
    """A one-sequence TUM folder (<root>/<sequence>/rgb.txt ...) at the smoke scale's size."""
    root = tmp_path_factory.mktemp("tum") / "tum"
    synthetic.generate(
        root, "tum", domain="tum_like", scenes=1, frames=40, seed=5, image_hw=(48, 64),
        sequences_per_scene=1,
    )  # fmt: skip
    return root


def _roles(overrides, tmp_path) -> DataRoles:
    return data_roles(compose_cfg([*overrides, "scale=smoke"]), tmp_path)


# ---------------------------------------------------------------------------- item 4: splits


def test_split_all_puts_every_sequence_whole_in_test():
    segs = split_segments({"a": 30, "b": 20, "c": 10}, "all", official={"a": "train"})
    assert segs == {"train": [], "val": [], "test": [("a", 0, 30), ("b", 0, 20), ("c", 0, 10)]}


def test_matr_pkl_all_is_train_val_and_test_of_the_metadata(tmp_path):
    scene = tmp_path / "data" / "chess"
    scene.mkdir(parents=True)
    np.savetxt(scene / "camera-intrinsics.txt", np.eye(3))
    entries = []
    for i in range(6):
        for kind in ("color.png", "depth.png"):
            (scene / f"{i}.{kind}").write_bytes(b"x")  # read_splits only checks they exist
        np.save(scene / f"{i}.npy", np.ones((5, 3), np.float32))
        entries.append(
            {
                "scene_name": "chess",
                "image_file": f"chess/{i}.color.png",
                "depth_file": f"chess/{i}.depth.png",
                "cloud_file": f"chess/{i}.npy",
                "overlap": 0.9,
                "cloud_to_image": np.eye(4),
            }
        )
    (tmp_path / "metadata").mkdir()
    for subset, part in (("train", entries[:3]), ("val", entries[3:4]), ("test", entries[4:])):
        with open(tmp_path / "metadata" / f"{subset}-full.pkl", "wb") as f:
            pickle.dump(part, f)
    official = read_splits(tmp_path, "official")
    every = read_splits(tmp_path, "all")
    assert [len(official[s]) for s in ("train", "val", "test")] == [3, 1, 2]
    assert [len(every[s]) for s in ("train", "val", "test")] == [0, 0, 6]
    assert {r["split"] for r in every["test"]} == {"test"}
    assert [r["pair_id"] for r in every["test"]] == [
        r["pair_id"] for s in ("train", "val", "test") for r in official[s]
    ]


def test_auto_split_by_role_protocol_and_data(tum_root, tmp_path):
    real = [*TUM, f"targets.tum.root={tum_root}"]
    roles = _roles(real, tmp_path)
    assert roles.split_protocol("tum") == "all"  # real, zero-shot: every pair
    assert roles.split_protocol("source") == "official"
    assert roles.identity("tum")["split"] == "all"
    explicit = _roles([*real, "targets.tum.split_protocol=official"], tmp_path)
    assert explicit.split_protocol("tum") == "official"
    assert explicit.identity("tum") != roles.identity("tum")  # the split re-evaluates
    # the default table's synthetic target keeps its fixed test split (and its keys: its data
    # identity says official, as before auto existed)
    default = _roles(["+experiment=zero_shot"], tmp_path)
    assert default.split_protocol("scannet") == "official"
    assert default.identity("scannet")["data"]["split_protocol"] == "official"
    # fine-tuning targets: finetune as before; a source is never all
    ft = _roles(["+experiment=fine_tuning", f"targets.tum.root={tum_root}"], tmp_path)
    assert ft.split_protocol("tum") == "finetune" and ft.split_protocol("source") == "official"
    with pytest.raises(UsageError, match=r"^source.split_protocol=all: "):
        _roles(["+experiment=standard", "source.split_protocol=all"], tmp_path)


def test_a_zero_shot_real_target_is_tested_on_every_pair(tum_root, tmp_path):
    """One Matr+Ref cell trained on the synthetic source and tested on the TUM folder: the
    evaluation run's num_test_pairs is every pair the folder gives (official: its last 20 %)."""
    out = tmp_path / "out"
    args = [*TUM, f"targets.tum.root={tum_root}", "scale.eval.max_test_pairs=null", *FAST]
    cfg = compose_cfg([*args, f"paths.outputs={out}"])
    exp = Experiment(cfg)
    summary = exp.run()
    assert [r["status"] for r in summary["cells"].values()] == ["finished"]
    every = exp.data.datasets("tum", "all")
    assert len(every["train"]) == len(every["val"]) == 0
    client, evals = runs_of(out, "zero_shot", "eval")
    assert len(evals) == 1
    run = client.get_run(evals[0].info.run_id)
    assert run.data.params["num_test_pairs"] == str(len(every["test"]))
    tags = {t.key: t.value for d in run.inputs.dataset_inputs for t in d.tags}
    assert tags["oca_bench.split_protocol"] == "all"
    # an explicit official split still works: the test split of the sequence's cut, fewer pairs
    official = Experiment(
        compose_cfg([*args, f"paths.outputs={out}", "targets.tum.split_protocol=official"])
    )
    sizes = official.check_pairs()
    assert 0 < sizes["tum:test"] < len(every["test"])
    assert official.data.split_protocol("tum") == "official"


# ---------------------------------------------------------------------------- item 5: checks


def test_pairs_are_checked_before_training_and_not_rebuilt(tum_root, tmp_path, monkeypatch):
    exp = Experiment(
        compose_cfg([*TUM, f"targets.tum.root={tum_root}", f"paths.outputs={tmp_path}", *FAST])
    )
    sizes = exp.check_pairs()
    assert list(sizes) == ["tum:test", "source:train"]  # the targets first
    assert sizes["tum:test"] > 0 and sizes["source:train"] > 0
    import oca_bench.data.build as build

    def no_rebuild(*a, **k):
        raise AssertionError("pairs built twice")

    monkeypatch.setattr(build, "build_source_datasets", no_rebuild)
    assert exp.data.loader("tum", "all", "test", False, None) is not None  # from DataRoles
    many = sizes["tum:test"] + 1
    exp = Experiment(
        compose_cfg(
            [
                *TUM,
                f"targets.tum.root={tum_root}",
                f"paths.outputs={tmp_path}",
                f"experiment.min_test_pairs={many}",
                *FAST,
            ]
        )
    )
    monkeypatch.undo()
    with pytest.raises(UsageError) as info:
        exp.check_pairs()
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith(f"targets.tum.root={tum_root}: {many - 1} test pairs (split_protocol=all")
    assert f"needs >= {many} (experiment.min_test_pairs)" in msg
    assert "1 sequence(s) under" in msg and "or lower experiment.min_test_pairs" in msg


def test_a_source_without_training_pairs_is_named(tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    exp = Experiment(
        compose_cfg(
            [
                "+experiment=standard",
                "experiment.baselines=[matr]",
                "data@source=tum",
                f"source.root={empty}",
                f"paths.outputs={tmp_path}",
                *FAST,
            ]
        )
    )
    with pytest.raises(UsageError) as info:
        exp.check_pairs()
    msg = str(info.value)
    assert msg.startswith(f"source.root={empty}: no pairs at all (split_protocol=official): ")
    assert f"no sequence folders with rgb.txt under {empty}; point source.root at" in msg


def _cli(args, out):
    """``python -m oca_bench`` (in this process) expected to fail: its one error line."""
    t0 = time.time()
    p = cli_inproc([*TUM, *args], out)
    assert p.returncode == 2, p.stderr
    lines = [s for s in p.stderr.splitlines() if s.startswith("error:")]
    assert len(lines) == 1 and "Traceback" not in p.stderr, p.stderr
    return lines[0], time.time() - t0


def test_a_target_root_that_is_a_sequence_folder_is_exit_2_at_once(tum_root, tmp_path):
    """``targets.tum.root=<the sequence folder itself>``: one line naming the key, what it
    found and the parent to use, from the command line's preflight: nothing made at all."""
    (seq,) = [p for p in tum_root.iterdir() if p.is_dir()]
    out = tmp_path / "out"
    line, elapsed = _cli([f"targets.tum.root={seq}"], out)
    assert line == (
        f"error: targets.tum.root={seq}: no sequence folders with rgb.txt under {seq}; it is a "
        f"sequence folder itself; use its parent: targets.tum.root={tum_root.resolve()}"
    )
    assert elapsed < 30, elapsed  # about 2 s on an idle machine
    assert not out.exists()


def test_the_experiment_checks_the_pairs_of_a_sequence_folder_too(tum_root, tmp_path):
    """Past the preflight (an Experiment made in process), the pair check says the same."""
    (seq,) = [p for p in tum_root.iterdir() if p.is_dir()]
    exp = Experiment(
        compose_cfg([*TUM, f"targets.tum.root={seq}", f"paths.outputs={tmp_path}", *FAST])
    )
    with pytest.raises(UsageError) as info:
        exp.check_pairs()
    assert str(info.value) == (
        f"targets.tum.root={seq}: no pairs at all (split_protocol=all): no sequence folders "
        f"with rgb.txt under {seq}; it is a sequence folder itself; use its parent: "
        f"targets.tum.root={tum_root.resolve()}"
    )


def test_too_few_test_pairs_are_exit_2_before_any_stage(tum_root, tmp_path):
    """A root that passes the preflight but gives fewer test pairs than
    experiment.min_test_pairs: one line, exit 2, before any stage trains (no train or eval run,
    no stage cached) and before the source is even generated (the targets are checked
    first)."""
    out = tmp_path / "out"
    line, _ = _cli([f"targets.tum.root={tum_root}", "experiment.min_test_pairs=1000"], out)
    assert line.startswith(f"error: targets.tum.root={tum_root}: ")
    assert "test pairs (split_protocol=all; needs >= 1000 (experiment.min_test_pairs))" in line
    _, runs = runs_of(out, "zero_shot")
    assert [(r.data.tags.get("oca_bench.kind"), r.info.status) for r in runs] == [
        ("table", "FAILED")
    ]
    assert not list((out / "cache").glob("stages/**/*.ckpt"))
    assert not (out / "cache" / "stages").exists() or not any((out / "cache" / "stages").iterdir())
    assert not (out / "data").exists() or not any((out / "data").iterdir())


def _evaluate_cfg(overrides):
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    from oca_bench import CONF_DIR

    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return compose("evaluate", overrides=["ckpt_path=unused", "scale=smoke", *overrides])


def test_evaluate_tests_a_zero_shot_real_target_on_every_pair(tum_root, tmp_path):
    """python -m oca_bench.evaluate's data roles (oca_bench/run/evaluate.py data_roles): a
    checkpoint of the synthetic source on a real TUM target is zero_shot on all its pairs; an
    explicit split is kept; a foreign checkpoint's target given as all still calibrates on a
    training split (its source copy's official)."""
    from oca_bench.run.evaluate import data_roles

    exp = Experiment(
        compose_cfg([*TUM, f"targets.tum.root={tum_root}", f"paths.outputs={tmp_path}", *FAST])
    )
    stage_cfg = exp.plan.chain(exp.cells[0]).config  # trained on the synthetic source
    target = ["data@target=tum", f"target.root={tum_root}", f"paths.outputs={tmp_path}"]
    cfg = _evaluate_cfg(target)
    scale = OmegaConf.to_container(cfg.scale, resolve=True)
    roles, role, protocol = data_roles(cfg, stage_cfg, scale)
    assert (role, protocol, roles.split_protocol(role)) == ("tum", "zero_shot", "all")
    cfg = _evaluate_cfg([*target, "target.split_protocol=official"])
    roles, role, _ = data_roles(cfg, stage_cfg, scale)
    assert roles.split_protocol(role) == "official"
    cfg = _evaluate_cfg([*target, "target.split_protocol=all"])
    roles, role, protocol = data_roles(cfg, {"data": {}}, scale)  # no data of ours: foreign
    assert (protocol, roles.split_protocol(role), roles.split_protocol("source")) == (
        "zero_shot",
        "all",
        "official",
    )
