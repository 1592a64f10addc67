"""How much of what a frozen vision tower knows does each training objective get out? An MLP on the tower's tokens.

The VLA decodes a position as 7 bin tokens learnt with cross-entropy. This benchmark isolates that choice from
the language model: it caches a checkpoint's frozen tower tokens for every keyframe of a training and a held-out
set, and trains a small MLP (tokens + a bag-of-words instruction) to predict the target's xyz with

* ``mse``: regression of the normalised xyz (what Image-BC does), and
* ``sigma S``: 256-bin cross-entropy per dimension with soft targets of ``S`` bins (0 = one-hot, the paper's
  token objective; ``rosa.train.loss``), decoded by argmax. Bins come from the project's ``ActionTokenizer``
  with Bounds fitted on the training targets, as ``rosa train`` fits them.

It prints the held-out mean / median position error of each beside the predict-the-mean prior. ``--yaw ITEM``
instead asks whether the tokens carry an item's orientation: on the keyframes before the grasp (indices 0 and 1)
of the episodes that name ITEM, the MLP regresses the target yaw as ``(cos 2y, sin 2y)`` (a half turn is the same
grasp) and the held-out error in degrees is printed beside a constant prediction's. A few minutes on 2 cores::

    .venv/bin/rosa collect demos --tasks pick_place --episodes-per-task 100 --seed 0 --out outputs/diag/pp_train \\
        --image-size 96
    .venv/bin/rosa collect demos --tasks pick_place --episodes-per-task 30 --seed 1000 --out outputs/diag/pp_test \\
        --image-size 96
    .venv/bin/python benchmarks/diagnostics/readout.py --train outputs/diag/pp_train --test outputs/diag/pp_test \\
        --pretrained src/rosa/model/bundled/xs/final --sigmas 0,2,4,8,16,32
    .venv/bin/python benchmarks/diagnostics/readout.py --train outputs/diag/pp_train --test outputs/diag/pp_test \\
        --pretrained src/rosa/model/bundled/xs/final --yaw banana --steps 1500 --seed 0
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
import torch
from torch import nn

from rosa.core import grasp_yaw_error_deg
from rosa.tokenizer import DEFAULT_BINS as BINS
from rosa.tokenizer import ActionTokenizer


def tower_tokens(checkpoint: str, tables: list) -> list[torch.Tensor]:
    """The frozen tower's output tokens for every image of each table (the checkpoint is loaded once)."""
    from transformers import LlavaForConditionalGeneration

    from rosa.model.processor import RosaProcessor

    tower = LlavaForConditionalGeneration.from_pretrained(checkpoint).eval().model.vision_tower
    proc = RosaProcessor.from_pretrained(checkpoint)
    out = []
    for t in tables:
        x = proc.preprocess_images(t.images.numpy())
        with torch.no_grad():
            out.append(torch.cat([tower(x[i : i + 64]).last_hidden_state for i in range(0, len(x), 64)]))
    return out


def bag_of_words(instructions: list[str], vocab: list[str]) -> torch.Tensor:
    out = torch.zeros(len(instructions), len(vocab))
    for j, s in enumerate(instructions):
        for w in s.split():
            if w in vocab:
                out[j, vocab.index(w)] = 1.0
    return out


class Head(nn.Module):
    def __init__(self, n_tokens: int, width: int, n_words: int, n_out: int) -> None:
        super().__init__()
        self.text = nn.Linear(n_words, 128)
        self.mlp = nn.Sequential(
            nn.Linear(n_tokens * width + 128, 512),
            nn.GELU(),
            nn.Dropout(0.1),
            nn.Linear(512, 512),
            nn.GELU(),
            nn.Linear(512, n_out),
        )

    def forward(self, tokens: torch.Tensor, words: torch.Tensor) -> torch.Tensor:
        return self.mlp(torch.cat([tokens.flatten(1), self.text(words)], 1))


def fit(objective: str, sigma: float, data: dict, steps: int, seed: int) -> np.ndarray:
    """Held-out xyz predictions of one MLP trained with ``objective`` ("mse" or "ce")."""
    from rosa.train.loss import soft_bin_targets

    torch.manual_seed(seed)
    ttr, wtr, ytr7 = data["train"]
    ytr = ytr7[:, :3]
    tok: ActionTokenizer = data["tokenizer"]
    n_out = 3 if objective == "mse" else 3 * BINS
    head = Head(ttr.shape[1], ttr.shape[2], wtr.shape[1], n_out)
    opt = torch.optim.AdamW(head.parameters(), 1e-3, weight_decay=0.01)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, 1e-3, total_steps=steps, pct_start=0.05)
    mu, sd = ytr.mean(0), ytr.std(0)
    bins = torch.as_tensor(tok.encode(ytr7.numpy())[:, :3])
    for _ in range(steps):
        head.train()
        i = torch.randint(0, len(ytr), (32,))
        out = head(ttr[i], wtr[i])
        if objective == "mse":
            loss = ((out - (ytr[i] - mu) / sd) ** 2).mean()
        else:
            logp = out.view(-1, BINS).log_softmax(-1)
            b = bins[i].reshape(-1)
            loss = (
                -(soft_bin_targets(b, BINS, sigma) * logp).sum(-1).mean()
                if sigma > 0
                else nn.functional.nll_loss(logp, b)
            )
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
    head.eval()
    tte, wte, _ = data["test"]
    with torch.no_grad():
        out = head(tte, wte)
    if objective == "mse":
        return (out * sd + mu).numpy()
    full = np.zeros((len(tte), 7), dtype=np.int64)
    full[:, :3] = out.view(-1, 3, BINS).argmax(-1).numpy()
    return tok.decode(full)[:, :3].astype(np.float64)


def fit_yaw(data: dict, steps: int, seed: int) -> np.ndarray:
    """Held-out yaw predictions (radians) of one MLP regressing ``(cos 2y, sin 2y)``."""
    torch.manual_seed(seed)
    ttr, wtr, ytr = data["train"]
    y = ytr[:, 5].double()
    goal = torch.stack([torch.cos(2 * y), torch.sin(2 * y)], 1).float()
    head = Head(ttr.shape[1], ttr.shape[2], wtr.shape[1], 2)
    opt = torch.optim.AdamW(head.parameters(), 1e-3, weight_decay=0.01)
    for _ in range(steps):
        head.train()
        i = torch.randint(0, len(ttr), (32,))
        loss = ((head(ttr[i], wtr[i]) - goal[i]) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    head.eval()
    tte, wte, _ = data["test"]
    with torch.no_grad():
        out = head(tte, wte).numpy()
    return 0.5 * np.arctan2(out[:, 1], out[:, 0])


def before_grasp(path: str, item: str) -> np.ndarray:
    """Rows of the keyframes 0 and 1 (rosa.experiments.harness.offline.keyframe_rows) of the episodes naming ``item``."""
    from rosa.data.store import load_dataset
    from rosa.experiments.harness.offline import keyframe_rows

    ds = load_dataset(path)
    rows, index = keyframe_rows(ds)
    text = ds.select_columns(["instruction"])["instruction"]
    keep = [r for r, k in zip(rows, index, strict=True) if k <= 1 and item in text[r].split()]
    if not keep:
        raise SystemExit(f"--yaw {item!r}: no keyframe 0 or 1 in {path} names it")
    return np.asarray(keep)


def main(argv: list[str] | None = None) -> None:
    from rosa.train.data import load_table

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--train", required=True)
    ap.add_argument("--test", required=True)
    ap.add_argument("--pretrained", required=True, help="a checkpoint whose (frozen) vision tower is read")
    ap.add_argument("--sigmas", default="0,4,16")
    ap.add_argument("--steps", type=int, default=4000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--yaw", metavar="ITEM", help="read ITEM's grasp yaw before the grasp instead of the xyz")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    import rosa  # noqa: F401  (registers the keypoint tower)

    tables = {k: load_table((getattr(args, k),)) for k in ("train", "test")}
    vocab = sorted({w for t in tables.values() for s in t.instructions for w in s.split()})
    data: dict = {}
    for (k, t), tokens in zip(
        tables.items(), tower_tokens(args.pretrained, list(tables.values())), strict=True
    ):
        keep = ~t.is_state
        if args.yaw:
            keep = np.zeros(len(t.is_state), dtype=bool)
            keep[before_grasp(getattr(args, k), args.yaw)] = True
        toks = tokens[torch.as_tensor(keep)]
        words = bag_of_words([s for s, m in zip(t.instructions, keep, strict=True) if m], vocab)
        data[k] = (toks, words, torch.as_tensor(t.targets[keep]))
    if args.yaw:
        true = data["test"][2][:, 5].numpy()
        print(
            f"{args.yaw}: {len(data['train'][2])} training and {len(true)} held-out keyframes before the grasp; "
            f"MLP on the frozen tower of {args.pretrained}, {args.steps} steps, seed {args.seed}"
        )
        e0 = grasp_yaw_error_deg(np.zeros_like(true), true)
        e = grasp_yaw_error_deg(fit_yaw(data, args.steps, args.seed), true)
        print(
            f"held-out yaw error (deg): constant 0 {e0.mean():.1f} / {np.median(e0):.1f}, "
            f"MLP {e.mean():.1f} / {np.median(e):.1f} (mean / median)"
        )
        return
    ytr, yte = data["train"][2][:, :3], data["test"][2][:, :3].numpy()
    data["tokenizer"] = ActionTokenizer.fit(data["train"][2].numpy())

    def err(pred: np.ndarray) -> str:
        e = 100 * np.linalg.norm(pred - yte, axis=1)
        return f"{e.mean():6.2f} / {np.median(e):5.2f}"

    print(
        f"{len(ytr)} training keyframes, {len(yte)} held-out; MLP on the frozen tower of {args.pretrained}, "
        f"{args.steps} steps, seed {args.seed}"
    )
    print(f"{'objective':<22} {'held-out pos err mean / median (cm)':>36}")
    print(f"{'prior (training mean)':<22} {err(np.tile(ytr.mean(0).numpy(), (len(yte), 1))):>36}")
    print(f"{'mse regression':<22} {err(fit('mse', 0.0, data, args.steps, args.seed)):>36}", flush=True)
    for s in (float(x) for x in args.sigmas.split(",") if x.strip()):
        name = "one-hot CE" if s == 0 else f"CE, sigma {s:g} bins"
        print(f"{name:<22} {err(fit('ce', s, data, args.steps, args.seed)):>36}", flush=True)


if __name__ == "__main__":
    sys.exit(main())
