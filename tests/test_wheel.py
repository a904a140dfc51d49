"""A plain (non-editable) install runs: the configs and the paper's tables ship in the wheel."""

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

from oca_bench import REPO_ROOT


def _source_copy(dest: Path) -> Path:
    """The checkout's sources without build outputs (a stale build/ would enter the wheel)."""
    skip = shutil.ignore_patterns(
        ".git", ".venv", "build", "outputs", "*.egg-info", "__pycache__", "*.so", ".*cache"
    )
    shutil.copytree(REPO_ROOT, dest, ignore=skip, symlinks=True)
    return dest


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
    assert "oca_bench/conf/config.yaml" in names
    assert "oca_bench/conf/experiment/zero_shot.yaml" in names
    assert "oca_bench/experiments/zero_shot.yaml" in names
    assert "oca_bench/conf/recipe/cpu_fast.yaml" in names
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
