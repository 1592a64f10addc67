"""A VLM whose where answers are text ("37 52": per cent of the image) and that never sees the arm: its action
tokens mean nothing before fine-tuning. The set, the recipe, the tokenizer and the decoded-answer checks."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from rosa.pretrain import (
    GRIPPER,
    PretrainConfig,
    format_where,
    parse_where,
    recipe_of,
    scene_questions,
    where_question,
)


def test_text_where_answers_round_trip_and_anything_else_parses_as_nothing():
    uv = np.array([35.6, 50.0])  # pixels of a 96-px image: 37.08 % and 52.08 %
    assert format_where(uv, 96, "text") == "37 52"
    assert format_where(uv, 96, "tokens") == "<act_94><act_133>"
    assert parse_where("37 52") == pytest.approx((0.375, 0.525))  # the per-cent bin's centre
    assert parse_where("<act_94><act_133>") == pytest.approx((94.5 / 256, 133.5 / 256))
    # The edges clip into range; a VLM's free answer that is not two numbers 0-99 is no position.
    assert format_where(np.array([-3.0, 96.0]), 96, "text") == "0 99"
    for bad in ("", "37", "37 52 1", "100 5", "-1 5", "left", "37, 52", "<act_3>", "<act_3><act_300>"):
        assert parse_where(bad) is None, bad
    with pytest.raises(ValueError, match="tokens, text"):
        format_where(uv, 96, "digits")


def test_text_scenes_ask_the_same_questions_and_answer_where_in_per_cent():
    from rosa.sim import make_env

    tokens = scene_questions("pick_place", 7, 96)
    text = scene_questions("pick_place", 7, 96, where_answer="text")
    assert np.array_equal(tokens[0]["image"], text[0]["image"])
    assert [q["question"] for q in text] == [q["question"] for q in tokens]
    env = make_env("pick_place", image_size=96)
    try:
        env.reset(seed=7)
        for t, q in zip(tokens, text, strict=True):
            assert "<act_" not in q["answer"]
            if q["kind"] != "where":
                assert q["answer"] == t["answer"]
                continue
            # The same object, its centre in per cent where the tokens form gives 256ths.
            bodies = [*env.object_poses(), *env.task.object_bodies()]
            body = next(b for b in bodies if where_question(env.task.object_word(b)) == q["question"])
            uv = env.project(np.asarray(env.sim.body_pos(body), dtype=np.float64)[None])[0]
            assert q["answer"] == f"{int(uv[0] / 96 * 100)} {int(uv[1] / 96 * 100)}"
            assert np.allclose(parse_where(q["answer"]), parse_where(t["answer"]), atol=0.01)
    finally:
        env.close()
    with pytest.raises(ValueError, match="tokens, text"):
        scene_questions("pick_place", 7, 96, where_answer="digits")


def test_where_answer_is_validated_and_enters_the_recipe_only_as_text():
    with pytest.raises(ValueError, match=r"PretrainConfig\.where_answer: expected one of tokens, text"):
        PretrainConfig(out="x", where_answer="digits")
    default = recipe_of(PretrainConfig(out="x"))
    assert "where_answer" not in default and "where_answer" not in PretrainConfig(out="x").data_plan(96)
    text = PretrainConfig(out="x", where_answer="text", arm_fraction=0.0)
    assert recipe_of(text) == {
        **{k: v for k, v in default.items() if k not in ("arm_fraction", "arm_near_fraction")},
        "where_answer": "text",
    }
    assert text.data_plan(96)["where_answer"] == "text" and "arm_fraction" not in text.data_plan(96)


def test_the_bundled_vlms_keep_their_recipes():
    """The tokens default stays out of the key, so the VLMs bundled before the field are still found."""
    from rosa.pretrain import BUNDLED_DIR, bundled_checkpoint

    xs = json.loads((BUNDLED_DIR / "xs" / "recipe.json").read_text())["recipe"]
    assert recipe_of(PretrainConfig(out="", seed=300000000)) == xs
    assert bundled_checkpoint(xs) == BUNDLED_DIR / "xs" / "final"
    # A text VLM is never the tokens one: the same recipe in text is the studies' arm-text start.
    assert bundled_checkpoint({**xs, "where_answer": "text"}) == BUNDLED_DIR / "xs-arm-text" / "final"


@pytest.mark.parametrize(("preset", "bundled"), [("xs", "xs-objects"), ("xs-vit", "xs-vit")])
def test_the_bundled_objects_vlm_is_found_by_its_recipe_and_points_in_text(preset, bundled):
    """``bundled/xs-objects`` (keypoint tower) and ``bundled/xs-vit`` (patch tokens): the xs recipe with the arm at
    home and text where answers."""
    from rosa.core import EVAL_SEED_START
    from rosa.policy import load_policy
    from rosa.pretrain import BUNDLED_DIR, bundled_checkpoint
    from rosa.train.where_eval import decode_text, grounding, where_answer_of

    cfg = PretrainConfig(out="", preset=preset, seed=300000000, arm_fraction=0.0, where_answer="text")
    ckpt = bundled_checkpoint(recipe_of(cfg))
    assert ckpt == BUNDLED_DIR / bundled / "final" and where_answer_of(ckpt) == "text"
    saved = json.loads((ckpt.parent / "pretrain_config.json").read_text())["config"]
    assert {k: saved[k] for k in ("arm_fraction", "where_answer", "seed")} == {
        "arm_fraction": 0.0,
        "where_answer": "text",
        "seed": 300000000,
    }
    pol = load_policy(ckpt)
    qs = [q for i in range(3) for q in scene_questions("pick_place", EVAL_SEED_START + i, 96)]
    where = [q for q in qs if q["kind"] == "where"]
    answers = decode_text(pol, [q["image"] for q in where], [q["question"] for q in where])
    assert all(parse_where(a) is not None and "<act_" not in a for a in answers), answers
    # It points at each object it was pretrained on, in digits (about 1 px on its validation scenes).
    assert all(
        r["grounded"] == 1.0 and r["unparsed"] == 0 and r["mean_px"] < 4 for r in grounding(ckpt, qs).values()
    )


def test_text_numbers_are_whole_tokens_and_leave_the_words_tokenised_as_before():
    from rosa.model.text import build_tiny_tokenizer, instruction_corpus
    from rosa.pretrain.vqa import WHERE_TEXT_CORPUS

    questions = [q["question"] for q in scene_questions("two_in_container", 3, 96)]
    words = instruction_corpus(questions)
    before = build_tiny_tokenizer(words)
    after = build_tiny_tokenizer(instruction_corpus([*questions, *WHERE_TEXT_CORPUS]))
    assert after.tokenize("37 52") == ["37", "Ġ52"] and after.tokenize("0 9") == ["0", "Ġ9"]
    assert all(len(after.tokenize(f"{i} {i}")) == 2 for i in range(100))
    assert all(after.tokenize(s) == before.tokenize(s) for s in words)  # the budget holds both


@pytest.fixture(scope="module")
def text_vlm(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny pretraining with text where answers and no posed arm."""
    from rosa.train.pretrain import pretrain

    out = tmp_path_factory.mktemp("text-vlm")
    cfg = PretrainConfig(
        out=str(out),
        scenes=4,
        epochs=1,
        batch_size=8,
        val_fraction=0.25,
        tower_steps=5,
        tower_batch_size=8,
        progress=False,
        arm_fraction=0.0,
        where_answer="text",
    )
    pretrain(cfg)
    return out


def test_a_text_pretraining_never_asks_about_the_robot_nor_answers_with_action_tokens(text_vlm: Path):
    from rosa.policy import load_policy
    from rosa.pretrain import load_vqa, where_rows

    meta = json.loads((text_vlm / "data" / "meta.json").read_text())
    assert meta["config"]["where_answer"] == "text" and "arm_fraction" not in meta["config"]
    data = load_vqa(text_vlm / "data", 0, 0.25)
    assert not any("<act_" in a for a in data.table.answers)
    assert not any(GRIPPER in q or "arm" in q.split() for q in data.table.instructions)
    assert all("/arm" not in k[2] for k in data.table.episode_keys)  # every scene with the arm at home
    rows, names, uv = where_rows(data, np.arange(len(data.table.answers)))
    assert len(rows) >= 8 and GRIPPER not in names
    for i, p in zip(rows, uv, strict=True):
        u, v = (int(x) for x in data.table.answers[i].split())
        assert np.allclose(
            p, [(u + 0.5) / 50 - 1, (v + 0.5) / 50 - 1]
        )  # the per-cent bin's centre in [-1, 1]
    # The checkpoint's tokenizer holds each number as one token, so "u v" is two answer tokens.
    tok = load_policy(text_vlm / "final").processor.tokenizer
    assert tok.tokenize("37 52") == ["37", "Ġ52"]
    where = json.loads((text_vlm / "where_error.json").read_text())["metrics"]
    assert where["val"]["n"] >= 1 and 0 <= where["val"]["unparsed"] <= where["val"]["n"]
    assert "val_gripper" not in where
    tower = json.loads((text_vlm / "tower_pretrain.json").read_text())["metrics"]
    assert tower["steps"] == 5 and tower["train_where"] >= 1  # phase 1 regressed the text answers' positions


def test_text_answers_are_decoded_freely_and_an_unparsable_one_is_a_miss(text_vlm, monkeypatch):
    from rosa.core import EVAL_SEED_START
    from rosa.policy import load_policy
    from rosa.train import where_eval as we
    from rosa.train.where_eval import decode_text, grounding, where_answer_of

    ckpt = text_vlm / "final"
    assert where_answer_of(ckpt) == "text" and where_answer_of(text_vlm) == "text"
    pol = load_policy(ckpt)
    qs = scene_questions("pick_place", EVAL_SEED_START, 96)  # the truth in tokens: either form parses
    where = [q for q in qs if q["kind"] == "where"]
    free = decode_text(pol, [q["image"] for q in where], [q["question"] for q in where])
    assert len(free) == len(where) and all(isinstance(a, str) for a in free)  # whatever it says, no crash
    g = grounding(ckpt, qs, policy=pol)
    assert sum(r["n"] for r in g.values()) == len(where)
    assert all(0 <= r["unparsed"] <= r["n"] for r in g.values())

    # One answer exactly right, one in action tokens, one garbage: only the first counts, the rest are misses.
    truth = [parse_where(q["answer"]) for q in where]
    fake = [f"{int(truth[0][0] * 100)} {int(truth[0][1] * 100)}", "<act_1><act_2>", "the plate"]
    monkeypatch.setattr(we, "decode_text", lambda pol, ims, qs, n: fake[: len(qs)])
    g = grounding(ckpt, where[:2] + [where[0] | {"scene": "other"}], policy=pol)
    name0 = where[0]["question"]
    hit = next(r for n, r in g.items() if where_question(n) == name0)
    assert hit["unparsed"] >= 1 and hit["mean_px"] is not None and hit["mean_px"] < 1.0
    assert sum(r["unparsed"] for r in g.values()) == 2
    assert sum(r["grounded"] * r["n"] for r in g.values()) == 1
    monkeypatch.setattr(we, "decode_text", lambda pol, ims, qs, n: ["nothing"] * len(qs))
    none = grounding(ckpt, where, policy=pol)
    assert all(r["grounded"] == 0 and r["mean_px"] is None and r["unparsed"] == r["n"] for r in none.values())


def test_where_pixel_error_counts_unparsed_answers_and_scores_the_rest(text_vlm, monkeypatch):
    from rosa.pretrain import load_vqa, where_rows
    from rosa.train import where_eval as we
    from rosa.train.where_eval import where_pixel_error

    data = load_vqa(text_vlm / "data", 0, 0.25)
    rows, _, _ = where_rows(data, np.arange(len(data.table.answers)))
    rows = rows[:3]
    answers = [data.table.answers[i] for i in rows]
    monkeypatch.setattr(we, "decode_text", lambda pol, ims, qs, n: [answers[0], "??", answers[2]][: len(qs)])
    r = where_pixel_error(text_vlm / "final", data, rows)
    assert (
        r["n"] == 3 and r["unparsed"] == 1 and r["mean_px"] == pytest.approx(0.0, abs=1e-4)
    )  # float32 truth
    monkeypatch.setattr(we, "decode_text", lambda pol, ims, qs, n: ["??"] * len(qs))
    r = where_pixel_error(text_vlm / "final", data, rows)
    assert r == {"n": 3, "mean_px": None, "median_px": None, "unparsed": 3}


def test_rosa_pretrain_takes_the_where_answer_form(tmp_path, monkeypatch):
    from typer.testing import CliRunner

    import rosa.train.pretrain as pre
    from rosa.cli.app import app

    seen = []
    monkeypatch.setattr(pre, "pretrain", lambda cfg: seen.append(cfg) or tmp_path / "final")
    r = CliRunner().invoke(app, ["pretrain", "--out", str(tmp_path), "--where-answer", "text"])
    assert r.exit_code == 0, r.output
    assert seen[0].where_answer == "text"
    r = CliRunner().invoke(app, ["pretrain", "--out", str(tmp_path)])
    assert r.exit_code == 0 and seen[1].where_answer == "tokens"
    r = CliRunner().invoke(app, ["pretrain", "--out", str(tmp_path), "--where-answer", "digits"])
    assert r.exit_code != 0 and "PretrainConfig.where_answer" in r.output and len(seen) == 2


@pytest.mark.parametrize(("preset", "bundled"), [("xs", "xs-arm-text"), ("xs-vit", "xs-vit-arm-text")])
def test_the_studies_arm_text_start_is_bundled_and_names_the_gripper_in_digits(tmp_path, preset, bundled):
    """``bundled/xs-arm-text`` and ``bundled/xs-vit-arm-text``: the start the pre-registered studies run from (the
    xs recipe with every where answer in text, the arm posed and asked about), found from an empty workspace without
    pretraining, so a fresh machine's study runs are keyed by the shipped VLM."""
    from dataclasses import replace

    from rosa.core import EVAL_SEED_START
    from rosa.experiments.confirmatory import config_of, experiment_for
    from rosa.policy import load_policy
    from rosa.pretrain import BUNDLED_DIR
    from rosa.train.where_eval import decode_text, where_answer_of

    cfg = replace(config_of("default"), start="arm-text", preset=preset)
    exp = experiment_for(cfg, "default", tmp_path / "results", 1, False)
    ckpt = exp.ws.pretrained(exp.pre, make=False)
    assert ckpt == BUNDLED_DIR / bundled / "final" and where_answer_of(ckpt) == "text"
    assert not (tmp_path / "results" / "work" / "pretrain").exists()  # nothing pretrained
    saved = json.loads((ckpt.parent / "pretrain_config.json").read_text())["config"]
    assert {k: saved[k] for k in ("arm_fraction", "where_answer", "seed")} == {
        "arm_fraction": 0.5,
        "where_answer": "text",
        "seed": 300000000,
    }
    assert "val_gripper" in json.loads((ckpt.parent / "where_error.json").read_text())["metrics"]
    # With the arm posed it says where the gripper is, in digits, never in action tokens (how near: where_error.json).
    qs = [q for i in range(4) for q in scene_questions("pick_place", EVAL_SEED_START + i, 96, pose_arm=True)]
    grip = [q for q in qs if q["kind"] == "where" and GRIPPER in q["question"]]
    answers = decode_text(load_policy(ckpt), [q["image"] for q in grip], [q["question"] for q in grip])
    assert len(grip) == 4 and all(parse_where(a) is not None and "<act_" not in a for a in answers), answers
