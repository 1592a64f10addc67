"""How much of the arm's 3D pose a checkpoint's features hold: the linear probe of Tab. 7 for any checkpoints.

    .venv/bin/rosa pretrain --out outputs/diag/vlm      # a VLM of your own beside the bundled one (optional)
    .venv/bin/python benchmarks/diagnostics/probe_vlm.py --work outputs/diag/probe src/rosa/model/bundled/xs/final \\
        outputs/diag/vlm/final ...

It builds (or reuses, under ``--work``) the held-out state set of the default-scale probe experiment (60 relevant
scenes x 10 samples of the demo's tasks, seed 777, 96 px) and fits the same cross-validated ridge probe on each
checkpoint's last hidden state (:mod:`rosa.experiments.probe`), beside the predict-the-mean prior. The same
numbers as the probe experiment's rows, without training its baseline and ROSA runs: a quick way to compare
pretrained VLMs, for example two ``rosa pretrain`` recipes.
"""

from __future__ import annotations

import argparse

from rosa.experiments.demo import DEFAULT_TASKS
from rosa.experiments.harness.runner import StateSpec, Workspace
from rosa.experiments.probe import probe_split, run_prior, run_probe

PROBE_SEED = 777  # the probe experiment's own state set (rosa.experiments.probe)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoints", nargs="+", help="checkpoint directories (VLA or pretrained VLM)")
    ap.add_argument("--work", required=True, help="workspace for the probe's state set (reused when present)")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args(argv)
    ws = Workspace(args.work, workers=args.workers, progress=False)
    probe_set = ws.states(StateSpec("relevant", 60, 10, tasks=DEFAULT_TASKS, seed=PROBE_SEED, image_size=96))
    split = probe_split(probe_set)
    rows = {"predict-the-mean prior": run_prior(split)}
    rows.update({c: run_probe(c, split) for c in args.checkpoints})
    print(f"{'model':<48} {'acc %':>6} {'MSE':>6} {'pos. error (cm)':>16} {'yaw error (deg)':>16}")
    for name, r in rows.items():
        print(
            f"{name:<48} {100 * r['acc']:>6.0f} {r['mse']:>6.2f} {100 * r['pos_err_m']:>16.1f} "
            f"{r['yaw_err_deg']:>16.1f}"
        )


if __name__ == "__main__":
    main()
