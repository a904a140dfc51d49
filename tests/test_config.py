"""Every experiment config composes (Hydra compose API), and the CLI's guard rails work."""

import subprocess
import sys

import pytest
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from omegaconf import OmegaConf

from oca_bench import CONF_DIR, PAPER_DIR, REPO_ROOT
from oca_bench.experiment import Experiment
from oca_bench.options import available

CONF = str(CONF_DIR)
EXPERIMENTS = [
    "standard",
    "fine_tuning",
    "zero_shot",
    "ablation",
    "ablation_T",
    "ablation_tau",
    "ablation_gamma",
    "ablation_omega",
    "runtime",
]


def _compose(overrides, hydra_cfg=False):
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        return compose("config", overrides=overrides, return_hydra_config=hydra_cfg)


def test_all_experiments_present():
    assert set(EXPERIMENTS) <= set(available("experiment"))


@pytest.mark.parametrize("name", EXPERIMENTS)
@pytest.mark.parametrize("scale", ["smoke", "cpu", "paper"])
def test_experiment_composes_and_resolves(name, scale, tmp_path):
    cfg = _compose([f"+experiment={name}", f"scale={scale}", f"paths.outputs={tmp_path}"])
    OmegaConf.resolve(cfg)
    assert cfg.experiment.name == name
    assert cfg.scale.name == scale
    assert cfg.tracking.uri == f"sqlite:///{tmp_path}/mlflow.db"
    for t in cfg.experiment.targets:
        assert t == "source" or t in cfg.targets
    for b in cfg.experiment.baselines:
        assert (CONF_DIR / "baseline" / f"{b}.yaml").is_file()
    for v in cfg.experiment.variants:
        assert (CONF_DIR / "variant" / f"{v}.yaml").is_file()
    for table in cfg.experiment.tables:
        assert (PAPER_DIR / f"{table}.yaml").is_file()


def test_ablation_grids_are_multirun_with_the_papers_values():
    from oca_bench.paper import load_paper_table

    for p in ("T", "tau", "gamma", "omega"):
        cfg = _compose([f"+experiment=ablation_{p}"], hydra_cfg=True)
        assert str(cfg.hydra.mode) == "RunMode.MULTIRUN"
        grid = [float(v) for v in str(cfg.hydra.sweeper.params[f"oca.{p}"]).split(",")]
        assert grid == [float(v) for v in load_paper_table(f"ablation_{p}")["param"]["values"]]


def test_cells_and_stage_chains_share_the_pretraining(tmp_path):
    cfg = _compose(["+experiment=zero_shot", "scale=smoke", f"paths.outputs={tmp_path}"])
    exp = Experiment(cfg)
    assert len(exp.cells) == 4 * 3
    chains = {exp.cell_name(c): exp.chain(c) for c in exp.cells}
    ref, oca, zero = (chains[f"matr{s}@scannet"] for s in ("+ref", "+oca", "+zero-oca"))
    assert ref.key == zero.key  # Zero-OCA = the X+Ref chain, OCA only at test
    assert ref.key != oca.key
    assert ref.parent.key == oca.parent.key  # the shared tau = 0 pretraining
    assert ref.config["oca"] is None and oca.config["oca"]["tau"] == cfg.oca.tau
    # two-stage baselines start from Matr's own pretraining (one stage for all three)
    flow = chains["flow_i2p+oca@scannet"].chain()
    ldf = chains["ldf_i2p+ref@scannet"].chain()
    assert [s.kind for s in flow] == ["pretrain", "pretrain", "continue"]
    assert flow[0].key == ldf[0].key == ref.parent.key
    assert flow[0].config["baseline"] == "matr" and flow[1].config["baseline"] == "flow_i2p"
    e1 = cfg.scale.train.epochs_pretrain
    assert flow[1].config["train"]["epochs"] == max(1, -(-e1 // 2))
    # later stages resume the pretraining's step decay where it ended
    lr, decay = cfg.scale.train.get("lr", 1e-4), cfg.scale.train.get("lr_decay", 0.95)
    assert ref.parent.config["optim"]["lr"] == lr
    assert ref.config["optim"]["lr"] == pytest.approx(lr * decay**e1)
    assert flow[1].config["optim"]["lr"] == pytest.approx(lr * decay**e1)
    done = e1 + flow[1].config["train"]["epochs"]
    assert flow[2].config["optim"]["lr"] == pytest.approx(lr * decay**done)
    bridge = chains["bridge+ref@scannet"].chain()
    assert [s.kind for s in bridge] == ["pretrain", "continue"]
    n_stages = len({s.key for c in chains.values() for s in c.chain()})
    assert n_stages == 2 + 2 + 2 * 4  # matr, bridge, flow, ldf stage 2; 8 continues


def test_start_from_matr_turns_one_stage_baselines_into_second_stages(tmp_path):
    """scale=cpu lists Bridge and CA-I2P in train.start_from_matr: they load Matr's
    pretraining and train as a second stage; at scale=paper they train from scratch."""
    over = ["+experiment=standard", f"paths.outputs={tmp_path}"]
    cpu = Experiment(_compose(over))
    t = cpu.scale["train"]
    assert set(t["start_from_matr"]) == {"bridge", "ca_i2p"}
    matr_key = cpu.chain(next(c for c in cpu.cells if c.baseline == "matr")).key
    for b in ("bridge", "ca_i2p"):
        cell = next(c for c in cpu.cells if c.baseline == b and c.variant == "base")
        first, second = cpu.chain(cell).chain()
        assert first.key == matr_key and first.config["baseline"] == "matr"
        assert second.config["baseline"] == b and second.kind == "pretrain"
        assert second.config["train"]["epochs"] == max(1, -(-t["epochs_pretrain"] // 2))
        assert second.config["train"]["max_pairs"] == t["max_second_stage_pairs"]
        lr = t["lr"] * t["lr_decay"] ** t["epochs_pretrain"]
        assert second.config["optim"]["lr"] == pytest.approx(lr)
    paper = Experiment(_compose([*over, "scale=paper"]))
    cell = next(c for c in paper.cells if c.baseline == "bridge" and c.variant == "base")
    assert [s.config["baseline"] for s in paper.chain(cell).chain()] == ["bridge"]
    with pytest.raises(ValueError, match="start_from_matr: 'nope'"):
        Experiment(_compose([*over, "scale.train.start_from_matr=[bridge,nope]"]))


def test_stage_and_eval_keys_follow_the_synthetic_generator(tmp_path, monkeypatch):
    """Another generator version or domain definition gives other data, so other keys: cached
    stages and finished evaluations of the old data are not reused."""
    from dataclasses import replace

    from oca_bench.data import synthetic
    from oca_bench.stages import content_key

    exp = Experiment(_compose(["+experiment=standard", "scale=smoke", f"paths.outputs={tmp_path}"]))
    cell = exp.cells[0]

    def keys():
        last = exp.chain(cell)
        return last.key, content_key(exp.eval_identity(cell, last))

    before = keys()
    assert keys() == before
    dom = synthetic.DOMAINS["seven_scenes_like"]
    monkeypatch.setitem(synthetic.DOMAINS, "seven_scenes_like", replace(dom, motion_scale=0.5))
    moved = keys()
    assert moved[0] != before[0] and moved[1] != before[1]
    monkeypatch.setattr(synthetic, "GENERATOR_VERSION", synthetic.GENERATOR_VERSION + 1)
    bumped = keys()
    assert bumped[0] not in (before[0], moved[0]) and bumped[1] not in (before[1], moved[1])


def test_continue_and_second_stages_have_their_own_pair_caps(tmp_path):
    over = ["+experiment=zero_shot", "scale=smoke", f"paths.outputs={tmp_path}"]
    exp = Experiment(_compose([*over, "+scale.train.max_continue_pairs=7"]))
    cell = next(c for c in exp.cells if c.baseline == "bridge" and c.variant == "oca")
    cont = exp.chain(cell)
    assert cont.kind == "continue" and cont.config["train"]["max_pairs"] == 7
    assert cont.parent.config["train"]["max_pairs"] == exp.scale["train"]["max_train_pairs"]
    exp = Experiment(_compose([*over, "+scale.train.max_second_stage_pairs=5"]))
    cell = next(c for c in exp.cells if c.baseline == "flow_i2p" and c.variant == "ref")
    second, first = exp.chain(cell).parent, exp.chain(cell).parent.parent
    assert second.config["train"]["max_pairs"] == 5 and first.config["baseline"] == "matr"
    assert first.config["train"]["max_pairs"] == exp.scale["train"]["max_train_pairs"]
    cell = next(c for c in exp.cells if c.baseline == "bridge" and c.variant == "oca")
    plain = Experiment(_compose(over))  # no cap of its own: the training cap
    assert plain.chain(cell).config["train"]["max_pairs"] == plain.scale["train"]["max_train_pairs"]


def test_fine_tuning_chain_appends_a_target_stage(tmp_path):
    cfg = _compose(["+experiment=fine_tuning", "scale=smoke", f"paths.outputs={tmp_path}"])
    exp = Experiment(cfg)
    cell = next(
        c for c in exp.cells if c.baseline == "matr" and c.variant == "oca" and c.target == "tum"
    )
    chain = exp.chain(cell).chain()
    assert [s.kind for s in chain] == ["pretrain", "continue", "finetune"]
    assert chain[-1].config["data"]["split"] == "finetune"
    assert chain[-1].config["data"]["data"]["format"] == "tum"
    t = cfg.scale.train
    done = t.epochs_pretrain + t.epochs_continue
    lr = t.get("lr", 1e-4) * t.get("lr_decay", 0.95) ** done
    assert chain[-1].config["optim"]["lr"] == pytest.approx(lr)


def test_cli_without_or_with_unknown_experiment_exits_clearly(tmp_path):
    run = [sys.executable, "-m", "oca_bench", f"paths.outputs={tmp_path}"]
    r = subprocess.run(run, capture_output=True, text=True, cwd=REPO_ROOT, timeout=120)
    assert r.returncode == 2 and "no experiment given" in r.stderr and "zero_shot" in r.stderr
    r = subprocess.run(run + ["+experiment=zeroshot"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "unknown experiment 'zeroshot'" in r.stderr


def test_cli_prints_the_config():
    r = subprocess.run(
        [sys.executable, "-m", "oca_bench", "+experiment=zero_shot", "--cfg", "job"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    assert "name: zero_shot" in r.stdout and "scannet_like" in r.stdout
