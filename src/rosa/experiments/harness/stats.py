"""Is a success-rate difference more than episode luck? Fisher's exact test on pooled episode counts, and for
paired designs a layout sign-flip test, a two-way bootstrap interval and the power model behind them.

At 0-5 % success rates, a mean +- std over 3 seeds cannot tell a real gain from a lucky episode, so the
tables also report a one-sided p from the episode counts pooled over seeds. It treats the trained policies
as fixed and asks only whether the episodes could have fallen this way by chance: it does not account for
the spread between training seeds, which the per-seed values show.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from math import comb, exp, lgamma, log, sqrt

import numpy as np


def fisher_greater(successes_a: int, episodes_a: int, successes_b: int, episodes_b: int) -> float:
    """One-sided Fisher exact p for "A succeeds more often than B".

    Under the null both arms share one success rate; given the total successes, A's count is
    hypergeometric, and p is the chance that A gets at least ``successes_a`` of them.
    """
    for name, k, n in (("A", successes_a, episodes_a), ("B", successes_b, episodes_b)):
        if not (isinstance(k, int) and isinstance(n, int)) or n < 1 or not 0 <= k <= n:
            raise ValueError(
                f"arm {name}: successes and episodes must be integers with 0 <= successes <= "
                f"episodes and episodes >= 1; got {k} of {n}"
            )
    total, hits = episodes_a + episodes_b, successes_a + successes_b
    denom = comb(total, episodes_a)
    # Exact integer sums: the tail terms of large tables underflow a float product long before they vanish.
    tail = sum(
        comb(hits, x) * comb(total - hits, episodes_a - x)
        for x in range(successes_a, min(episodes_a, hits) + 1)
    )
    return tail / denom


def successes(evaluation: dict) -> tuple[int, int]:
    """(successes, episodes) over all tasks and repeats of an ``eval.json`` summary."""
    n = sum(int(t["episodes"]) for t in evaluation["tasks"].values())
    failed = sum(int(v) for v in evaluation["failure_reasons"].values())
    return n - failed, n


def paired_t_greater(a: list[float], b: list[float]) -> float:
    """One-sided paired t-test p for "A's values exceed B's", pairing ``a[i]`` with ``b[i]`` (e.g. one training
    seed each). Unlike :func:`fisher_greater` it counts the spread between seeds; with 3 pairs it needs a
    consistent difference to fall below 0.05. Equal pairs give 0.5 (no evidence either way)."""
    if len(a) != len(b) or len(a) < 2:
        raise ValueError(
            f"paired_t_greater: expected two equal-length lists of >= 2 values, got {len(a)}, {len(b)}"
        )
    d = [x - y for x, y in zip(a, b, strict=True)]
    n = len(d)
    mean = sum(d) / n
    var = sum((x - mean) ** 2 for x in d) / (n - 1)
    if var == 0:
        return 0.5 if mean == 0 else (0.0 if mean > 0 else 1.0)
    t = mean / sqrt(var / n)
    return student_t_sf(t, n - 1)


def student_t_sf(t: float, df: int) -> float:
    """P(T > t) for Student's t with ``df`` degrees of freedom (through the regularised incomplete beta)."""
    x = df / (df + t * t)
    tail = 0.5 * _betainc(df / 2, 0.5, x)  # P(|T| > |t|) / 2
    return tail if t > 0 else 1.0 - tail


def _betainc(a: float, b: float, x: float) -> float:
    """Regularised incomplete beta I_x(a, b), by its continued fraction (Lentz's method)."""
    if x <= 0:
        return 0.0
    if x >= 1:
        return 1.0
    front = exp(lgamma(a + b) - lgamma(a) - lgamma(b) + a * log(x) + b * log(1 - x))
    if x > (a + 1) / (a + b + 2):  # the fraction converges fast only on this side: use the symmetry
        return 1.0 - _betainc(b, a, 1 - x)
    tiny = 1e-300
    c, d = 1.0, 1.0 - (a + b) * x / (a + 1)
    d = 1.0 / (d if abs(d) > tiny else tiny)
    h = d
    for m in range(1, 300):
        for num in (
            m * (b - m) * x / ((a + 2 * m - 1) * (a + 2 * m)),
            -(a + m) * (a + b + m) * x / ((a + 2 * m) * (a + 2 * m + 1)),
        ):
            d = 1.0 + num * d
            d = 1.0 / (d if abs(d) > tiny else tiny)
            c = 1.0 + num / c
            c = c if abs(c) > tiny else tiny
            h *= d * c
        if abs(d * c - 1.0) < 1e-14:
            break
    return front * h / a


# --------------------------------------------------------------------------- paired, clustered designs
# The confirmatory study (rosa.experiments.confirmatory) evaluates every arm and training seed on the same
# layouts. Its episodes are then neither independent (a layout is played by every seed) nor unpaired (both arms
# play it), which Fisher's test above assumes; these tests use the pairing and keep each layout's episodes together.


def sign_flip_greater(diffs: Sequence[float], flips: int = 100_000, seed: int = 0) -> float:
    """One-sided sign-flip (paired permutation) p that the mean of ``diffs`` exceeds 0.

    Each value is one cluster's paired difference (here: one layout's ROSA - baseline, summed over the training
    seeds). Under the null each cluster's sign is equally likely either way. Exact below 21 clusters; otherwise
    ``flips`` Monte Carlo flips with the (1 + hits) / (1 + flips) estimate, which never returns 0."""
    d = np.asarray(diffs, dtype=np.float64)
    if d.ndim != 1 or len(d) < 1 or not np.isfinite(d).all():
        raise ValueError(f"sign_flip_greater: expected a non-empty 1-D list of finite numbers, got {diffs!r}")
    observed = d.sum()
    if len(d) <= 20:
        signs = ((np.arange(2 ** len(d))[:, None] >> np.arange(len(d))) & 1) * 2 - 1
        return float(np.mean(signs @ d >= observed - 1e-12))
    rng = np.random.default_rng(seed)
    hits = 0
    for start in range(0, flips, 10_000):  # chunks: 100 000 x 600 signs at once would take ~0.5 GB
        n = min(10_000, flips - start)
        signs = rng.integers(0, 2, size=(n, len(d)), dtype=np.int8) * 2 - 1
        hits += int(np.sum(signs @ d >= observed - 1e-12))
    return (1 + hits) / (1 + flips)


def two_way_bootstrap_ci(
    d: np.ndarray, level: float = 0.95, resamples: int = 10_000, seed: int = 0
) -> tuple[float, float]:
    """Percentile interval for the mean of a (seeds x layouts) matrix of paired differences, resampling seeds and
    layouts independently (the "pigeonhole" bootstrap): it counts both the spread between training runs and the
    spread between layouts, and errs wide (it counts the residual twice)."""
    d = np.asarray(d, dtype=np.float64)
    if d.ndim != 2 or min(d.shape) < 1 or not np.isfinite(d).all():
        raise ValueError(
            f"two_way_bootstrap_ci: expected a finite (seeds x layouts) matrix, got shape {d.shape}"
        )
    if not 0 < level < 1:
        raise ValueError(f"two_way_bootstrap_ci: level must be in (0, 1), got {level}")
    rng = np.random.default_rng(seed)
    s, n = d.shape
    means = np.empty(resamples)
    for i in range(resamples):
        rows = rng.integers(0, s, s)
        cols = rng.integers(0, n, n)
        # Row and column counts make the resampled mean one weighted sum, not an s x n copy.
        means[i] = np.bincount(rows, minlength=s) @ d @ np.bincount(cols, minlength=n) / (s * n)
    tail = (1 - level) / 2
    return float(np.quantile(means, tail)), float(np.quantile(means, 1 - tail))


def layout_differences(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per-layout paired differences of two (seeds x layouts) 0/1 success matrices, summed over seeds."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if a.shape != b.shape or a.ndim != 2:
        raise ValueError(
            f"layout_differences: expected two equal (seeds x layouts) matrices, got {a.shape}, {b.shape}"
        )
    return (a - b).sum(axis=0)


@dataclass(frozen=True)
class PowerModel:
    """A generative model of a paired closed-loop comparison, for the power calculation.

    A layout's difficulty is ``logit(p0) + sigma_layout * z`` (shared by every arm and seed: the pairing); each
    trained run adds its own ``sigma_run * z`` (the training-seed spread); an episode succeeds with the logistic of
    the sum, plus ``shift`` for the treated arm, with ``shift`` chosen so that the treated arm's mean success exceeds
    the control's by ``delta``."""

    p0: float = 0.28
    delta: float = 0.07
    seeds: int = 5
    layouts: int = 120
    sigma_layout: float = 1.5
    sigma_run: float = 0.2


def _shift_for(m: PowerModel, eta: np.ndarray) -> float:
    lo, hi = -5.0, 5.0
    base = float(np.mean(1 / (1 + np.exp(-eta))))
    for _ in range(60):  # bisection on the mean success of the treated arm
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if np.mean(1 / (1 + np.exp(-(eta + mid)))) - base < m.delta else (lo, mid)
    return (lo + hi) / 2


def seed_level_test(a: np.ndarray, b: np.ndarray, level: float = 0.95) -> dict[str, float]:
    """The confirmatory study's primary test on two (seeds x layouts) 0/1 success matrices, row i of each from the
    same training seed's data draw and every column one layout that both arms play.

    Stage 1 pairs by layout within each seed: ``D_s`` = the seed's mean success difference over its layouts (the
    layouts' difficulty cancels). Stage 2 pairs by seed: an exact one-sided sign-flip test of the ``D_s`` (under the
    null the two arms of a seed are exchangeable, so each ``D_s`` is as likely negated) and the ``level`` interval
    that inverts it. Each seed's runs are trained independently, so the ``D_s`` are independent whatever the spread
    between runs is; a test that flips single episodes or layouts instead treats the trained runs as fixed, and its
    false-positive rate grows with that spread (:func:`simulate_power`). The t-test p over the ``D_s`` is reported
    beside it (``t_p``): with few discordant layouts the ``D_s`` are too discrete for it to hold its level."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if a.shape != b.shape or a.ndim != 2 or a.shape[0] < 2:
        raise ValueError(
            f"seed_level_test: expected two equal (seeds x layouts) matrices with >= 2 seeds, got {a.shape}, {b.shape}"
        )
    return seed_differences_test((a - b).mean(axis=1), level)


def seed_differences_test(d: Sequence[float] | np.ndarray, level: float = 0.95) -> dict[str, float]:
    """Stage 2 of :func:`seed_level_test` on per-seed differences ``d`` (independent across seeds): the exact
    one-sided sign-flip p that their centre exceeds 0, the ``level`` interval that inverts it, and the t-test p."""
    d = np.asarray(d, dtype=np.float64)
    n, mean = len(d), float(d.mean())
    sd = float(d.std(ddof=1))
    if sd == 0:
        t_p = 0.5 if mean == 0 else (0.0 if mean > 0 else 1.0)
    else:
        t_p = student_t_sf(mean / (sd / sqrt(n)), n - 1)
    low, high = sign_flip_interval(d, level)
    return {
        "mean": mean,
        "sd": sd,
        "p": sign_flip_greater(d),
        "low": low,
        "high": high,
        "t_p": t_p,
        "seeds": n,
    }


def sign_flip_interval(d: Sequence[float], level: float = 0.95) -> tuple[float, float]:
    """The ``level`` interval for the centre of ``d`` that inverts the exact sign-flip test: every shift ``c`` for
    which neither one-sided test of ``d - c`` rejects at ``(1 - level) / 2``. With 2**n sign patterns it cannot be
    narrower than the test can resolve (n = 5: 1/32 per side, so a 95 % interval is the whole range)."""
    x = np.asarray(d, dtype=np.float64)
    tail = (1 - level) / 2
    span = float(np.ptp(x)) + 1e-9

    def edge(lower: bool) -> float:
        # p_greater(x - c) rises with c: find where it crosses ``tail`` (lower end), or where p_less does (upper).
        lo, hi = float(x.min()) - span, float(x.max()) + span
        for _ in range(60):
            c = (lo + hi) / 2
            p = sign_flip_greater(x - c) if lower else sign_flip_greater(c - x)
            if lower:
                lo, hi = (lo, c) if p > tail else (c, hi)
            else:
                lo, hi = (c, hi) if p > tail else (lo, c)
        return (lo + hi) / 2

    return edge(True), edge(False)


def simulate_power(
    m: PowerModel, sims: int = 1000, alpha: float = 0.05, seed: int = 0, flips: int = 2000
) -> dict[str, float]:
    """Monte Carlo operating characteristics of the confirmatory study under ``m`` (``sims`` simulated studies):

    * ``reject``: the primary test (:func:`seed_level_test`) gives p < ``alpha``;
    * ``exclude_under_null``: with no true effect, the upper end of its 95 % interval lies below ``m.delta`` (a true
      null reported as "no effect of that size");
    * ``layout_flip_reject``: the one-sided layout sign-flip test (:func:`sign_flip_greater`) gives p < ``alpha``
      -- with ``m.delta`` = 0 this is its false-positive rate, which is why it is not the primary test.
    """
    rng = np.random.default_rng(seed)
    logit = np.log(m.p0 / (1 - m.p0))
    reject = exclude = flip = 0
    shift = _shift_for(m, logit + m.sigma_layout * rng.normal(size=200_000))
    for i in range(sims):
        eta = logit + m.sigma_layout * rng.normal(size=m.layouts)

        def arm(extra: float, eta: np.ndarray = eta) -> np.ndarray:
            run = m.sigma_run * rng.normal(size=(m.seeds, 1))
            return (rng.random((m.seeds, m.layouts)) < 1 / (1 + np.exp(-(eta + run + extra)))).astype(float)

        base, treated = arm(0.0), arm(shift)
        reject += seed_level_test(treated, base)["p"] < alpha
        flip += sign_flip_greater(layout_differences(treated, base), flips=flips, seed=i) < alpha
        exclude += seed_level_test(arm(0.0), base)["high"] < m.delta
    return {"reject": reject / sims, "exclude_under_null": exclude / sims, "layout_flip_reject": flip / sims,
            "sims": sims}  # fmt: skip


def seed_spread(m: PowerModel, layouts: int, seeds: int, sims: int = 600, seed: int = 0) -> float:
    """Expected sample std (points) of one arm's per-seed success rate over ``layouts`` fixed layouts under ``m``:
    what the recorded studies' per-seed spread calibrates ``sigma_run`` against."""
    rng = np.random.default_rng(seed)
    logit = np.log(m.p0 / (1 - m.p0))
    out = np.empty(sims)
    for i in range(sims):
        eta = logit + m.sigma_layout * rng.normal(size=layouts)
        run = m.sigma_run * rng.normal(size=(seeds, 1))
        y = (rng.random((seeds, layouts)) < 1 / (1 + np.exp(-(eta + run)))).mean(axis=1)
        out[i] = 100 * y.std(ddof=1)
    return float(out.mean())


def calibrate_sigma_run(m: PowerModel, target_sd: float, layouts: int = 51, seeds: int = 3) -> float:
    """The ``sigma_run`` at which :func:`seed_spread` matches ``target_sd`` (0 if layouts alone already give more)."""
    if seed_spread(replace(m, sigma_run=0.0), layouts, seeds) >= target_sd:
        return 0.0
    lo, hi = 0.0, 3.0
    for _ in range(12):
        mid = (lo + hi) / 2
        lo, hi = (
            (mid, hi) if seed_spread(replace(m, sigma_run=mid), layouts, seeds) < target_sd else (lo, mid)
        )
    return (lo + hi) / 2
