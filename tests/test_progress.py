"""Progress lines where the progress bar is off, and stage times split into the data part and
the fit (issue 27, item 9)."""

import logging
import re
import time

import lightning as L
import pytest
import torch
from e2e_utils import FAST, compose_cfg, runs_of

from oca_bench.config.schema import UsageError, validate
from oca_bench.run.callbacks import ProgressLog, duration
from oca_bench.run.experiment import Experiment, run_experiment
from oca_bench.run.stage_cache import StageCache

LOGGER = "oca_bench.run.callbacks"
LINE = re.compile(
    r"stage toy: epoch (\d+)/2( done)?, step (\d+)/8, loss (\d+\.\d+)( \(epoch mean\))?, "
    r"(\d+\.\d+) steps/s, ETA (\d+ s|\d+ min \d+ s)$"
)


class Tiny(L.LightningModule):
    def __init__(self):
        super().__init__()
        self.w = torch.nn.Parameter(torch.ones(1))

    def training_step(self, batch, batch_idx):
        return ((self.w * batch) ** 2).mean()

    def configure_optimizers(self):
        return torch.optim.SGD(self.parameters(), lr=1e-3)


def fit(progress: ProgressLog, bar: bool = False) -> None:
    trainer = L.Trainer(
        accelerator="cpu",
        max_epochs=2,
        logger=False,
        enable_checkpointing=False,
        enable_model_summary=False,
        enable_progress_bar=bar,
        callbacks=[progress],
    )
    trainer.fit(Tiny(), torch.utils.data.DataLoader(torch.ones(4, 1), batch_size=1))


def lines(caplog) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.name == LOGGER]


def test_a_line_every_n_steps_and_at_each_epoch_end(caplog):
    caplog.set_level(logging.INFO, logger=LOGGER)
    fit(ProgressLog("toy", every_n_steps=1))
    got = lines(caplog)
    assert len(got) == 8 + 2, got  # 2 epochs x 4 steps, 2 epoch ends
    parsed = [LINE.match(line) for line in got]
    assert all(parsed), got
    steps = [int(m[3]) for m in parsed if not m[2]]
    assert steps == list(range(1, 9))
    ends = [(m[1], m[3]) for m in parsed if m[2]]
    assert ends == [("1", "4"), ("2", "8")]
    assert all(float(m[4]) == pytest.approx(1.0, rel=0.1) for m in parsed)  # loss of w=~1
    assert got[-1].endswith("ETA 0 s")  # nothing left at the end


def test_every_n_steps_spaces_the_lines(caplog):
    caplog.set_level(logging.INFO, logger=LOGGER)
    fit(ProgressLog("toy", every_n_steps=3))
    steps = [int(m[3]) for m in map(LINE.match, lines(caplog)) if not m[2]]
    assert steps == [3, 6]


def test_every_s_logs_by_time_and_none_at_epoch_ends_only(caplog):
    caplog.set_level(logging.INFO, logger=LOGGER)
    ticks = iter(range(10**6))  # a clock that advances 1 s per reading
    fit(ProgressLog("toy", every_s=2.5, clock=lambda: float(next(ticks))))
    by_time = [line for line in lines(caplog) if " done," not in line]
    assert 2 <= len(by_time) < 8, by_time
    assert all(LINE.match(line) for line in by_time)
    assert not by_time[0].endswith("ETA 0 s")  # steps of ~1 s, several left
    caplog.clear()
    fit(ProgressLog("toy"))
    assert [" done," in line for line in lines(caplog)] == [True, True]


def test_no_lines_where_the_bar_is_on(caplog):
    caplog.set_level(logging.INFO, logger=LOGGER)
    fit(ProgressLog("toy", every_n_steps=1), bar=True)
    assert lines(caplog) == []


def test_duration():
    assert [duration(s) for s in (0.4, 42, 308, 7380)] == [
        "0 s",
        "42 s",
        "5 min 08 s",
        "2 h 03 min",
    ]
    assert duration(float("inf")) == "?"


ARGS = ["+experiment=zero_shot", "experiment.baselines=[matr]", *FAST]


def test_progress_keys_change_no_stage_key_and_are_checked(tmp_path):
    def key(*extra):
        exp = Experiment(compose_cfg([*ARGS, f"paths.outputs={tmp_path}", *extra]))
        return exp.plan.chain(exp.cells[0]).key

    assert key() == key("tracking.progress_every_n_steps=1", "tracking.progress_every_s=0.5")
    cfg = compose_cfg([*ARGS, f"paths.outputs={tmp_path}", "tracking.progress_every_n_steps=0"])
    with pytest.raises(UsageError, match="tracking.progress_every_n_steps"):
        validate(cfg)


def test_stage_logs_progress_and_times_its_data_apart(tmp_path, monkeypatch, caplog):
    from oca_bench.data import collate

    real = collate.calibrate_neighbors

    def slow(*a, **kw):  # a slow data part of the stage (the experiment's pair check before
        time.sleep(1.0)  # any training builds the pairs themselves)
        return real(*a, **kw)

    monkeypatch.setattr(collate, "calibrate_neighbors", slow)
    caplog.set_level(logging.INFO, logger="oca_bench")
    cfg = compose_cfg([*ARGS, f"paths.outputs={tmp_path}", "tracking.progress_every_n_steps=1"])
    summary = run_experiment(cfg)
    assert all(r["status"] == "finished" for r in summary["cells"].values())
    msgs = [r.getMessage() for r in caplog.records]
    progress = [m for m in msgs if m.startswith("stage matr/pretrain: epoch ")]
    steps = re.compile(r"epoch 1/1, step (\d+)/(\d+), loss \d+\.\d+, \d+\.\d+ steps/s, ETA ")
    found = [steps.search(m) for m in progress if " done," not in m]
    assert found and all(found), progress
    total = int(found[0][2])
    assert [int(m[1]) for m in found] == list(range(1, total + 1))
    assert sum(" done," in m for m in progress) == 1

    client, runs = runs_of(tmp_path, "zero_shot", "train")
    (run,) = [r for r in runs if r.data.tags["oca_bench.stage"] == "matr/pretrain"]
    key = run.data.tags["oca_bench.stage_key"]
    meta = StageCache(tmp_path / "cache" / "stages").meta(key)
    wall = (run.info.end_time - run.info.start_time) / 1000
    assert meta["data_time_s"] >= 0.9 and meta["train_time_s"] >= 0
    assert meta["train_time_s"] < wall - 0.9  # the slow data part is not in the fit's time
    metrics = client.get_run(run.info.run_id).data.metrics
    assert metrics["train/data_time_s"] == pytest.approx(meta["data_time_s"])
    assert metrics["train/stage_time_s"] == pytest.approx(meta["train_time_s"])
    for other in runs:  # every train run has both times
        m = client.get_run(other.info.run_id).data.metrics
        assert m["train/data_time_s"] >= 0 and m["train/stage_time_s"] > 0
    line = f"stage matr/pretrain ({key}) trained in {meta['train_time_s']:.1f} s (data "
    assert any(m.startswith(line) for m in msgs), msgs
