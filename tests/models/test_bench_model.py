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
