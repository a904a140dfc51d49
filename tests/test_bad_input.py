"""Bad input and faults of the command line (issue 23): an outputs folder that is the filesystem
root, out-of-range data settings and seeds, a data root that is not there, a corrupt MLflow
store (main command and tables CLI) are one-line usage errors (exit 2) before anything is made;
SIGTERM / Ctrl-C are one line (exit 1) with the runs ended KILLED; the temporary files and
folders of killed runs are swept by a later run, never those of a live process."""

import logging
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest
from e2e_utils import ENV, FAST, blank_store, compose_cfg, default_signals, runs_of

from oca_bench import REPO_ROOT
from oca_bench.config.preflight import check_command_line
from oca_bench.config.schema import UsageError, validate
from oca_bench.report import cli as tables_cli
from oca_bench.tracking.sqlite import store_problem
from oca_bench.util.atomic import atomic_open, sweep_stale_temps, temp_owner

STD = ["+experiment=standard", "scale=smoke", "experiment.baselines=[matr]"]


def usage_error(overrides: list[str]) -> str:
    """The one-line message of the command line's preflight for ``overrides``."""
    with pytest.raises(UsageError) as info:
        check_command_line([*STD, *overrides])
    msg = str(info.value)
    assert "\n" not in msg
    return msg


def run_cli(
    args: list[str], cwd: Path, timeout: float = 60
) -> tuple[subprocess.CompletedProcess, float]:
    t0 = time.time()
    r = subprocess.run(
        [sys.executable, "-m", "oca_bench", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**ENV, "PYTHONPATH": str(REPO_ROOT)},
        cwd=cwd,
    )
    return r, time.time() - t0


# ---------------------------------------------------------------------------- paths.outputs


@pytest.mark.parametrize("value", ["", "' '", "'\t'", "/", "//", "/tmp/.."])
def test_outputs_that_are_empty_or_the_root_are_usage_errors(value):
    msg = usage_error([f"paths.outputs={value}"])
    assert msg.startswith("paths.outputs=") and ("empty path" in msg or "filesystem root" in msg)


def test_an_empty_cache_or_data_folder_is_a_usage_error_too(tmp_path):
    assert usage_error([f"paths.outputs={tmp_path}", "paths.cache="]).startswith("paths.cache=''")
    assert usage_error([f"paths.outputs={tmp_path}", "paths.data=/"]).startswith("paths.data='/'")
    assert check_command_line([*STD, f"paths.outputs={tmp_path}/o"]) == 1


# ---------------------------------------------------------------------------- data values


@pytest.mark.parametrize(
    "override, expected",
    [
        ("seed=-1", "seed=-1: expected an int >= 0"),
        ("scale.data.fragment_frames=0", "scale.data.fragment_frames=0: expected an int >= 1"),
        ("scale.data.image_hw=[0,0]", "scale.data.image_hw[0]=0: expected an int >= 1"),
        ("scale.data.image_hw=[48]", "scale.data.image_hw=[48]: expected a list of 2 items"),
        ("scale.data.overlap_threshold=2", "scale.data.overlap_threshold=2: expected a number in"),
        ("+source.pairs.overlap_threshold=2", "source.pairs.overlap_threshold=2: expected a numb"),
        ("+source.pairs.overlap_threshold=null", "source.pairs.overlap_threshold=null: only sou"),
        ("+scale.data.max_depth_m=-1", "scale.data.max_depth_m=-1: expected a number > 0"),
        ("+source.pairs.max_depth_m=0", "source.pairs.max_depth_m=0: expected a number > 0"),
        # the same kinds of keys: sizes, radii, fractions, thresholds of every data config
        ("scale.data.max_points=0", "scale.data.max_points=0: expected an int >= 1"),
        ("scale.data.fragment_voxel_m=0", "scale.data.fragment_voxel_m=0: expected a number > 0"),
        ("scale.data.image_stride=0", "scale.data.image_stride=0: expected an int >= 1"),
        ("scale.data.max_image_offset=-1", "scale.data.max_image_offset=-1: expected an int >= 0"),
        ("scale.data.max_pairs_per_fragment=0", "scale.data.max_pairs_per_fragment=0: expected"),
        ("scale.data.corr_radius_3d_m=-0.1", "scale.data.corr_radius_3d_m=-0.1: expected a numb"),
        ("scale.data.corr_radius_2d_px=0", "scale.data.corr_radius_2d_px=0: expected a number"),
        ("+scale.data.val_fraction=1", "scale.data.val_fraction=1: expected a number in [0, 1)"),
        ("+scale.data.overlap_radius_m=0", "scale.data.overlap_radius_m=0: expected a number > 0"),
        ("+scale.data.min_fragment_points=0", "scale.data.min_fragment_points=0: expected an in"),
        ("+scale.data.finetune_ratio=0", "scale.data.finetune_ratio=0: expected an int >= 1"),
        ("+scale.data.fragment_stride=0", "scale.data.fragment_stride=0: expected an int >= 1"),
        ("scale.data.synthetic_frames=0", "scale.data.synthetic_frames=0: expected an int >= 1"),
        ("scale.data.num_stages=0", "scale.data.num_stages=0: expected an int >= 1"),
        ("scale.data.base_voxel_m=0", "scale.data.base_voxel_m=0: expected a number > 0"),
        ("scale.data.radius_factor=-1", "scale.data.radius_factor=-1: expected a number > 0"),
        ("+source.pairs.image_hw=[-1,4]", "source.pairs.image_hw[0]=-1: expected an int >= 1"),
    ],
)
def test_out_of_range_data_settings_and_seeds_are_usage_errors(override, expected):
    assert usage_error([override]).startswith(expected)


def test_a_target_data_config_is_checked_the_same():
    ft = ["+experiment=fine_tuning", "scale=smoke"]
    with pytest.raises(UsageError, match=r"^targets\.tum\.pairs\.max_depth_m=-1: expected a"):
        check_command_line([*ft, "+targets.tum.pairs.max_depth_m=-1"])
    with pytest.raises(UsageError, match=r"^targets\.tum\.pairs\.fragment_frames=0: expected"):
        check_command_line([*ft, "+targets.tum.pairs.fragment_frames=0"])


def test_the_edges_of_the_data_ranges_are_valid():
    check_command_line(
        [
            *STD,
            "seed=0",
            "scale.data.overlap_threshold=0",
            "scale.data.max_image_offset=0",
            "+scale.data.val_fraction=0",
            "+source.pairs.overlap_threshold=1",
            "+source.pairs.max_points=null",
            "+source.pairs.image_hw=[1,1]",
        ]
    )


def test_the_data_schemas_cover_every_data_setting():
    """Every argument of build_pair_datasets a config may set has a typed, ranged field, null
    allowed exactly where the data layer takes None; scale.data's other keys are there too."""
    import inspect
    import typing

    from oca_bench.config.schema import DataLayerModel, PairSettingsModel
    from oca_bench.data.build import DATA_LAYER_KEYS, PAIR_SETTINGS, build_pair_datasets

    pairs = set(PairSettingsModel.model_fields)
    assert pairs == set(PAIR_SETTINGS)
    layer = set(DataLayerModel.model_fields)
    assert layer == set(PAIR_SETTINGS) | set(DATA_LAYER_KEYS)
    signature = inspect.signature(build_pair_datasets).parameters
    for name in PAIR_SETTINGS:
        code = str(signature[name].annotation)
        ann = PairSettingsModel.model_fields[name].annotation
        nullable = type(None) in typing.get_args(ann)
        # overlap_threshold: null is 2D3D-MATR's pairs unfiltered (matr_pkl only, checked)
        assert nullable == ("None" in code or name == "overlap_threshold"), (name, code)


# ---------------------------------------------------------------------------- data roots


def test_a_data_root_that_is_not_there_is_a_usage_error_only_on_disk(tmp_path):
    over = ["data@source=seven_scenes", f"source.root={tmp_path / 'nope'}"]
    assert usage_error(over).startswith(f"source.root='{tmp_path / 'nope'}': no such folder")
    (tmp_path / "file").write_text("x")
    assert "not a folder" in usage_error(
        ["data@source=seven_scenes", f"source.root={tmp_path}/file"]
    )
    # the config alone is valid: it can be checked on a machine without the data
    validate(compose_cfg([*STD, *over]))
    with pytest.raises(UsageError, match=r"^source\.root=.*: no such folder"):
        validate(compose_cfg([*STD, *over]), on_disk=True)
    (tmp_path / "nope").mkdir()
    validate(compose_cfg([*STD, *over]), on_disk=True)
    target = ["+experiment=zero_shot", "scale=smoke", "data@targets.scannet=scannet"]
    with pytest.raises(UsageError, match=r"^targets\.scannet\.root='.*/gone': no such folder"):
        check_command_line([*target, f"targets.scannet.root={tmp_path}/gone"])


@pytest.mark.parametrize(
    "args, key",
    [
        (["data@source=seven_scenes", "source.root=NOPE"], "source.root="),
        (["seed=-1"], "seed=-1"),
        (["scale.data.image_hw=[0,0]"], "scale.data.image_hw[0]=0"),
        (["+scale.data.max_depth_m=-1"], "scale.data.max_depth_m=-1"),
    ],
)
def test_cli_bad_value_is_exit_2_within_5_s_and_nothing_is_made(args, key, tmp_path):
    out = tmp_path / "out"
    args = [a.replace("NOPE", str(tmp_path / "nope")) for a in args]
    r, took = run_cli([*STD, *FAST, f"paths.outputs={out}", *args], cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: {key}"), r.stderr
    assert took <= 5.0, f"{took:.1f} s"
    assert not out.exists()  # no store, no run dir, no parent run


# ---------------------------------------------------------------------------- corrupt store


def _garbage_store(out: Path) -> Path:
    out.mkdir(parents=True)
    db = out / "mlflow.db"
    db.write_bytes(b"this is no database\n" * 300)
    return db


def _truncated_store(out: Path) -> Path:
    out.mkdir(parents=True)
    db = out / "mlflow.db"
    con = sqlite3.connect(db)
    for i in range(60):  # a schema of several pages, cut to the first
        con.execute(f"CREATE TABLE t{i} (a INTEGER, b TEXT, c TEXT, d TEXT, e TEXT, f TEXT)")
    con.commit()
    con.close()
    with open(db, "r+b") as f:
        f.truncate(4096)
    return db


@pytest.mark.parametrize("make", [_garbage_store, _truncated_store])
def test_a_corrupt_store_is_one_line_in_the_main_command(tmp_path, make):
    out = tmp_path / "out"
    db = make(out)
    before = db.read_bytes()
    r, _ = run_cli([*STD, *FAST, f"paths.outputs={out}"], cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: tracking.uri="), r.stderr
    assert f"{db} is not a readable MLflow store" in lines[0]
    assert db.read_bytes() == before and sorted(p.name for p in out.iterdir()) == ["mlflow.db"]


@pytest.mark.parametrize("make", [_garbage_store, _truncated_store])
def test_a_corrupt_store_is_one_line_in_the_tables_cli(tmp_path, make, capsys, monkeypatch):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    out = tmp_path / "out"
    db = make(out)
    code = tables_cli.main(["--experiment", "standard", "--outputs", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert err[0].startswith(f"error: {db} is not a readable MLflow store (SQLite: ")


def test_a_locked_or_absent_store_is_not_called_corrupt(tmp_path):
    assert store_problem(tmp_path / "absent.db") is None
    db = tmp_path / "ok.db"
    con = sqlite3.connect(db, isolation_level=None)
    con.execute("CREATE TABLE t (a)")
    con.execute("BEGIN EXCLUSIVE")  # another writer holds it
    try:
        assert store_problem(db, timeout=0.2) is None  # busy, not corrupt
    finally:
        con.execute("ROLLBACK")
        con.close()
    assert store_problem(db) is None


# ---------------------------------------------------------------------------- signals


def _start(out: Path, cwd: Path) -> subprocess.Popen:
    blank_store(out)  # MLflow's migration of a new store: 3-6 s the signal tests need not wait
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "oca_bench",
            *STD,
            *FAST,
            "experiment.variants=[base]",
            f"paths.outputs={out}",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        env={**ENV, "PYTHONPATH": str(REPO_ROOT)},
        cwd=cwd,
        preexec_fn=default_signals,
    )


def _wait_for(p: subprocess.Popen, ready, timeout: float = 120) -> None:
    deadline = time.time() + timeout
    while time.time() < deadline and p.poll() is None and not ready():
        time.sleep(0.05)
    assert p.poll() is None, "the command ended before it could be stopped"


def _stop(p: subprocess.Popen, sig: int) -> str:
    """Sends ``sig`` to ``p`` while it is frozen (SIGSTOP ... SIGCONT), so that the signal
    lands where ``_wait_for`` saw it, however busy the machine."""
    try:
        p.send_signal(signal.SIGSTOP)
        p.send_signal(sig)
        p.send_signal(signal.SIGCONT)
        _, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
    return err


def _interrupt_line(err: str, name: str) -> None:
    """``err`` holds the one interrupt line and no traceback."""
    assert "Traceback" not in err, err
    lines = [s for s in err.splitlines() if "interrupted" in s]
    assert lines == [
        f"interrupted ({name}): the runs in progress are marked KILLED; rerun the same command "
        "to resume"
    ], err


def test_sigterm_in_the_run_is_one_line_exit_1_and_the_runs_end_killed(tmp_path):
    """Stopped while it generates its data (its parent run open)."""
    out = tmp_path / "out"
    p = _start(out, tmp_path)
    _wait_for(p, lambda: any((out / "data").glob(".*.tmp-*")))
    err = _stop(p, signal.SIGTERM)
    assert p.returncode == 1, err
    _interrupt_line(err, "SIGTERM")
    _, runs = runs_of(out, "standard")
    status = {r.data.tags.get("oca_bench.kind"): r.info.status for r in runs}
    assert status["table"] == "KILLED" and "RUNNING" not in status.values(), status


def test_ctrl_c_is_one_line_exit_1(tmp_path):
    """Ctrl-C (SIGINT) as soon as Hydra made its run dir: no traceback either."""
    out = tmp_path / "out"
    p = _start(out, tmp_path)
    _wait_for(p, lambda: (out / "runs").exists())
    err = _stop(p, signal.SIGINT)
    assert p.returncode == 1, err
    _interrupt_line(err, "SIGINT")


# ---------------------------------------------------------------------------- stale temps


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


OLD = 2 * 3600  # s: older than the sweep's age limit (30 min)


def _file(path: Path, age: float | None = OLD) -> Path:
    """A file at ``path``, last written ``age`` seconds ago (None: now)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(b"half-written")
    if age is not None:
        os.utime(path, (time.time() - age,) * 2)
    return path


def _folder(path: Path, age: float | None = OLD) -> Path:
    """A folder with a file inside, all last written ``age`` seconds ago."""
    _file(path / "fragments" / "0.npy", age)
    if age is not None:
        for p in (path / "fragments", path):
            os.utime(p, (time.time() - age,) * 2)
    return path


def test_atomic_temps_carry_their_owner(tmp_path):
    with atomic_open(tmp_path / "a.json") as f:
        f.write("{}")
        (tmp,) = [p for p in tmp_path.iterdir() if p.name != "a.json"]
    assert temp_owner(tmp.name) == os.getpid() and tmp.name.startswith(".a.json.")
    assert [p.name for p in tmp_path.iterdir()] == ["a.json"]


def test_a_later_run_sweeps_the_temps_of_killed_runs_only(tmp_path, caplog):
    from oca_bench.__main__ import _sweep_temps

    out = tmp_path / "out"
    cache, data, stage = out / "cache", out / "data", out / "cache" / "stages" / "k1"
    dead, live = _dead_pid(), os.getppid()
    gone = [
        _file(stage / f".model.pt.x1y2.tmp-{dead}"),  # atomic_open's, of a SIGKILLed run
        _file(stage / ".meta.json.abcd.tmp"),  # an older atomic_open's: no pid, old
        _folder(cache / "pairs" / f".tmp-pairs-seven_scenes-0123456789abcdef-{dead}"),
        _folder(data / f".seven_scenes_like-seven_scenes-smoke.tmp-{dead}"),
    ]
    quarantined = _folder(cache / "stages" / "quarantine" / f"k0-20250101T000000-{dead}")
    kept = [
        _file(stage / f".model.pt.zz.tmp-{live}"),  # a live process's: never
        _file(stage / f".result.json.qq.tmp-{dead}", age=None),  # dead owner, written just now
        _folder(data / f".x.tmp-{dead}", age=None),  # ... a folder still being written
        _file(stage / "model.pt"),  # not a temp
        _file(cache / "stages" / "k1.lock"),
        _file(quarantined / f".model.pt.a.tmp-{dead}"),  # kept for inspection with its folder
    ]
    cfg = compose_cfg([*STD, f"paths.outputs={out}"])
    with caplog.at_level(logging.INFO, logger="oca_bench"):
        _sweep_temps(cfg)
    assert [p for p in gone if p.exists()] == []
    assert [p for p in kept if not p.exists()] == []
    assert any("removed 4 stale temporary" in r.getMessage() for r in caplog.records)
    assert sweep_stale_temps([cache, data]) == 0  # nothing more to remove


@pytest.mark.parametrize("value", ["maybe", "2", "[]"])
def test_cache_code_identity_takes_true_or_false(value):
    assert usage_error([f"cache.code_identity={value}"]).startswith("cache.code_identity=")
