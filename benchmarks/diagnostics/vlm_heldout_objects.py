"""Does a pretrained VLM know the held-out variants' objects? Its own answers to "where is the X in the image?"
on scenes of every training variation and every held-out variant, per object name.

    .venv/bin/python benchmarks/diagnostics/vlm_heldout_objects.py                  # the bundled VLM
    .venv/bin/python benchmarks/diagnostics/vlm_heldout_objects.py --vlm P/final    # e.g. a `rosa pretrain` output

``grounded`` is the share of answers nearer to the named object than to any other object of the scene (a word
the VLM does not know is answered with another object's place, or none); ``mean px`` is the distance from the
truth in pixels of the model's input image. Scene seeds are evaluation seeds, never a pretraining scene.
"""

from __future__ import annotations

import argparse
import json


def main(argv: list[str] | None = None) -> None:
    from rosa.core import EVAL_SEED_START
    from rosa.policy import load_policy
    from rosa.pretrain import BUNDLED_DIR, scene_questions
    from rosa.sim.tasks import load_all
    from rosa.train.where_eval import grounding

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vlm", default=None, help="a pretrained VLM checkpoint (default: the bundled one)")
    ap.add_argument("--tasks", default="pick_place,slide_block")
    ap.add_argument("--scenes", type=int, default=20, help="scenes per variation or variant")
    ap.add_argument("--json", default=None, help="also write the table as JSON here")
    args = ap.parse_args(argv)

    vlm = args.vlm or str(BUNDLED_DIR / "xs" / "final")
    pol = load_policy(vlm)
    size = pol.processor.image.size
    rows = []
    for task in args.tasks.split(","):
        for variant in (None, *load_all()[task].unseen_variants):
            qs = [
                q
                for i in range(args.scenes)
                for q in scene_questions(task, EVAL_SEED_START + i, size, variant=variant)
            ]
            for name, r in grounding(vlm, qs, policy=pol).items():
                rows.append({"task": task, "variant": variant or "training", "object": name, **r})
    print(f"VLM: {vlm}")
    print(f"| task | scenes | object | n | grounded | mean px (of {size}) |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['task']} | {r['variant']} | {r['object']} | {r['n']} | {100 * r['grounded']:.0f} % "
            f"| {r['mean_px']:.1f} |"
        )
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"vlm": vlm, "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
