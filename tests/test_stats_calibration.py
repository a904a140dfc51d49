"""Calibration of the tables' own statistic, ``stats.compare(a, b, scenes, metric,
clusters=stats.fragments_of(pair_ids))``, on simulated records with seed, fragment and pair
effects.

Each draw builds one paired comparison: 1-3 scenes (cycled), 8-29 fragments per scene of 1-4
pairs (70% of 4), pair ids in our pair index's format, S seeds evaluating the same pairs, and
    IR: a = scene + seed + fragment + pair + noise; b = a + mu + seed gain (SD 0.03, the issue's
        3 points) + fragment gain + pair gain + seed x fragment gain + noise, 2% NaN;
    RR: probit outcomes with the same structure on the latent scale (seed gain SD 0.15, about
        4-5 points), b's noise correlated 0.5 with a's; the true gain from the closed form
        E[Phi(m + sd Z)] = Phi(m / sqrt(1 + sd^2)).
The true gain is the population gain averaged over scenes: over seeds too for S > 1; for S = 1
the gain of the one trained model (conditional on its seed: training variance not included, as
the tables say). Null draws set it to 0, the others draw it.

Per S in (1, 3, 5): 1000 null draws (half RR, half IR) and 1000 non-null draws. The rate of
p < 0.05 among the null draws must lie in [3%, 7%] (binomial SD at 5% and n = 1000: 0.69%, the
band is +-2.9 SD) and the 95% interval must cover the true gain in [93%, 97%] of all 2000
draws (binomial SD 0.49%, the band +-4 SD). Seeds are fixed, so the test is deterministic;
6000 draws take about 10 s. Measured with this generator at 2000 draws per (S, metric, null or
not): coverage 0.933-0.966, null rejection 0.045-0.069 in every cell; the worst is S = 3 IR
(0.936 / 0.064-0.069: the 2-df seed term dominates and Satterthwaite's df is then a little
optimistic, as in Welch's test). Without the fragment clusters, S = 1 IR rejects 11.5% of
nulls; the earlier statistics (pooled McNemar p, two-level bootstrap; 400 draws) rejected
13% of RR nulls and 20% of IR nulls at S = 3.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import norm

from oca_bench.report import stats

# effect SDs: IR in value units, RR on the probit latent scale
SD = {
    "IR": dict(alpha=0.03, beta=0.03, phi=0.10, gamma=0.03, psi=0.10, eta=0.05, delta=0.02, e=0.05),
    "RR": dict(alpha=0.15, beta=0.15, phi=0.8, gamma=0.3, psi=0.8, eta=0.3, delta=0.2, e=1.0),
}
DRAWS = 1000  # per S, null and non-null each


def _layout(rng, n_scenes: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(scenes (N,), pair ids (N,) "<sequence>_<image frame>_<first frame>" as our pair index
    forms them, fragment code (N,) in [0, F))."""
    scenes, ids, frag = [], [], []
    for c in range(n_scenes):
        sizes = rng.choice([4, 3, 2, 1], size=rng.integers(8, 30), p=[0.7, 0.1, 0.1, 0.1])
        for f, n in enumerate(sizes):
            code = frag[-1] + 1 if frag else 0
            for j in range(n):
                scenes.append(f"scene{c}")
                ids.append(f"scene{c}-seq-01_{25 * f + 30 + 2 * j:06d}_{25 * f:06d}")
                frag.append(code)
    return np.array(scenes), np.array(ids), np.array(frag)


def draw(rng, S: int, n_scenes: int, metric: str, null: bool):
    """One simulated comparison: (a (S, N), b (S, N), scenes (N,), pair ids (N,), true gain)."""
    sd = SD[metric]
    scenes, ids, fr = _layout(rng, n_scenes)
    _, sc = np.unique(scenes, return_inverse=True)
    N, F = len(ids), fr.max() + 1
    al, be = rng.normal(0, sd["alpha"], S), rng.normal(0, sd["beta"], S)
    phi, gam = rng.normal(0, sd["phi"], F)[fr], rng.normal(0, sd["gamma"], F)[fr]
    psi, eta = rng.normal(0, sd["psi"], N), rng.normal(0, sd["eta"], N)
    dl = rng.normal(0, sd["delta"], (S, F))[:, fr]
    if metric == "IR":
        base = rng.uniform(0.3, 0.6, n_scenes)[sc]
        truth = 0.0 if null else rng.uniform(-0.05, 0.08)
        mu = truth - (be[0] if S == 1 else 0.0)  # S = 1: the trained model's own gain
        ea, eb = rng.normal(0, sd["e"], (2, S, N))
        a = base + al[:, None] + phi + psi + ea
        b = a + mu + be[:, None] + gam + eta + dl + eb
        for v in (a, b):
            v[rng.uniform(size=v.shape) < 0.02] = np.nan
        return a, b, scenes, ids, truth
    base = rng.uniform(-0.5, 1.0, n_scenes)
    va = sd["phi"] ** 2 + sd["psi"] ** 2 + 1.0
    vb = va + sd["gamma"] ** 2 + sd["eta"] ** 2 + sd["delta"] ** 2
    if S == 1:  # conditional on the one seed
        la, lb = base + al[0], be[0]
    else:
        la, lb = base, 0.0
        va, vb = va + sd["alpha"] ** 2, vb + sd["alpha"] ** 2 + sd["beta"] ** 2
    mu = la * np.sqrt(vb / va) - la - lb if null else np.full(n_scenes, rng.uniform(-0.3, 0.5))
    truth = float(np.mean(norm.cdf((la + mu + lb) / np.sqrt(vb)) - norm.cdf(la / np.sqrt(va))))
    z = rng.normal(0, 1, (2, S, N))
    ya = base[sc] + al[:, None] + phi + psi + z[0]
    yb = ya - z[0] + mu[sc] + be[:, None] + gam + eta + dl + 0.5 * z[0] + np.sqrt(0.75) * z[1]
    return (ya > 0).astype(float), (yb > 0).astype(float), scenes, ids, truth


def _run(S: int, null: bool, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(covered (DRAWS,) bool, rejected at 5% (DRAWS,) bool)."""
    rng = np.random.default_rng(seed)
    cover, reject = np.zeros(DRAWS, bool), np.zeros(DRAWS, bool)
    for r in range(DRAWS):
        metric = ("RR", "IR")[r % 2]
        a, b, scenes, ids, truth = draw(rng, S, 1 + (r // 2) % 3, metric, null)
        c = stats.compare(a, b, scenes, metric, clusters=stats.fragments_of(ids))
        assert c["seeds"] == S and c["method"] == ("cluster_t" if S == 1 else "crossed_t")
        cover[r], reject[r] = c["lo"] <= truth <= c["hi"], c["p"] < 0.05
    return cover, reject


def test_layout_ids_name_their_fragments():
    scenes, ids, fr = _layout(np.random.default_rng(0), 2)
    frag = stats.fragments_of(ids)
    assert len(set(frag)) == fr.max() + 1  # one label per simulated fragment
    assert all(len(set(fr[frag == f])) == 1 for f in set(frag))


@pytest.mark.parametrize("S", [1, 3, 5])
def test_interval_and_p_hold_their_level(S):
    cover0, reject0 = _run(S, null=True, seed=100 + S)
    cover1, _ = _run(S, null=False, seed=200 + S)
    coverage = np.concatenate([cover0, cover1]).mean()
    assert 0.03 <= reject0.mean() <= 0.07, f"S={S}: p < 0.05 in {reject0.mean():.3f} of nulls"
    assert 0.93 <= coverage <= 0.97, f"S={S}: the 95% interval covered {coverage:.3f}"
