"""The end-to-end check of a pretrained VLM: its own decoded *where* answers against the truth, in pixels.

A VLM answers in the form its VQA set used (``PretrainConfig.where_answer``): ``"tokens"`` are decoded as the
policy decodes actions (constrained to the action tokens), ``"text"`` by free greedy decoding over the whole
vocabulary, parsed back by :func:`rosa.pretrain.vqa.parse_where` (digits only). A text answer that does
not parse is a miss: counted in ``unparsed``, left out of the pixel errors, and never *grounded*.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from rosa.model.checkpoint import resolve_checkpoint
from rosa.policy import evaluating, load_policy
from rosa.pretrain.config import WHERE_ANSWERS
from rosa.pretrain.dataset import WHERE_QUESTION, VQAData, where_rows
from rosa.pretrain.vqa import GRIPPER, parse_where, where_form, where_question

WHERE_METRICS = "where_error.json"
TEXT_ANSWER_TOKENS = 8  # decoding budget of a text answer: "37 52" is two or three tokens and <eos>


def where_answer_of(checkpoint: str | Path) -> str:
    """The where-answer form a ``rosa pretrain`` checkpoint was trained on: its run's ``pretrain_config.json``
    (beside ``final/``) says; ``"tokens"`` where there is none (a VLM from before the field, or not pretrained)."""
    ckpt = resolve_checkpoint(checkpoint)
    cfg = ckpt.parent / "pretrain_config.json"
    if not cfg.is_file():
        return "tokens"
    return str(json.loads(cfg.read_text()).get("config", {}).get("where_answer", "tokens"))


def decode_text(
    pol: Any, images: Sequence[Any], questions: Sequence[str], max_tokens: int = TEXT_ANSWER_TOKENS
) -> list[str]:
    """Free greedy answers (up to ``max_tokens`` tokens, cut at <eos>) of the VLA policy ``pol`` to
    ``questions``: the policy's own decoding is constrained to the action tokens, which a text answer never uses."""
    p = pol.processor
    llava = pol._llava
    with evaluating(pol.model), torch.inference_mode():
        batch = {k: v.to(pol.device) for k, v in p.encode_prompts(list(images), list(questions)).items()}
        batch["pixel_values"] = batch["pixel_values"].to(next(pol.model.parameters()).dtype)
        positions = pol.family.prompt_positions(llava, batch)
        out = llava(**{**batch, "position_ids": positions}, use_cache=True, logits_to_keep=1)
        mask, pos = batch["attention_mask"], positions[..., -1:]
        tokens = []
        done = torch.zeros(mask.shape[0], dtype=torch.bool, device=pol.device)
        for step in range(max_tokens):
            nxt = out.logits[:, -1].argmax(-1)
            tokens.append(nxt)
            done |= nxt == p.ids.eos
            if done.all() or step == max_tokens - 1:
                break
            mask = torch.cat([mask, torch.ones_like(mask[:, :1])], dim=1)
            pos = pos + 1
            out = llava(
                input_ids=nxt.unsqueeze(1),
                attention_mask=mask,
                position_ids=pos,
                cache=out.cache,
                use_cache=True,
                logits_to_keep=1,
            )
    answers = []
    for row in torch.stack(tokens, 1).cpu().tolist():
        row = row[: row.index(p.ids.eos)] if p.ids.eos in row else row
        # Special tokens kept: an answer in action tokens must not parse as text.
        answers.append(p.tokenizer.decode(row, skip_special_tokens=False))
    return answers


def _predict_where(
    pol: Any, images: Sequence[Any], questions: Sequence[str], form: str, batch_size: int
) -> np.ndarray:
    """``(n, 2)`` decoded answers as image fractions ``(u, v)``; NaN rows where a text answer does not parse."""
    if form not in WHERE_ANSWERS:
        raise ValueError(f"where_answer: expected one of {', '.join(WHERE_ANSWERS)}, got {form!r}")
    out = []
    for i in range(0, len(questions), batch_size):
        ims, qs = list(images[i : i + batch_size]), list(questions[i : i + batch_size])
        if form == "tokens":
            # The first two answer tokens are <act_u><act_v>, at their bins' centres.
            out.append((pol.predict_bins(ims, qs)[:, :2] + 0.5) / 256)
        else:
            # Digits only: action tokens from a text VLM are no answer in its form (it never saw them answer).
            answers = decode_text(pol, ims, qs, TEXT_ANSWER_TOKENS)
            parsed = [parse_where(a) if where_form(a) == "text" else None for a in answers]
            out.append(np.array([(np.nan, np.nan) if f is None else f for f in parsed], dtype=float))
    return np.concatenate(out).astype(float) if out else np.zeros((0, 2))


def where_pixel_error(
    checkpoint: str | Path,
    data: VQAData,
    rows: np.ndarray,
    batch_size: int = 64,
    where_answer: str | None = None,
) -> dict:
    """How far the VLM's own decoded answers to ``where is the X in the image?`` are from the truth, in pixels
    of its input image (mean, median, n): the end-to-end check that the LM reads positions off the tokens.
    ``where_answer``: the form the VLM answers in (default: the form of the set's own answers, which it was
    trained on); a ``"text"`` VLM's result also counts ``unparsed`` answers, which the pixel errors leave out."""
    idx, names, uv = where_rows(data, rows)
    if len(idx) == 0:
        return {"n": 0, "mean_px": None, "median_px": None}
    form = where_answer or where_form(data.table.answers[int(idx[0])]) or "tokens"
    pol = load_policy(checkpoint)
    questions = [where_question(n) for n in names]
    images = data.table.images[torch.from_numpy(idx)].numpy()
    pred = _predict_where(pol, images, questions, form, batch_size) * 2 - 1  # as where_rows: [-1, 1]
    ok = ~np.isnan(pred).any(axis=1)
    e = np.linalg.norm(pred[ok] - uv[ok], axis=1) * pol.processor.image.size / 2
    out: dict[str, Any] = {
        "n": int(len(idx)),
        "mean_px": float(e.mean()) if len(e) else None,
        "median_px": float(np.median(e)) if len(e) else None,
    }
    if form == "text":  # the tokens form's file keeps its earlier keys
        out["unparsed"] = int((~ok).sum())
    return out


def where_errors(checkpoint: str | Path, data: VQAData) -> dict[str, dict]:
    """:func:`where_pixel_error` on the validation scenes: all ``where`` questions, and the gripper's apart from
    the objects' where the set asks about the gripper (the arm moves, so it is the harder one to point at)."""
    idx, names, _ = where_rows(data, data.val_actions)
    out = {"val": where_pixel_error(checkpoint, data, idx)}
    gripper = np.array([n == GRIPPER for n in names], dtype=bool)
    if gripper.any():
        out["val_objects"] = where_pixel_error(checkpoint, data, idx[~gripper])
        out["val_gripper"] = where_pixel_error(checkpoint, data, idx[gripper])
    return out


def grounding(
    checkpoint: str | Path,
    questions: list[dict],
    batch_size: int = 64,
    policy: object | None = None,
    where_answer: str | None = None,
) -> dict[str, dict]:
    """Per object name, the VLM's own answers to ``where is the X in the image?`` over ``questions`` (rows of
    :func:`rosa.pretrain.vqa.scene_questions`, their answers in either form): ``n``, ``mean_px`` from the
    truth, and ``grounded``, the share of answers nearer to the named object than to any other object of its
    scene. ``grounded`` tells a word the VLM knows (it points at that object) from one it does not (it points at
    another, or nowhere). ``where_answer``: the form the VLM answers in (default: :func:`where_answer_of` the
    checkpoint); a ``"text"`` VLM's unparsable answers are misses (``unparsed``; never grounded, no ``mean_px``)."""
    pol = policy or load_policy(checkpoint)
    form = where_answer or where_answer_of(checkpoint)
    size = pol.processor.image.size
    where = [q for q in questions if q["kind"] == "where" and WHERE_QUESTION.match(q["question"])]
    truth = []
    for q in where:
        frac = parse_where(q["answer"])
        if frac is None:  # the truth, unlike the VLM's answer, must parse
            raise ValueError(
                f"grounding: the true answer to {q['question']!r} does not parse: {q['answer']!r}"
            )
        truth.append(np.array(frac, dtype=float))
    names = [WHERE_QUESTION.match(q["question"]).group(1) for q in where]
    pred = _predict_where(pol, [q["image"] for q in where], [q["question"] for q in where], form, batch_size)
    out: dict[str, dict] = {}
    for i, (q, name) in enumerate(zip(where, names, strict=True)):
        o = out.setdefault(name, {"n": 0, "err": [], "grounded": 0, "unparsed": 0})
        o["n"] += 1
        if np.isnan(pred[i]).any():  # a miss
            o["unparsed"] += 1
            continue
        # The other objects of the same scene: the answers a VLM that does not know the word may give instead.
        others = [truth[j] for j in range(len(where)) if where[j]["scene"] == q["scene"] and j != i]
        err = float(np.linalg.norm(pred[i] - truth[i]))  # in image widths
        nearest_other = min((float(np.linalg.norm(pred[i] - o)) for o in others), default=np.inf)
        o["err"].append(err)
        o["grounded"] += int(err < nearest_other)
    res: dict[str, dict] = {}
    for name, o in sorted(out.items()):
        res[name] = {
            "n": o["n"],
            "mean_px": float(np.mean(o["err"]) * size) if o["err"] else None,
            "grounded": o["grounded"] / o["n"],
        }
        if form == "text":
            res[name]["unparsed"] = o["unparsed"]
    return res
