"""The model benchmark runs end to end (tiny settings) and writes its JSON."""

import json


def test_bench_model_smoke(tmp_path, monkeypatch):
    monkeypatch.setenv("OCA_BENCH_OUTPUTS", str(tmp_path))
    from oca_bench.bench import model as bench

    res = bench.main(
        ["--scale", "smoke", "--steps", "1", "--pairs", "2", "--threads", "1", "--no-paper"]
    )
    r = res["cpu"]["threads=1"]
    assert r["train_step"]["median_ms"] > 0 and r["inference_pnp"]["total"]["n"] == 2
    assert 0 <= r["oca"]["oca_share_pct"] < 100
    saved = json.loads((tmp_path / "bench" / "model.json").read_text())
    assert saved["scale"] == "smoke" and "paper" not in saved


def test_bench_model_quick_gemm_units(tmp_path, monkeypatch):
    """--quick: the training step and inference in GEMM-1024 units, FLOPs and rates, no
    breakdown, OCA or paper part; every number positive."""
    monkeypatch.setenv("OCA_BENCH_OUTPUTS", str(tmp_path))
    from oca_bench.bench import model as bench

    bench.main(["--quick", "--scale", "smoke", "--steps", "2", "--pairs", "2"])
    saved = json.loads((tmp_path / "bench" / "model.json").read_text())
    assert list(saved["cpu"]) == ["threads=1"] and "paper" not in saved
    r = saved["cpu"]["threads=1"]
    assert "eval_breakdown" not in r and "oca" not in r
    numbers = {
        **r["flops"],
        **r["gemm_units"],
        "gemm_ms": r["gemm_1024"]["median_ms"],
        "gemm_gflops": r["gemm_1024"]["gflops"],
    }
    assert set(numbers) >= {
        "train_step_gflop",
        "inference_gflop",
        "train_step_gemm_ratio",
        "inference_gemm_ratio",
        "fraction_of_gemm_rate",
        "train_step_gemm_ratio_cpu",
        "inference_gemm_ratio_cpu",
        "train_gflops",
        "inference_gflops",
    }
    for k, v in numbers.items():
        assert isinstance(v, float) and v > 0, (k, v)
    # interleaved: one GEMM before each timed step and each timed inference
    assert r["gemm_1024"]["n"] == r["train_step"]["n"] + r["inference_pnp"]["model"]["n"]
    u = r["gemm_units"]
    ratio = r["train_step"]["median_ms"] / r["gemm_1024"]["median_ms"]
    assert abs(u["train_step_gemm_ratio"] - ratio) < 1e-2 * ratio
