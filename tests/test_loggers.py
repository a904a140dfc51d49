"""logger=... (conf/logger/, lightning-hydra-template's convention): Lightning loggers beside the
MLflow logger every train run has; they change no number, no stage or evaluation key, and no
run name (issue 29 item 7.1)."""

import importlib.util
from pathlib import Path

import pytest
from e2e_utils import cli_inproc, compose_cfg, runs_of

from oca_bench.config.preflight import check_command_line
from oca_bench.config.schema import UsageError, validate
from oca_bench.run.stages import extra_loggers
from oca_bench.tracking.names import parent_run_name

SMOKE = ["experiment=ablation", "variant=base", "trainer.log_every_n_steps=1"]


def _no_tensorboard(monkeypatch):
    real = importlib.util.find_spec

    def find_spec(name, *args, **kwargs):
        if name.split(".")[0] in ("tensorboard", "tensorboardX"):
            return None
        return real(name, *args, **kwargs)

    monkeypatch.setattr(importlib.util, "find_spec", find_spec)


def test_logger_options_compose_and_validate(tmp_path):
    """mlflow (the default) adds nothing; csv one entry; many_loggers csv and tensorboard."""
    out = f"paths.outputs={tmp_path}"
    assert compose_cfg(["+experiment=ablation", out]).get("logger") in (None, {})
    cfg = compose_cfg(["+experiment=ablation", out, "logger=csv"])
    assert cfg.logger.csv.save_dir == f"{tmp_path}/logs/csv"
    validate(cfg)
    many = compose_cfg(["+experiment=ablation", out, "logger=many_loggers"])
    assert set(many.logger) == {"csv", "tensorboard"}


def test_tensorboard_without_its_package_is_one_line_naming_the_option(monkeypatch):
    _no_tensorboard(monkeypatch)
    for option in ("tensorboard", "many_loggers"):
        with pytest.raises(UsageError) as e:
            check_command_line(["experiment=ablation", f"logger={option}"])
        msg = str(e.value)
        assert "\n" not in msg and "logger=tensorboard" in msg and "[tensorboard]" in msg, msg
    check_command_line(["experiment=ablation", "logger=csv"])  # csv needs nothing more


def test_a_logger_target_that_is_not_a_lightning_logger_is_a_usage_error():
    with pytest.raises(UsageError, match=r"logger.csv._target_='nope.Logger': cannot be import"):
        check_command_line(["experiment=ablation", "logger=csv", "logger.csv._target_=nope.Logger"])
    with pytest.raises(UsageError, match="not a Lightning logger class"):
        check_command_line(
            ["experiment=ablation", "logger=csv", "logger.csv._target_=pathlib.Path"]
        )
    with pytest.raises(UsageError, match="logs to its MLflow run already"):
        target = "lightning.pytorch.loggers.MLFlowLogger"
        check_command_line(["experiment=ablation", "logger=csv", f"logger.csv._target_={target}"])
    with pytest.raises(UsageError, match="logger.csv.save_dir"):
        check_command_line(["experiment=ablation", "logger=csv", "logger.csv.save_dir=/"])


def test_extra_loggers_sit_in_stage_and_run_folders(tmp_path):
    entries = {
        "csv": {"_target_": "lightning.pytorch.loggers.CSVLogger", "save_dir": str(tmp_path)},
        "own": {
            "_target_": "lightning.pytorch.loggers.CSVLogger",
            "save_dir": str(tmp_path),
            "name": "mine",
        },
    }
    made = extra_loggers(entries, "matr+oca/continue", "run123")
    assert Path(made["csv"].log_dir) == tmp_path / "matr+oca-continue" / "run123"
    assert Path(made["own"].log_dir) == tmp_path / "mine" / "run123"  # the entry's own name wins
    assert extra_loggers({}, "x", "y") == {} and extra_loggers(None, "x", "y") == {}


def test_tensorboard_logger_writes_its_events(tmp_path):
    pytest.importorskip("tensorboard")
    entry = {"_target_": "lightning.pytorch.loggers.TensorBoardLogger", "save_dir": str(tmp_path)}
    tb = extra_loggers({"tensorboard": entry}, "matr/pretrain", "r1")["tensorboard"]
    tb.log_metrics({"train/loss": 1.5}, step=0)
    tb.finalize("success")
    assert list((tmp_path / "matr-pretrain" / "r1").glob("events.out.tfevents.*"))


def test_logger_overrides_stay_out_of_run_names():
    name = parent_run_name(
        "ablation", "smoke", [0], [("logger", "csv"), ("logger.csv.save_dir", "/x"), ("oca.T", "2")]
    )
    assert "csv" not in name and "logger" not in name and "T=2" in name


def test_csv_logger_writes_the_training_loss_and_changes_no_key(tmp_path):
    """A smoke run with logger=csv writes metrics.csv with the training loss beside MLflow; the
    same command without it then reuses every stage and evaluation (the logger is in no key)
    and names its parent the same."""
    r = cli_inproc([*SMOKE, "logger=csv"], tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    client, runs = runs_of(tmp_path, "ablation", "train")
    assert len(runs) == 1
    run = runs[0]
    folder = Path(run.data.tags["oca_bench.logger.csv"])
    assert folder == tmp_path / "logs" / "csv" / "matr-pretrain" / run.info.run_id
    lines = (folder / "metrics.csv").read_text().splitlines()
    header = lines[0].split(",")
    loss = header.index("train/loss_step")
    values = [float(row.split(",")[loss]) for row in lines[1:] if row.split(",")[loss]]
    history = [m.value for m in client.get_metric_history(run.info.run_id, "train/loss_step")]
    assert values and values == pytest.approx(history)  # the same losses MLflow has
    r2 = cli_inproc(SMOKE, tmp_path)
    assert r2.returncode == 0, r2.stderr[-3000:]
    assert "0 stages trained, 1 reused; 0 evaluations computed, 1 reused" in r2.stdout
    _, parents = runs_of(tmp_path, "ablation", "table")
    assert len({p.info.run_name for p in parents}) == 1 and len(parents) == 2
    assert "csv" not in parents[0].info.run_name
