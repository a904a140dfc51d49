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
