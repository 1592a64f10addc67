"""Is a success-rate difference more than episode luck? Fisher's exact test on pooled episode counts.

At 0-5 % success rates, a mean +- std over 3 seeds cannot tell a real gain from a lucky episode, so the
tables also report a one-sided p from the episode counts pooled over seeds. It treats the trained policies
as fixed and asks only whether the episodes could have fallen this way by chance: it does not account for
the spread between training seeds, which the per-seed values show.
"""

from __future__ import annotations

from math import comb, exp, lgamma, log, sqrt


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
