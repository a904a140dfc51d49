"""Conventions users bring from lightning-hydra-template, Hydra and Lightning: Trainer arguments
pass through (and enter the stage keys where they change the training), the debug group,
``experiment=NAME`` without ``+``, a custom ``--help``, no lone baseline node in ``--cfg job``."""

from __future__ import annotations

import json
import sys
import time

import pytest
import yaml
from e2e_utils import cli_inproc
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from omegaconf import OmegaConf

from oca_bench import CONF_DIR
from oca_bench.config.options import UsageError, available, plain
from oca_bench.config.preflight import check_command_line, experiment_spelling
from oca_bench.config.schema import validate
from oca_bench.config.trainer import (
    OWN_KEYS,
    SET_BY_OCA_BENCH,
    lightning_trainer_args,
    trainer_kwargs,
)
from oca_bench.run.chain import EVAL_TRAINER_ARGS, STAGE_TRAINER_ARGS, without_code
from oca_bench.util.keys import content_key

SMOKE = ["+experiment=standard", "scale=smoke"]
# every stage key of `+experiment=standard scale=smoke` before the Trainer arguments passed
# through (computed at commit 0aa6393 with this test's _stage_digest): no override, no new key
DEFAULT_STAGE_DIGEST = "00ef5cc12f48a653"
MATR_PRETRAIN_KEY = "67f68a3bf04950a8"


def _compose(overrides, hydra_cfg=False):
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return compose("config", overrides=overrides, return_hydra_config=hydra_cfg)


@pytest.fixture(scope="module")
def outputs(tmp_path_factory):
    return tmp_path_factory.mktemp("outputs")


@pytest.fixture(scope="module")
def experiment(outputs):
    """overrides -> Experiment (composed with paths.outputs in a shared temporary folder)."""
    from oca_bench.run.experiment import Experiment

    def make(*overrides):
        return Experiment(_compose([*SMOKE, f"paths.outputs={outputs}", *overrides]))

    return make


def _keys(exp) -> dict[str, tuple[list[str], str]]:
    """cell -> (its chain's stage keys, its evaluation identity's key), both without the code
    digest (oca_bench.run.code_identity), which changes with every commit."""
    out = {}
    for cell in exp.cells:
        last = exp.plan.chain(cell)
        ident = without_code(exp.plan.eval_identity(cell, last))
        out[str(cell)] = ([s.base_key for s in last.chain()], content_key(ident))
    return out


def _stage_digest(keys) -> str:
    return content_key(sorted((c, stages) for c, (stages, _) in keys.items()))


def _run(args):
    """``python -m oca_bench *args`` in this process (:func:`e2e_utils.cli_inproc`)."""
    return cli_inproc(args, None, fast=False)


# ---------------------------------------------------------------------------- Trainer arguments


def test_the_trainer_config_lists_every_settable_lightning_argument():
    args = lightning_trainer_args()
    node = OmegaConf.to_container(OmegaConf.load(CONF_DIR / "trainer" / "cpu.yaml"))
    lightning_keys = set(node) - set(OWN_KEYS)
    assert lightning_keys <= set(args)  # nothing the Trainer would reject
    assert set(args) - set(SET_BY_OCA_BENCH) == lightning_keys  # all settable without `+`
    for names in (STAGE_TRAINER_ARGS, EVAL_TRAINER_ARGS):
        for name, neutral in names.items():  # Lightning's own default stays out of the keys
            assert name in args and (args[name] is None or args[name] in neutral), name


def test_trainer_arguments_reach_the_trainer(experiment):
    import lightning as L

    over = [
        "trainer.limit_train_batches=3",
        "trainer.accumulate_grad_batches=2",
        "trainer.detect_anomaly=true",
        "trainer.max_time=00:00:10:00",
        "trainer.max_epochs=2",
    ]
    exp = experiment(*over)
    kw = exp.trainer_kwargs  # what StageRunner and the Evaluator give lightning.Trainer
    assert kw["limit_train_batches"] == 3 and kw["accumulate_grad_batches"] == 2
    assert kw["detect_anomaly"] is True and kw["max_time"] == "00:00:10:00"
    assert "max_epochs" not in kw and not set(OWN_KEYS) & set(kw)  # the stage's epochs
    assert all(v is not None for v in kw.values())  # null = Lightning's default: not passed
    t = L.Trainer(**kw, max_epochs=1, logger=False, enable_checkpointing=False)
    assert t.limit_train_batches == 3 and t.accumulate_grad_batches == 2
    # an argument the config does not list (a newer Lightning's) passes through as well
    assert (
        trainer_kwargs({**plain(exp.cfg.trainer), "inference_mode": False})["inference_mode"]
        is False
    )


def test_progress_bar_null_follows_the_terminal(monkeypatch):
    node = plain(_compose(SMOKE).trainer)
    assert node["enable_progress_bar"] is None
    for tty in (True, False):
        monkeypatch.setattr(sys.stdout, "isatty", lambda tty=tty: tty)
        assert trainer_kwargs(node)["enable_progress_bar"] is tty
    assert trainer_kwargs({**node, "enable_progress_bar": False})["enable_progress_bar"] is False


def test_default_stage_keys_are_unchanged(experiment):
    exp = experiment()
    keys = _keys(exp)
    assert _stage_digest(keys) == DEFAULT_STAGE_DIGEST
    assert keys[str(exp.cells[0])][0][0] == MATR_PRETRAIN_KEY
    assert not any("trainer" in exp.plan.chain(c).config for c in exp.cells)
    # an explicit Lightning default changes no key either (1.0 = every batch)
    same = ["trainer.limit_train_batches=1.0", "trainer.precision=32-true", "trainer.max_steps=-1"]
    assert _keys(experiment(*same)) == keys


@pytest.mark.parametrize(
    "override, enters",
    [
        ("trainer.limit_train_batches=3", {"limit_train_batches": 3}),
        ("trainer.limit_train_batches=1", {"limit_train_batches": 1}),  # int 1: one batch
        ("trainer.fast_dev_run=true", {"fast_dev_run": True}),
        ("trainer.overfit_batches=2", {"overfit_batches": 2}),
        ("trainer.accumulate_grad_batches=4", {"accumulate_grad_batches": 4}),
        ("trainer.gradient_clip_val=0.5", {"gradient_clip_val": 0.5}),
        ("trainer.max_steps=5", {"max_steps": 5}),
        ("trainer.precision=bf16-mixed", {"precision": "bf16-mixed"}),
        ("trainer.enable_progress_bar=false", None),
        ("trainer.log_every_n_steps=1", None),
        ("trainer.detect_anomaly=true", None),
        ("trainer.limit_val_batches=2", None),  # stages have no validation loader
        ("trainer.num_workers=2", None),
    ],
)
def test_trainer_arguments_enter_the_stage_key_where_they_change_training(
    experiment, override, enters
):
    base, exp = _keys(experiment()), experiment(override)
    keys = _keys(exp)
    if enters is None:
        assert keys == base
        return
    for cell in exp.cells:
        for stage in exp.plan.chain(cell).chain():
            assert stage.config["trainer"] == enters
    changed = {k for c in keys for k in keys[c][0]}
    assert not changed & {k for c in base for k in base[c][0]}  # not one stage shared
    assert all(keys[c][1] != base[c][1] for c in keys)  # nor one evaluation


def test_limit_test_batches_enters_the_evaluation_keys_only(experiment):
    base, exp = _keys(experiment()), experiment("trainer.limit_test_batches=2")
    keys = _keys(exp)
    assert all(keys[c][0] == base[c][0] and keys[c][1] != base[c][1] for c in keys)
    cell = exp.cells[0]
    assert exp.plan.eval_identity(cell, exp.plan.chain(cell))["eval"]["limit_test_batches"] == 2
    assert exp.trainer_kwargs["limit_test_batches"] == 2


def test_max_epochs_replaces_every_stages_epoch_count(experiment):
    base = experiment()
    exp = experiment("trainer.max_epochs=3", "experiment.baselines=[matr,flow_i2p]")
    lr, decay = base.scale["train"]["lr"], base.scale["train"]["lr_decay"]
    assert any(len(exp.plan.chain(c).chain()) == 3 and c.baseline == "flow_i2p" for c in exp.cells)
    for cell in exp.cells:
        for i, stage in enumerate(exp.plan.chain(cell).chain()):  # a second stage's too
            assert stage.config["train"]["epochs"] == 3 and "trainer" not in stage.config
            # the step decay resumes after the epochs its chain trained
            assert stage.config["optim"]["lr"] == pytest.approx(lr * decay ** (3 * i))
    # the scale's own epoch count (smoke: 1) is the same stage as no override
    assert _keys(experiment("trainer.max_epochs=1")) == _keys(base)


def test_unknown_trainer_key_is_a_one_line_usage_error():
    r = _run([*SMOKE, "trainer.max_epoch=2"])
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr == "error: trainer.max_epoch: unknown key; did you mean trainer.max_epochs?\n"
    with pytest.raises(UsageError, match=r"^trainer.max_epoch: not an argument of lightning"):
        check_command_line([*SMOKE, "+trainer.max_epoch=2"])
    with pytest.raises(UsageError, match=r"did you mean trainer.max_epochs\?$"):
        check_command_line([*SMOKE, "+trainer.max_epoch=2"])
    with pytest.raises(UsageError, match=r"^trainer.logger: set by oca_bench"):
        check_command_line([*SMOKE, "+trainer.logger=csv"])
    with pytest.raises(UsageError, match=r"^trainer.limit_train_batches=1.5: a float is a"):
        check_command_line([*SMOKE, "trainer.limit_train_batches=1.5"])
    with pytest.raises(UsageError, match=r"^trainer.max_epochs=0: expected an int >= 1"):
        check_command_line([*SMOKE, "trainer.max_epochs=0"])


# ---------------------------------------------------------------------------- debug=...


@pytest.mark.parametrize(
    "name, trainer, max_test_pairs",
    [
        ("fdr", {"fast_dev_run": True}, 3),
        ("limit", {"limit_train_batches": 3}, 3),
        ("overfit", {"max_epochs": 20, "overfit_batches": 3}, 3),
    ],
)
def test_debug_options_compose_and_key_their_stages_apart(
    experiment, name, trainer, max_test_pairs
):
    assert set(available("debug")) == {"none", "fdr", "limit", "overfit"}
    cfg = _compose([*SMOKE, f"debug={name}"])
    validate(cfg)
    assert cfg.debug.name == name and cfg.debug.nan_stage is None  # the test hook is kept
    assert cfg.debug.note.startswith(f"debug={name}: a debug run")  # for its tables
    assert {k: cfg.trainer[k] for k in trainer} == trainer
    assert cfg.scale.eval.max_test_pairs == max_test_pairs
    base = {k for stages, _ in _keys(experiment()).values() for k in stages}
    mine = {k for stages, _ in _keys(experiment(f"debug={name}")).values() for k in stages}
    assert not base & mine
    default = _compose(SMOKE)
    assert default.debug.name is default.debug.note is default.debug.nan_stage is None
    hooked = _compose([*SMOKE, f"debug={name}", "debug.nan_stage=matr/pretrain"])
    assert hooked.debug.nan_stage == "matr/pretrain" and hooked.debug.name == name


def test_debug_fdr_runs_one_baseline_in_seconds(tmp_path):
    t0 = time.time()
    r = _run(
        [
            "experiment=standard",
            "scale=smoke",
            "debug=fdr",
            "experiment.baselines=[matr]",
            "experiment.variants=[base]",
            f"paths.outputs={tmp_path}",
        ]
    )
    assert r.returncode == 0, r.stderr[-3000:]
    assert time.time() - t0 < 120
    [meta] = [
        json.loads(p.read_text()) for p in (tmp_path / "cache" / "stages").glob("*/meta.json")
    ]
    assert meta["config"]["trainer"] == {"fast_dev_run": True}
    assert meta["base_key"] != MATR_PRETRAIN_KEY
    assert any(x.split()[:4] == ["Matr", "1", "x", "1"] for x in r.stdout.splitlines())  # 1 pair
    assert "debug=fdr: a debug run" in r.stdout  # the table says so


# ---------------------------------------------------------------------------- experiment=NAME


@pytest.mark.parametrize("name", available("experiment"))
def test_both_spellings_compose_the_same_config(name):
    plus = OmegaConf.to_container(_compose([f"+experiment={name}"], hydra_cfg=True))
    bare = _compose(experiment_spelling([f"experiment={name}"]), hydra_cfg=True)
    assert OmegaConf.to_container(bare) == plus and bare.hydra.runtime.choices.experiment == name


def test_experiment_without_plus_composes_the_same_config():
    assert experiment_spelling(["experiment=zero_shot", "experiment.seeds=[1]", "-m"]) == [
        "+experiment=zero_shot",
        "experiment.seeds=[1]",
        "-m",
    ]
    plus = OmegaConf.to_container(_compose(["+experiment=zero_shot"]))
    bare = OmegaConf.to_container(_compose(experiment_spelling(["experiment=zero_shot"])))
    assert plus == bare
    assert check_command_line(["experiment=zero_shot", "scale=smoke"]) == 1


@pytest.mark.parametrize("spelling", ["experiment", "+experiment"])
def test_the_experiment_name_check_takes_both_spellings(spelling, capsys):
    from oca_bench.__main__ import _check_experiment_arg

    _check_experiment_arg([f"{spelling}=zero_shot"])
    with pytest.raises(SystemExit) as info:
        _check_experiment_arg([f"{spelling}=zeroshot"])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("error: unknown experiment 'zeroshot'; did you mean 'zero_shot'? known: ")
    with pytest.raises(SystemExit):
        _check_experiment_arg([f"{spelling}=qqq"])  # nothing close: no suggestion
    assert capsys.readouterr().err.startswith("error: unknown experiment 'qqq'; known: ")


def test_cfg_job_without_plus_shows_no_lone_baseline():
    r = _run(["experiment=standard", "scale=smoke", "--cfg", "job"])
    assert r.returncode == 0, r.stderr
    cfg = yaml.safe_load(r.stdout)
    assert cfg["experiment"]["name"] == "standard"
    assert cfg["baseline"] is None and cfg["variant"] is None  # it runs five and three
    assert cfg["debug"] == {"name": None, "note": None, "synthetic": None, "nan_stage": None}


def test_single_baseline_experiments_select_their_baseline(experiment):
    abl = _compose(["+experiment=ablation"])
    assert abl.baseline.name == "matr" and abl.variant.name == "oca"
    assert list(abl.experiment.baselines) == ["matr"] and list(abl.experiment.variants) == ["oca"]
    rt = _compose(["+experiment=runtime"])
    assert rt.baseline.name == "matr" and rt.variant is None
    # baseline=NAME picks the ablated baseline, and its overrides apply to it
    flow = _compose(["+experiment=ablation", "baseline=flow_i2p", "baseline.adapter.tau=0.3"])
    assert list(flow.experiment.baselines) == ["flow_i2p"]
    exp = experiment("baseline=flow_i2p", "baseline.adapter.tau=0.3")  # standard: five
    assert exp.plan.baselines["flow_i2p"]["adapter"]["tau"] == 0.3
    assert (
        exp.plan.baselines["ldf_i2p"]["adapter"]
        == experiment().plan.baselines["ldf_i2p"]["adapter"]
    )
    for over in (["baseline.adapter.tau=0.3"], ["+baseline.adapter.tau=0.3"]):
        with pytest.raises(UsageError, match=r"^baseline.adapter.tau: no single baseline is sel"):
            check_command_line([*SMOKE, *over])


# ---------------------------------------------------------------------------- --help


def test_help_lists_experiments_scales_recipes_debug_and_outputs(tmp_path):
    r = _run(["--help", f"paths.outputs={tmp_path}"])
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    for group in ("experiment", "scale", "recipe", "debug", "trainer", "baseline"):
        [listed] = [line for line in lines if line.startswith(f"{group}: ")]
        assert listed.split(": ", 1)[1].split(", ") == available(group)
    for text in ("python -m oca_bench experiment=", "debug=fdr", "make ui", "--hydra-help"):
        assert text in r.stdout
    assert (
        f"paths.outputs = {tmp_path}" in r.stdout and f"sqlite:///{tmp_path}/mlflow.db" in r.stdout
    )
    own = _run(["--hydra-help"])
    assert own.returncode == 0 and "Hydra (1." in own.stdout and "== Flags ==" in own.stdout
