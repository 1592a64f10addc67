from fractions import Fraction
from math import comb

import pytest

from rosa.experiments.stats import fisher_greater, successes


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
