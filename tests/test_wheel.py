"""A plain (non-editable) install runs: the configs and the paper's tables ship in the wheel.

The wheel itself (build with the compiled kernel, install, a run from another folder: about
50 s) is ``slow`` (``make test-full``); by default the same two claims are checked below it:
the package-data globs that decide what the wheel ships take every config and paper table, and
a run outside a checkout writes under the working directory (in this process)."""

import fnmatch
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
import tomllib
from e2e_utils import cli_inproc

import oca_bench
from oca_bench import PACKAGE_DIR, REPO_ROOT

# what the slow test reads in the built wheel
SHIPPED = [
    "conf/config.yaml",
    "conf/experiment/zero_shot.yaml",
    "experiments/zero_shot.yaml",
    "conf/recipe/cpu_fast.yaml",
]


def _package_data() -> list[str]:
    """The ``[tool.setuptools.package-data]`` globs of the ``oca_bench`` package."""
    meta = tomllib.loads((REPO_ROOT / "pyproject.toml").read_text())
    return meta["tool"]["setuptools"]["package-data"]["oca_bench"]


def _ships(rel: str, globs: list[str]) -> bool:
    """setuptools' reading of a package-data glob: ``*`` never crosses a ``/``."""
    parts = rel.split("/")
    return any(
        len(g.split("/")) == len(parts)
        and all(fnmatch.fnmatchcase(p, q) for p, q in zip(parts, g.split("/")))
        for g in globs
    )


def test_the_package_data_globs_ship_every_config_and_paper_table():
    globs = _package_data()
    files = [
        p.relative_to(PACKAGE_DIR).as_posix()
        for top in ("conf", "experiments")
        for p in (PACKAGE_DIR / top).rglob("*.yaml")
    ]
    assert len(files) > 50 and set(SHIPPED) <= set(files)
    assert [f for f in files if not _ships(f, globs)] == []
    assert not _ships("conf/a/b/c.yaml", globs)  # the reading is strict: deeper is not shipped
    meta = tomllib.loads((REPO_ROOT / "pyproject.toml").read_text())
    include = meta["tool"]["setuptools"]["packages"]["find"]["include"]
    assert not any(fnmatch.fnmatchcase("tests", g) for g in include)  # no tests in the wheel


def test_outside_a_checkout_a_run_writes_under_the_working_directory(tmp_path, monkeypatch):
    """As the installed wheel (no checkout around the package, no OCA_BENCH_ROOT), in this
    process: the outputs land under the working directory."""
    monkeypatch.setattr(oca_bench, "IN_CHECKOUT", False)
    monkeypatch.delenv("OCA_BENCH_ROOT", raising=False)
    work = tmp_path / "elsewhere"
    work.mkdir()
    args = ["+experiment=zero_shot", "experiment.baselines=[matr]", "experiment.variants=[oca]"]
    run = cli_inproc(args, None, workdir=work)
    assert run.returncode == 0, run.stderr[-3000:]
    assert (work / "outputs" / "mlflow.db").is_file()
    assert list((work / "outputs" / "cache" / "stages").glob("*/model.pt"))  # its stages too
    assert any(x.startswith("Matr+OCA ") for x in run.stdout.splitlines())  # its console row


def _source_copy(dest: Path) -> Path:
    """The checkout's sources without build outputs (a stale build/ would enter the wheel)."""
    skip = shutil.ignore_patterns(
        ".git", ".venv", "build", "outputs", "*.egg-info", "__pycache__", "*.so", ".*cache"
    )
    shutil.copytree(REPO_ROOT, dest, ignore=skip, symlinks=True)
    return dest


@pytest.mark.slow  # about 50 s; by default: the two tests above
def test_wheel_runs_from_another_directory(tmp_path):
    wheels = tmp_path / "wheels"
    source = _source_copy(tmp_path / "src")
    build = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation",
         str(source), "-w", str(wheels)],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert build.returncode == 0, build.stderr[-2000:]
    (wheel,) = wheels.glob("oca_bench-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    assert {f"oca_bench/{f}" for f in SHIPPED} <= names
    assert not any(n.startswith("tests/") for n in names)

    target = tmp_path / "site"
    install = subprocess.run(
        [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(target),
         str(wheel)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert install.returncode == 0, install.stderr[-2000:]

    work = tmp_path / "elsewhere"
    work.mkdir()
    env = {**os.environ, "PYTHONPATH": str(target), "OMP_NUM_THREADS": "1"}
    env.pop("OCA_BENCH_ROOT", None)
    # one cell (Matr+OCA: pretrain + continue, one evaluation) is enough to run every layer
    probe = subprocess.run(
        [sys.executable, "-c", "import oca_bench; print(oca_bench.__file__)"],
        capture_output=True, text=True, cwd=work, env=env, timeout=120,
    )  # fmt: skip
    assert Path(probe.stdout.strip()).is_relative_to(target), probe.stdout + probe.stderr
    run = subprocess.run(
        [sys.executable, "-m", "oca_bench", "+experiment=zero_shot", "scale=smoke",
         "experiment.baselines=[matr]", "experiment.variants=[oca]"],
        capture_output=True, text=True, cwd=work, env=env, timeout=600,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr[-3000:]
    # outputs land under the working directory, not inside site-packages
    assert (work / "outputs" / "mlflow.db").is_file()
    assert not (target / "outputs").exists()
    assert any(x.startswith("Matr+OCA ") for x in run.stdout.splitlines())  # its console row
