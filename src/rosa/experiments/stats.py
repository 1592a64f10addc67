"""Is a success-rate difference more than episode luck? Fisher's exact test on pooled episode counts.

At 0-5 % success rates, a mean +- std over 3 seeds cannot tell a real gain from a lucky episode, so the
tables also report a one-sided p from the episode counts pooled over seeds. It treats the trained policies
as fixed and asks only whether the episodes could have fallen this way by chance: it does not account for
the spread between training seeds, which the per-seed values show.
"""

from __future__ import annotations

from math import comb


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
