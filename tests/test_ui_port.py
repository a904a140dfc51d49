"""The dashboard's port: OCA_BENCH_UI_PORT moves the printed links and `make ui` together."""

import os
import subprocess
import sys

from oca_bench import REPO_ROOT

CODE = "from oca_bench.tracking import console; print(console.run_url('1', 'abc'))"


def _url(env_port):
    env = {k: v for k, v in os.environ.items() if k != "OCA_BENCH_UI_PORT"}
    if env_port:
        env["OCA_BENCH_UI_PORT"] = env_port
    out = subprocess.run([sys.executable, "-c", CODE], capture_output=True, text=True, env=env)
    assert out.returncode == 0, out.stderr
    return out.stdout.strip()


def test_links_follow_the_port_and_default_to_5000():
    assert _url(None).startswith("http://127.0.0.1:5000/#/experiments/1/runs/abc")
    assert _url("5123").startswith("http://127.0.0.1:5123/#/experiments/1/runs/abc")


def test_make_ui_serves_on_the_same_port():
    def ui(env_port):
        env = {k: v for k, v in os.environ.items() if k != "OCA_BENCH_UI_PORT"}
        if env_port:
            env["OCA_BENCH_UI_PORT"] = env_port
        cmd = ["make", "-n", "-s", "-o", "install", "ui"]
        out = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=REPO_ROOT)
        assert out.returncode == 0, out.stderr
        return out.stdout

    assert "--port 5000" in ui(None)
    assert "--port 5123" in ui("5123")
