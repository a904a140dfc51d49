"""The baseline training-step benchmark runs end to end at smoke scale and writes its JSON."""

import json

from oca_bench.bench import baselines as bench


def test_bench_runs_and_writes_json(tmp_path, monkeypatch):
    monkeypatch.setenv("OCA_BENCH_OUTPUTS", str(tmp_path))
    res = bench.main(
        [
            "--scale",
            "smoke",
            "--grid",
            "4x8",
            "--steps",
            "1",
            "--warmup",
            "0",
            "--baselines",
            "matr,ca_i2p,ldf_i2p",
        ]
    )
    rows = {r["baseline"]: r for r in res["rows"]}
    assert set(rows) == {"matr", "ca_i2p", "ldf_i2p"}
    assert rows["matr"]["params_adapter"] == 0 and rows["ca_i2p"]["params_adapter"] > 0
    assert rows["ldf_i2p"]["label"] == "LDF-I2P (proxy)"
    assert (
        rows["ca_i2p"]["params_total"]
        == rows["matr"]["params_total"] + rows["ca_i2p"]["params_adapter"]
    )
    assert all(r["train_step_s_median"] > 0 for r in rows.values())
    saved = json.loads((tmp_path / "bench" / "baselines.json").read_text())
    assert [r["baseline"] for r in saved["rows"]] == ["matr", "ca_i2p", "ldf_i2p"]
    assert "seq-02" in saved["pair_id"]  # a real test pair of generated data (data.sample)


def test_default_baselines_are_the_registry_matr_first(tmp_path, monkeypatch):
    monkeypatch.setenv("OCA_BENCH_OUTPUTS", str(tmp_path))
    monkeypatch.setattr(bench, "available_adapters", lambda: ["ca_i2p", "matr"])
    res = bench.main(["--scale", "smoke", "--grid", "4x8", "--steps", "1", "--warmup", "0"])
    assert [r["baseline"] for r in res["rows"]] == ["matr", "ca_i2p"]
