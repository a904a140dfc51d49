"""The OCA benchmark runs end to end (tiny sizes, the smoke scale's share) and writes its JSON."""

import json

import pytest


def test_parse_size():
    from oca_bench.bench.oca import parse_size

    assert parse_size("252x148x64", 256) == (252, 148, 64, (False, True))
    assert parse_size("1008x512", 256) == (1008, 512, 256, (False, True))
    assert parse_size(" 30x20x8:fwd", 256) == (30, 20, 8, (False,))
    for bad in ("252", "1x2x3x4", "4x4:bwd"):
        with pytest.raises(ValueError, match="NxM"):
            parse_size(bad, 256)


def test_bench_oca_smoke(tmp_path, monkeypatch):
    monkeypatch.setenv("OCA_BENCH_OUTPUTS", str(tmp_path))
    from oca_bench.bench import oca as bench

    res = bench.main(
        ["--sizes", "24x16x8,20x12:fwd", "--c", "4", "--reps", "1", "--no-memory",
         "--share-scale", "smoke", "--share-reps", "1", "--share-pairs", "2"]
    )  # fmt: skip
    rows = res["rows"]
    assert [(r["N"], r["M"], r["c"], r["mode"]) for r in rows] == [
        (24, 16, 8, "fwd"),
        (24, 16, 8, "fwd+bwd"),
        (20, 12, 4, "fwd"),
    ]
    assert all(r["oca_ms"] > 0 and r["speedup"] > 0 and len(r["load_avg_start"]) == 3 for r in rows)
    assert all(r["mac_ratio"] > 1 and r["macs_per_NMc"]["oca"] > 0 for r in rows)
    share = res["share"]
    for part, total in (("inference", "forward_oca_ms"), ("train_step", "step_oca_ms")):
        assert share[part][total] > 0 and 0 < share[part]["oca_share_pct"] < 100
    assert share["scale"] == "smoke" and share["oca"]["T"] == 3
    assert all(len(s) == 3 for s in share["oca_shapes_N_M_c"])
    saved = json.loads((tmp_path / "bench" / "oca.json").read_text())
    assert saved["speedup"] == res["speedup"] and "share" in saved


@pytest.mark.parametrize("n,m,c", [(40, 24, 8), (12, 6, 32)])
def test_count_macs_counts_every_matrix_product(n, m, c):
    """The counter against the multiply-adds of the equations, written out by hand: the literal
    form's products (A[0], then per step X̂, Ŷ, ρŶ, X̂ρ, ρy, ρᵀx; its backward takes two
    products per product) and the fast forward's (A[0], then per step ρᵀx̂, the ρŶ term by the
    cheaper route, x̂(ρᵀx̂)ᵀ, ρy, ρᵀ(x w) and the column sums ρᵀw)."""
    from oca_bench.bench.oca import _impl, _inputs, count_macs
    from oca_bench.oca.layer import use_gram

    T = 3
    x, y = _inputs(n, m, c, False)
    lit = n * m * c + T * (n * n * c + m * m * c + n * m * m + n * n * m + 2 * n * m * c)
    assert count_macs(_impl("literal"), x, y, False) == lit
    xg, yg = _inputs(n, m, c, True)
    assert count_macs(_impl("literal"), xg, yg, True) == 3 * lit
    ry = m * m * c + n * m * m if use_gram(n, m, c, False) else 2 * n * m * c
    fast = n * m * c + T * (4 * n * m * c + ry + n * m)
    assert count_macs(_impl("oca"), x, y, False) == fast


def test_bench_evaluate_smoke(tmp_path, monkeypatch):
    """``bench evaluate`` at scale=smoke: JSON keys, every pair's total >= the sum of its
    parts, the worst-case override in place (random weights) and PnP run on its pairs."""
    monkeypatch.setenv("OCA_BENCH_OUTPUTS", str(tmp_path))
    from oca_bench.bench import evaluate as bench

    res = bench.main(["--scale", "smoke", "--pairs", "2", "--reps", "1"])
    saved = json.loads((tmp_path / "bench" / "evaluate.json").read_text())
    assert saved["overrides"] == [*bench.DEFAULT_OVERRIDES, *bench.WORST_CASE]
    assert saved["worst_case"] and saved["settings"]["grayscale"] is True
    assert saved["pairs"] == 2 and saved["reps"] == 1 and saved["threads"] == 1
    assert len(saved["load_avg_start"]) == 3 and len(saved["load_avg_end"]) == 3
    assert saved["paper_reference_s"] == {"matr": 0.132, "matr_oca": 0.138, "device": "RTX 3080"}
    assert set(saved["variants"]) == {"base", "zero_oca"}
    pnp = f"pnp[{saved['settings']['pnp_method']}]"
    for v in saved["variants"].values():
        assert set(v["per_pair_median_s"]) == set(bench.PARTS)
        assert v["per_pair_median_s"]["total"] > 0 and v["n"] == len(v["records"]) == 2
        assert v["n_corr_median"] > 0  # fine threshold 0: PnP runs
        for r in v["records"]:
            parts = r["forward_ms"] + r["match_ms"] + r[f"{pnp}_ms"] + r["metrics_ms"]
            assert r["total_ms"] >= parts - 0.01  # records are rounded to 1 us
            assert r[f"{pnp}_ms"] > 0
        assert [(r["pair"], r["rep"]) for r in v["records"]] == [(0, 0), (1, 0)]
    assert res["zero_oca_over_base_total"] == saved["zero_oca_over_base_total"] > 0
    assert saved["zero_oca_over_base_total_paired_median"] > 0
