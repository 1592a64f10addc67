from fractions import Fraction
from math import comb

import pytest

from rosa.experiments.harness.stats import fisher_greater, successes


def test_fisher_matches_the_tea_tasting_table() -> None:
    # Fisher's lady tasting tea: 3 of 4 against 1 of 4; one-sided p = (C(4,3)C(4,1) + C(4,4)C(4,0)) / C(8,4) = 17/70.
    assert fisher_greater(3, 4, 1, 4) == pytest.approx(float(Fraction(17, 70)), rel=1e-12)


def test_fisher_on_large_tables_stays_exact() -> None:
    # 6 of 225 against 0 of 225: only the table with all 6 successes in A is as extreme.
    assert fisher_greater(6, 225, 0, 225) == pytest.approx(comb(444, 219) / comb(450, 225), rel=1e-12)
    assert 0.0150 < fisher_greater(6, 225, 0, 225) < 0.0152


def test_fisher_is_one_sided() -> None:
    assert fisher_greater(0, 225, 6, 225) == 1.0
    assert fisher_greater(0, 10, 0, 10) == 1.0
    assert fisher_greater(5, 10, 5, 10) > 0.5
    assert fisher_greater(10, 10, 0, 10) < 1e-5


def test_fisher_agrees_with_scipy_where_installed() -> None:
    stats = pytest.importorskip("scipy.stats")
    for a, n, b, m in [(2, 75, 0, 75), (7, 75, 3, 75), (1, 25, 4, 25), (12, 300, 5, 150)]:
        want = stats.fisher_exact([[a, n - a], [b, m - b]], alternative="greater").pvalue
        assert fisher_greater(a, n, b, m) == pytest.approx(want, rel=1e-9)


@pytest.mark.parametrize("args", [(3, 2, 0, 2), (-1, 2, 0, 2), (0, 0, 0, 2), (1.5, 2, 0, 2)])
def test_fisher_rejects_impossible_counts(args: tuple) -> None:
    with pytest.raises(ValueError, match="successes and episodes"):
        fisher_greater(*args)


def test_successes_counts_every_task_and_repeat() -> None:
    evaluation = {
        "tasks": {"pick_place": {"episodes": 50}, "open_drawer": {"episodes": 50}},
        "failure_reasons": {"max_steps": 90, "ik_failure": 7},
    }
    assert successes(evaluation) == (3, 100)


# --------------------------------------------------------------------------- paired, clustered designs
def test_sign_flip_is_exact_for_few_clusters_and_one_sided() -> None:
    import numpy as np

    from rosa.experiments.harness.stats import sign_flip_greater

    # 5 positive clusters: only the all-plus pattern reaches the observed sum, 1 of 32.
    assert sign_flip_greater([1.0, 2.0, 1.0, 3.0, 1.0]) == pytest.approx(1 / 32)
    assert sign_flip_greater([-1.0, -2.0, -1.0]) == pytest.approx(1.0)
    assert sign_flip_greater([0.0, 0.0]) == pytest.approx(1.0)  # no difference: no evidence
    big = np.r_[np.ones(40), np.zeros(60)]
    p = sign_flip_greater(big, flips=20_000)
    assert 0 < p < 1e-3
    with pytest.raises(ValueError, match="sign_flip_greater"):
        sign_flip_greater([])


def test_seed_level_test_pairs_by_layout_then_by_seed() -> None:
    import numpy as np

    from rosa.experiments.harness.stats import seed_level_test

    rng = np.random.default_rng(0)
    base = (rng.random((6, 90)) < 0.3).astype(float)
    better = np.maximum(base, (rng.random((6, 90)) < 0.2).astype(float))  # only ever gains on a layout
    r = seed_level_test(better, base)
    d = (better - base).mean(axis=1)
    assert r["mean"] == pytest.approx(d.mean()) and r["sd"] == pytest.approx(d.std(ddof=1))
    # Six seeds, all gaining: the exact sign-flip p is the all-plus pattern's 1/64.
    assert r["p"] == pytest.approx(1 / 64) and r["t_p"] < 0.01 and r["seeds"] == 6
    assert r["low"] <= d.mean() <= r["high"] and r["low"] > 0
    assert seed_level_test(base, base)["p"] == 1.0 and seed_level_test(base, base)["t_p"] == 0.5
    with pytest.raises(ValueError, match=">= 2 seeds"):
        seed_level_test(base[:1], base[:1])


def test_the_sign_flip_interval_inverts_the_test() -> None:
    import numpy as np

    from rosa.experiments.harness.stats import sign_flip_greater, sign_flip_interval

    d = np.array([0.05, 0.1, 0.02, 0.08, 0.07, 0.0, 0.12, 0.06])
    lo, hi = sign_flip_interval(d)
    assert lo < d.mean() < hi
    assert sign_flip_greater(d - (lo - 1e-3)) <= 0.025 < sign_flip_greater(d - (lo + 1e-3))
    assert sign_flip_greater((hi + 1e-3) - d) <= 0.025 < sign_flip_greater((hi - 1e-3) - d)
    # Five seeds cannot give a 95 % interval narrower than their range: 1/32 > 2.5 %.
    lo5, hi5 = sign_flip_interval(d[:5])
    assert lo5 <= d[:5].min() + 1e-6 and hi5 >= d[:5].max() - 1e-6


def test_two_way_bootstrap_covers_the_mean_and_widens_with_seed_spread() -> None:
    import numpy as np

    from rosa.experiments.harness.stats import two_way_bootstrap_ci

    rng = np.random.default_rng(1)
    tight = rng.normal(0.1, 0.5, (5, 100))
    spread = tight + rng.normal(0, 0.3, (5, 1))  # a run effect shared by a seed's layouts
    lo, hi = two_way_bootstrap_ci(tight, resamples=2000)
    assert lo < tight.mean() < hi
    lo2, hi2 = two_way_bootstrap_ci(spread, resamples=2000)
    assert hi2 - lo2 > hi - lo


def test_the_layout_flip_test_is_anticonservative_when_runs_vary_and_the_primary_is_not() -> None:
    from rosa.experiments.harness.stats import PowerModel, simulate_power

    null = PowerModel(delta=0.0, seeds=5, layouts=90, sigma_layout=1.5, sigma_run=0.4)
    r = simulate_power(null, sims=150, flips=300)
    assert r["reject"] <= 0.1  # the primary keeps its level (nominal 0.05; 150 simulations)
    assert r["layout_flip_reject"] > 0.1  # single layouts flipped: runs taken as fixed
