"""Usage errors before any work: the schemas of oca_bench.config.schema on composed configs, the
command-line preflight (Hydra's composition errors, sweeps) and the CLI's one-line exit 2."""

import copy

import pytest
from e2e_utils import cli_inproc, compose_cfg, data_roles

from oca_bench.config import schema as V
from oca_bench.config.preflight import check_command_line
from oca_bench.config.schema import UsageError, available, validate

EXPERIMENTS = available("experiment")


def _error(overrides: list[str]) -> str:
    with pytest.raises(UsageError) as info:
        validate(compose_cfg(overrides))
    msg = str(info.value)
    assert "\n" not in msg
    return msg


def _ok(overrides: list[str]) -> None:
    validate(compose_cfg(overrides))


# ---------------------------------------------------------------------------- existing configs


@pytest.mark.parametrize("scale", ["smoke", "cpu", "paper"])
def test_every_experiment_config_validates_clean(scale):
    assert len(EXPERIMENTS) >= 9
    for name in EXPERIMENTS:
        _ok([f"+experiment={name}", f"scale={scale}"])


def test_every_job_of_the_paper_grids_validates():
    for p, n in (("T", 5), ("tau", 5), ("gamma", 4), ("omega", 4)):
        assert check_command_line([f"+experiment=ablation_{p}", "scale=smoke"]) == n
    assert check_command_line(["+experiment=ablation", "oca.T=1,2,3"], multirun=True) == 3


def test_a_large_sweep_validates_each_swept_value_once():
    big = ["+experiment=ablation", "baseline=glob(*)", "oca.T=range(0,11)"]  # 6 x 11 x 2 jobs
    assert check_command_line([*big, "oca.tau=0.1,0.2"], multirun=True) == 1 + 5 + 10 + 1
    with pytest.raises(UsageError, match=r"oca.tau=-1: expected a number >= 0 \(sweep job"):
        check_command_line([*big, "oca.tau=0.1,-1"], multirun=True)


# ---------------------------------------------------------------------------- oca


@pytest.mark.parametrize(
    "override, expected",
    [
        ("oca.tau=abc", "oca.tau='abc': expected a number >= 0"),
        ("oca.tau=-0.1", "oca.tau=-0.1: expected a number >= 0"),
        ("oca.tau=nan", "oca.tau=nan: expected a number >= 0"),
        ("oca.gamma=0", "oca.gamma=0: expected a number > 0"),
        ("oca.omega=1.5", "oca.omega=1.5: expected a number in [0, 1]"),
        ("oca.omega=-0.1", "oca.omega=-0.1: expected a number in [0, 1]"),
        ("oca.T=-1", "oca.T=-1: expected an int >= 0"),
        ("oca.T=1.5", "oca.T=1.5: expected an int >= 0"),
        ("oca.T=true", "oca.T=true: expected an int >= 0"),
        ("oca.T='3'", "oca.T='3': expected an int >= 0"),
        ("oca.form=papr", "oca.form='papr': expected one of paper, reference"),
        ("+oca.tua=0.2", "oca.tua: unknown key (set to 0.2); valid keys of oca: T, tau, gamma"),
        ("~oca.tau", "oca.tau is missing: expected a number >= 0"),
        ("oca.tau=${nope}", "oca.tau=${nope}: cannot be resolved"),
    ],
)
def test_oca_rules(override, expected):
    assert expected in _error(["+experiment=ablation", override])


def test_oca_accepts_the_edges_and_ints_for_floats():
    _ok(["+experiment=ablation", "oca.T=0", "oca.tau=0", "oca.gamma=2", "oca.omega=1"])
    _ok(["+experiment=ablation", "oca.omega=0", "oca.form=reference", "oca.tau=1"])


# ---------------------------------------------------------------------------- experiment


@pytest.mark.parametrize(
    "override, expected",
    [
        ("experiment.baselines=[matr,foo]", "experiment.baselines[1]='foo': expected one of"),
        ("experiment.variants=[oca,x]", "experiment.variants[1]='x': expected one of base, oca"),
        ("experiment.targets=[scannet]", "experiment.targets[0]='scannet': expected one of"),
        ("experiment.protocol=std", "'std': expected one of standard, fine_tuning, zero_shot"),
        ("experiment.baselines=[]", "experiment.baselines=[]: expected a list of at least 1"),
        ("experiment.tables=[nope]", "experiment.tables[0]='nope': expected one of"),
        ("experiment.baselines=matr", "experiment.baselines='matr': expected a list"),
        ("seed=abc", "seed='abc': expected an int"),
        ("scale.train.start_from_matr=[bridge,matr]", "start_from_matr[1]='matr'"),
        ("scale.data.neighbor_limits=[10,20]", "neighbor_limits has 2 entries, num_stages is 4"),
        ("scale.data.neighbor_limits=[10,20,0,3]", "neighbor_limits[2]=0: expected an int >= 1"),
    ],
)
def test_experiment_rules(override, expected):
    msg = _error(["+experiment=standard", override])
    assert expected in msg
    if "baselines[1]" in msg:
        assert "bridge, ca_i2p, diff_reg, flow_i2p, ldf_i2p, matr" in msg


def test_neighbor_limits_set_the_collate_instead_of_calibrating(tmp_path):
    over = ["+experiment=standard", "scale=smoke", "scale.data.neighbor_limits=[9,8,7,6]"]
    _ok(over)
    roles = data_roles(compose_cfg(over), tmp_path)
    assert roles.collate().neighbor_limits == [9, 8, 7, 6]  # no data read, nothing calibrated
    assert not (tmp_path / "cache" / "neighbors").exists()


def test_targets_are_source_or_data_configs():
    _ok(["+experiment=zero_shot", "experiment.targets=[scannet,source]"])
    assert "one of source, scannet" in _error(["+experiment=zero_shot", "experiment.targets=[x]"])
    _ok(["+experiment=standard", "+data@targets.tum=synthetic", "experiment.targets=[tum]"])


def test_no_experiment_is_a_usage_error():
    assert "no experiment given" in _error([]) and "zero_shot" in _error([])


# ---------------------------------------------------------------------------- trainer


@pytest.mark.parametrize("trainer", ["gpu", "ddp"])
def test_gpu_trainers_need_a_visible_gpu(trainer, monkeypatch):
    monkeypatch.setattr(V, "_cuda_available", lambda: False)
    msg = _error(["+experiment=standard", f"trainer={trainer}"])
    assert msg.startswith("trainer.accelerator='gpu': no GPU is visible") and "trainer=cpu" in msg
    msg = _error(["+experiment=standard", "trainer.accelerator=auto", "trainer.devices=-1"])
    assert "trainer.accelerator='auto': no GPU is visible" in msg
    monkeypatch.setattr(V, "_cuda_available", lambda: True)
    _ok(["+experiment=standard", f"trainer={trainer}"])
    _ok(["+experiment=standard", f"trainer={trainer}", "trainer.devices=[0,1]"])


def test_cpu_trainer_never_asks_for_cuda(monkeypatch):
    def boom():
        raise AssertionError("torch.cuda asked for a CPU trainer")

    monkeypatch.setattr(V, "_cuda_available", boom)
    _ok(["+experiment=standard", "trainer.devices=2", "trainer.accelerator=auto"])
    _ok(["+experiment=standard", "trainer.devices=auto"])


@pytest.mark.parametrize(
    "override, expected",
    [
        ("trainer.num_workers=-1", "trainer.num_workers=-1: expected an int >= 0"),
        ("trainer.num_workers=1.5", "trainer.num_workers=1.5: expected an int >= 0"),
        ("trainer.devices=0", "trainer.devices=0: expected an int >= 1 or -1 or 'auto' or a list"),
        ("trainer.devices=[-2]", "trainer.devices[0]=-2: expected an int >= 0"),
        ("trainer.devices=-1", "trainer.devices=-1: with trainer.accelerator='cpu'"),
        ("trainer.accelerator=tpu", "trainer.accelerator='tpu': expected one of cpu, gpu"),
        ("trainer.num_threads=0", "trainer.num_threads=0: expected an int >= 1 or null"),
    ],
)
def test_trainer_rules(override, expected):
    assert expected in _error(["+experiment=standard", override])


# ---------------------------------------------------------------------------- scale


@pytest.mark.parametrize(
    "override, expected",
    [
        ("scale.eval.pnp_iterations=0", "scale.eval.pnp_iterations=0: expected an int >= 1"),
        ("scale.eval.pnp_reprojection_px=0", "pnp_reprojection_px=0: expected a number > 0"),
        ("scale.eval.coarse_topk=0", "scale.eval.coarse_topk=0: expected an int >= 1"),
        ("scale.eval.coarse_threshold=1.5", "coarse_threshold=1.5: expected a number in [0, 1]"),
        ("scale.eval.num_correspondences=0", "num_correspondences=0: expected an int >= 1"),
        ("scale.eval.fine_topk=1.0", "scale.eval.fine_topk=1.0: expected an int >= 1"),
        ("scale.eval.fine_threshold=-0.5", "fine_threshold=-0.5: expected a number in [0, 1]"),
        ("scale.eval.max_test_pairs=0", "max_test_pairs=0: expected an int >= 1 or null"),
        ("+scale.eval.pnp_iteration=9", "scale.eval.pnp_iteration: unknown key (set to 9)"),
        ("scale.train.epochs_pretrain=0", "epochs_pretrain=0: expected an int >= 1"),
        ("scale.train.epochs_continue=-1", "epochs_continue=-1: expected an int >= 0"),
        ("+scale.train.epochs_extra=-1", "scale.train.epochs_extra=-1: expected an int >= 0"),
        ("scale.train.lr=0", "scale.train.lr=0: expected a number > 0"),
        ("scale.train.lr_decay=0", "scale.train.lr_decay=0: expected a number in (0, 1]"),
        ("scale.train.lr_decay=1.5", "scale.train.lr_decay=1.5: expected a number in (0, 1]"),
        ("scale.train.max_train_pairs=0", "max_train_pairs=0: expected an int >= 1 or null"),
        ("scale.train.max_continue_pairs=abc", "max_continue_pairs='abc': expected an int >= 1"),
    ],
)
def test_scale_rules(override, expected):
    assert expected in _error(["+experiment=standard", "scale=cpu", override])


def test_scale_accepts_nulls_and_edges():
    over = ["+experiment=standard", "scale=cpu"]
    _ok([*over, "scale.eval.max_test_pairs=null", "scale.train.max_train_pairs=null"])
    _ok([*over, "scale.train.lr_decay=1", "scale.eval.fine_threshold=1", "scale.train.lr=1"])
    _ok([*over, "scale.train.weight_decay=0", "scale.train.start_from_matr=[]"])
    assert "valid keys of scale.eval: pnp_iterations, pnp_reprojection_px" in _error(
        [*over, "+scale.eval.x=1"]
    )


REQUIRED = {  # what the experiment reads by index: every scale x recipe sets it
    "scale.train.lr": "a number > 0",
    "scale.train.lr_decay": "a number in (0, 1]",
    "scale.train.weight_decay": "a number >= 0",
    "scale.train.start_from_matr": "a list, each one of bridge",
    "scale.train.epochs_finetune": "an int >= 0",
    "scale.train.max_continue_pairs": "an int >= 1 or null",
    "scale.train.max_second_stage_pairs": "an int >= 1 or null",
    "scale.eval": "a mapping",
    "scale.eval.pnp_iterations": "an int >= 1",
    "scale.eval.pnp_reprojection_px": "a number > 0",
    "scale.eval.pnp_method": "one of ransac",
    "scale.eval.pnp_refine": "true or false",
    "scale.eval.fine_threshold": "a number in [0, 1]",
    "scale.eval.max_test_pairs": "an int >= 1 or null",
    "tracking.overlay_pairs": "an int >= 0",
    "trainer.deterministic": "true or false or 'warn'",
    "trainer.num_threads": "an int >= 1 or null",
    "source.split_protocol": "one of official, temporal, finetune",
    "source.synthetic": "true or false",
    "source.pairs": "a mapping (pair settings, {} for none)",
    "source.seed": "an int >= 0",
    "source.sequences_per_scene": "an int >= 1",
}


@pytest.mark.parametrize("scale", ["smoke", "cpu", "paper"])
def test_the_keys_the_experiment_indexes_are_required(scale):
    from omegaconf import OmegaConf, open_dict

    composed = compose_cfg(["+experiment=standard", f"scale={scale}"])
    for key, expected in REQUIRED.items():
        cfg = copy.deepcopy(composed)
        parent, _, last = key.rpartition(".")
        node = OmegaConf.select(cfg, parent)
        with open_dict(node):
            del node[last]  # (``~key`` on the command line cannot delete a null value)
        with pytest.raises(UsageError) as info:
            validate(cfg)
        assert str(info.value).startswith(f"{key} is missing: expected {expected}"), info.value


@pytest.mark.parametrize(
    "override, expected",
    [
        ("scale.train.weight_decay=-1e-6", "weight_decay=-1e-06: expected a number >= 0"),
        ("scale.train.weight_decay=abc", "weight_decay='abc': expected a number >= 0"),
        ("scale.train.lr=-1", "scale.train.lr=-1: expected a number > 0"),
        ("scale.eval.pnp_method=ransack", "pnp_method='ransack': expected one of ransac"),
        ("tracking.overlay_pairs=-1", "tracking.overlay_pairs=-1: expected an int >= 0"),
        ("trainer.deterministic=sometimes", "deterministic='sometimes': expected true or false"),
        ("source.scenes=0", "source.scenes=0: expected an int >= 1"),
        ("source.domain=mars", "source.domain='mars': expected one of "),
    ],
)
def test_recipe_and_required_key_rules(override, expected):
    assert expected in _error(["+experiment=standard", "scale=smoke", override])


def test_recipe_is_an_available_recipe():
    from omegaconf import OmegaConf

    for recipe in available("recipe"):
        for scale in ("smoke", "cpu", "paper"):
            _ok(["+experiment=standard", f"scale={scale}", f"recipe={recipe}"])
    cfg = compose_cfg(["+experiment=standard", "scale=smoke"])
    OmegaConf.update(cfg, "recipe", "slow")
    with pytest.raises(UsageError) as info:
        validate(cfg)
    assert str(info.value) == (
        "recipe='slow': expected one of cpu_fast, cpu_real, matr, matr_usac "
        "(chosen with recipe=NAME (conf/recipe/))"
    )
    OmegaConf.update(cfg, "recipe", 3)
    with pytest.raises(UsageError, match=r"^recipe=3: expected one of cpu_fast"):
        validate(cfg)


def test_trainer_deterministic_takes_warn_and_data_pairs_take_nulls():
    _ok(["+experiment=standard", "trainer.deterministic=warn"])
    _ok(["+experiment=standard", "data@source=matr_pkl", "source.root=/d/m"])  # null setting


# ---------------------------------------------------------------------------- data sources


@pytest.mark.parametrize(
    "overrides, expected",
    [
        (["source.format=kitti"], "source.format='kitti': expected one of seven_scenes, tum"),
        (["source.on_bad_frame=ignore"], "source.on_bad_frame='ignore': expected one of skip"),
        (["source.root=3"], "source.root=3: expected a string or null"),
        (
            ["data@source=seven_scenes"],
            "source.root=??? is mandatory and not set: expected a string or null, "
            "e.g. source.root=/data/seven_scenes",
        ),
        (["source=seven_scenes"], "source='seven_scenes': expected a mapping (the source"),
    ],
)
def test_source_rules(overrides, expected):
    assert expected in _error(["+experiment=standard", *overrides])


def test_pair_settings_are_checked_with_the_config():
    """Unknown pair settings and bad temporal fractions are usage errors before anything runs,
    naming the key that set them (a source's, a target's or the scale's)."""
    std, ft = ["+experiment=standard"], ["+experiment=fine_tuning"]
    assert "source.pairs.temporal_train_fraction=1.5: temporal split: train_fraction must" in (
        _error([*std, "+source.pairs.temporal_train_fraction=1.5"])
    )
    assert "scale.data.temporal_test_fraction=0.6: temporal split: train_fraction + " in (
        _error([*std, "+scale.data.temporal_test_fraction=0.6"])
    )
    assert "targets.tum.pairs.temporal_test_fraction='x': expected a number" in (
        _error([*ft, "+targets.tum.pairs.temporal_test_fraction=x"])
    )
    assert "targets.tum.pairs.foo: unknown pair setting" in _error(
        [*ft, "+targets.tum.pairs.foo=1"]
    )
    _ok(
        [
            *std,
            "+source.pairs.temporal_train_fraction=0.6",
            "+source.pairs.temporal_test_fraction=0.4",
        ]
    )


def test_each_target_is_a_data_source():
    over = ["+experiment=fine_tuning"]
    assert "targets.tum.format='x'" in _error([*over, "targets.tum.format=x"])
    assert "targets.scannet.root=??? is mandatory" in _error(
        ["+experiment=zero_shot", "data@targets.scannet=scannet"]
    )
    _ok(["+experiment=zero_shot", "data@targets.scannet=scannet", "targets.scannet.root=/d/s"])
    _ok(["+experiment=standard", "data@source=seven_scenes", "source.root=/data/7scenes"])


# ---------------------------------------------------------------------------- command line


@pytest.mark.parametrize(
    "overrides, multirun, expected",
    [
        (["baseline=foo"], False, "baseline=foo: no option 'foo' in the config group 'baseline'"),
        (["trainer=tpu"], False, "valid choices: cpu, ddp, gpu"),
        (["recipe=slow"], False, "recipe=slow: no option 'slow' in the config group 'recipe'"),
        (["oca.tua=1"], False, "oca.tua: unknown key; did you mean oca.tau?"),
        (["oca.xyz=1"], False, "oca.xyz: unknown key; valid keys of oca: T, tau, gamma"),
        (["oca.T=["], False, "cannot parse the override 'oca.T=['"),
        (["oca.T=1,2"], False, "oca.T=1,2: a sweep needs -m (--multirun)"),
        (["oca.T=1,-1"], True, "oca.T=-1: expected an int >= 0 (sweep job #1 of 2: oca.T=-1)"),
        (["oca.tau=interval(0,1)"], True, "the basic sweeper takes lists"),
    ],
)
def test_command_line_errors_are_usage_errors(overrides, multirun, expected):
    with pytest.raises(UsageError) as info:
        check_command_line(["+experiment=ablation", *overrides], multirun=multirun)
    assert expected in str(info.value) and "\n" not in str(info.value)


@pytest.mark.parametrize(
    "args, key",
    [
        (["+experiment=ablation", "oca.tau=abc"], "oca.tau='abc'"),
        (["+experiment=ablation", "+oca.tua=0.2"], "oca.tua"),
        (["+experiment=ablation", "oca.gamma=0"], "oca.gamma=0"),
        (["+experiment=ablation", "baseline=foo"], "baseline=foo"),
        (["+experiment=ablation", "recipe=slow"], "recipe=slow"),
        (["+experiment=ablation", "-m", "oca.T=1,-1"], "oca.T=-1"),
        (["+experiment=ablation_omega", "oca.omega=2"], "oca.omega=2"),
        (
            ["+experiment=ablation", "+source.pairs.temporal_test_fraction=0.9"],
            "source.pairs.temporal_test_fraction=0.9",
        ),
    ],
)
def test_cli_usage_error_is_one_line_exit_2_and_nothing_is_made(args, key, tmp_path):
    out = tmp_path / "out"
    r = cli_inproc(args, out)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: {key}"), r.stderr
    assert "Traceback" not in r.stderr
    # nothing generated, trained, logged or even a run dir: the outputs folder never appears
    assert not (out / "data").exists() and not (out / "cache" / "stages").exists()
    assert not out.exists() or not any(out.iterdir())
