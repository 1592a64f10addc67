"""The VQA pretraining stage: deterministic scene questions without robot state, a checkpoint that fine-tunes."""

from __future__ import annotations

import dataclasses
import json

import datasets
import numpy as np
import pytest

from rosa.pretrain import PretrainConfig, generate_vqa, scene_questions
from rosa.train.pretrain import pretrain


def test_scene_questions_are_deterministic_and_hold_no_robot_state():
    a = scene_questions("pick_place", 7, 96)
    b = scene_questions("pick_place", 7, 96)
    assert [(q["question"], q["answer"]) for q in a] == [(q["question"], q["answer"]) for q in b]
    assert np.array_equal(a[0]["image"], b[0]["image"])
    kinds = {q["kind"] for q in a}
    assert {"objects", "colour", "where", "side"} <= kinds
    assert set(a[0]) == {"image", "question", "answer", "kind", "task", "scene"}  # no target, no state
    for q in a:
        assert "state" not in q["question"] and "gripper" not in q["question"]
        if q["kind"] == "where":
            bins = [int(t) for t in q["answer"].replace("<act_", " ").replace(">", " ").split()]
            assert len(bins) == 2 and all(0 <= v < 256 for v in bins)
    c = scene_questions("pick_place", 8, 96)
    assert [q["answer"] for q in c] != [q["answer"] for q in a]


def test_scenes_without_free_objects_ask_about_what_a_policy_must_see_in_the_instructions_words():
    """slide_block's coloured targets are mocap tiles and open_drawer's drawers hang on slide joints: neither is a
    free body, and a VLM captioning free bodies only never localised them."""
    from rosa.pretrain import where_question
    from rosa.sim import make_env

    qs = scene_questions("slide_block", 7, 96)
    where = {q["question"]: q["answer"] for q in qs if q["kind"] == "where"}
    env = make_env("slide_block", image_size=96)
    try:
        env.reset(seed=7)
        for colour in ("red", "green", "blue", "yellow"):
            assert env.task.object_word(f"target_{colour}") == f"{colour} target"
            uv = env.project(np.asarray(env.sim.body_pos(f"target_{colour}"), dtype=np.float64)[None])[0]
            assert (
                where[where_question(f"{colour} target")]
                == f"<act_{int(uv[0] / 96 * 256)}><act_{int(uv[1] / 96 * 256)}>"
            )
    finally:
        env.close()
    assert where_question("block") in where and not any("_" in q for q in where)
    drawers = {q["question"] for q in scene_questions("open_drawer", 7, 96) if q["kind"] == "where"}
    assert {where_question(f"{d} drawer") for d in ("top", "middle", "bottom")} <= drawers


def test_the_task_list_is_part_of_the_recipe_and_old_recipes_keep_their_key():
    from rosa.pretrain import EVERY_TASK, VQA_TASKS, recipe_of

    assert set(EVERY_TASK) >= {"pick_place", "slide_block", "open_drawer"} and set(VQA_TASKS) < set(
        EVERY_TASK
    )
    default = recipe_of(PretrainConfig(out="x"))
    assert "tasks" not in default  # the bundled VLM's recipe, from before the field
    every = recipe_of(PretrainConfig(out="x", tasks=EVERY_TASK))
    assert every["tasks"] == list(EVERY_TASK) and {k: v for k, v in every.items() if k != "tasks"} == default
    plan = PretrainConfig(out="x", tasks=["slide_block"]).data_plan(96)
    assert plan["tasks"] == ["slide_block"]


def test_near_object_poses_put_the_gripper_just_above_a_scene_object_and_keep_old_recipes():
    from rosa.pretrain import GRIPPER, NEAR_HEIGHT, recipe_of, where_question
    from rosa.pretrain.vqa import _arm_near
    from rosa.sim import make_env

    def where(qa, name):
        return next(q for q in qa if q["question"] == where_question(name))

    def px_from_bodies(qa, env) -> float:
        """Image distance of the gripper answer from the nearest body's near column (the heights posed above it)."""
        g = [int(t) for t in where(qa, GRIPPER)["answer"].replace("<act_", " ").replace(">", " ").split()]
        uv = np.array(g) / 256 * 96
        out = np.inf
        for body in dict.fromkeys([*env.object_poses(), *env.task.object_bodies()]):
            p = np.asarray(env.sim.body_pos(body), dtype=np.float64)
            col = np.array([p + [0, 0, h] for h in np.linspace(*NEAR_HEIGHT, 9)])
            out = min(out, float(np.min(np.linalg.norm(env.project(col) - uv, axis=1))))
        return out

    env = make_env("pick_place", image_size=96)
    dist = {True: [], False: []}
    try:
        for seed in range(7, 13):
            anywhere = scene_questions("pick_place", seed, 96, pose_arm=True)
            near = scene_questions("pick_place", seed, 96, pose_arm=True, near=True)
            again = scene_questions("pick_place", seed, 96, pose_arm=True, near=True)
            assert [(q["question"], q["answer"]) for q in near] == [
                (q["question"], q["answer"]) for q in again
            ]
            assert np.array_equal(near[0]["image"], again[0]["image"])
            assert near[0]["scene"].endswith("/arm-near") and anywhere[0]["scene"].endswith("/arm")
            # the same questions: only the arm's pose differs
            assert [q["question"] for q in near] == [q["question"] for q in anywhere]
            env.reset(seed=seed)
            dist[True].append(px_from_bodies(near, env))
            dist[False].append(px_from_bodies(anywhere, env))
    finally:
        env.close()
    # Measured on seeds 7-16: near 0.3-5.0 px (the 1.5 cm horizontal jitter), anywhere 1.3-42 px, mean 22.
    assert max(dist[True]) < 8.0 and np.mean(dist[True]) < np.mean(dist[False]) / 3, dist
    share = np.mean([_arm_near(0, i, 0.5) for i in range(400)])
    assert 0.4 < share < 0.6 and not any(_arm_near(0, i, 0.0) for i in range(50))
    # At 0, or with no posed scenes to place, the recipe and the data plan are the earlier ones, so earlier VLMs
    # (the previous bundled one: --arm-near-fraction 0; the one before: --arm-fraction 0) keep their key.
    for off in (PretrainConfig(out="x", arm_near_fraction=0.0), PretrainConfig(out="x", arm_fraction=0.0)):
        assert "arm_near_fraction" not in recipe_of(off) and "arm_near_fraction" not in off.data_plan(96)
    assert "arm_fraction" not in recipe_of(PretrainConfig(out="x", arm_fraction=0.0))
    assert recipe_of(PretrainConfig(out="x"))["arm_near_fraction"] == 0.5  # the default, the bundled VLM's
    assert PretrainConfig(out="x").data_plan(96)["arm_near_fraction"] == 0.5


def test_posed_arm_scenes_ask_where_the_gripper_is_in_the_image():
    from rosa.pretrain import GRIPPER, where_question
    from rosa.pretrain.vqa import _arm_posed

    at_home = scene_questions("pick_place", 7, 96)
    a = scene_questions("pick_place", 7, 96, pose_arm=True)
    b = scene_questions("pick_place", 7, 96, pose_arm=True)
    assert [(q["question"], q["answer"]) for q in a] == [(q["question"], q["answer"]) for q in b]
    assert not np.array_equal(a[0]["image"], at_home[0]["image"])  # the arm moved into another pose
    grip = [q for q in a if q["question"] == where_question(GRIPPER)]
    assert len(grip) == 1 and grip[0]["kind"] == "where"
    # The answer is the posed gripper's image position: not where the gripper stands at home, and another
    # scene poses it elsewhere.
    from rosa.sim import make_env

    env = make_env("pick_place", image_size=96)
    try:
        env.reset(seed=7)
        home_uv = env.project(np.asarray(env.robot_state().pose[:3], dtype=np.float64)[None])[0]
    finally:
        env.close()
    home = f"<act_{int(home_uv[0] / 96 * 256)}><act_{int(home_uv[1] / 96 * 256)}>"
    other = [
        q for q in scene_questions("pick_place", 8, 96, pose_arm=True) if q["question"] == grip[0]["question"]
    ]
    assert grip[0]["answer"] != home and other and other[0]["answer"] != grip[0]["answer"]
    assert all("state" not in q["question"] for q in a)
    # The same objects are asked about as at home: only the arm differs.
    assert sorted(q["question"] for q in a if q["question"] != grip[0]["question"]) == sorted(
        q["question"] for q in at_home
    )
    share = np.mean([_arm_posed(0, i, 0.5) for i in range(400)])
    assert 0.4 < share < 0.6 and not any(_arm_posed(0, i, 0.0) for i in range(50))


def test_pretrain_then_fine_tune_from_it(tmp_path):
    from rosa.data.store import bounds_of, write_dataset
    from rosa.train import TrainConfig, train
    from tests.train.test_loop import _samples  # the shared synthetic-data helper

    out = tmp_path / "pre"
    # A few phase-1 tower steps keep both phases in the path (phase 1 itself is tested below).
    cfg = PretrainConfig(
        out=str(out),
        scenes=4,
        max_steps=3,
        batch_size=8,
        val_fraction=0.25,
        tower_steps=5,
        tower_batch_size=8,
        progress=False,
    )
    ckpt = pretrain(cfg)
    assert (ckpt / "model.safetensors").is_file() and (ckpt / "rosa_processor.json").is_file()
    meta = json.loads((out / "data" / "meta.json").read_text())
    assert meta["format"] == "rosa-vqa" and meta["counts"]["scenes"] == 4
    ds = datasets.load_from_disk(str(out / "data" / "data"))
    assert "target" not in ds.column_names and len(ds) == meta["counts"]["num_samples"]
    # Regenerating with the same plan reuses the data; a different plan is refused.
    assert generate_vqa(out / "data", cfg.data_plan(96), progress=False) == out / "data"
    with pytest.raises(ValueError, match="another config"):
        generate_vqa(out / "data", {**cfg.data_plan(96), "seed": 1}, progress=False)
    val = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines() if '"event": "val"' in x]
    assert "vqa/token_acc" in val[-1]

    write_dataset(_samples(16, "action", 0), tmp_path / "actions")
    run = train(
        TrainConfig(
            data=(str(tmp_path / "actions"),),
            out=str(tmp_path / "ft"),
            init=str(out),
            max_steps=2,
            batch_size=4,
            val_fraction=0.25,
            progress=False,
        )
    )
    tc = json.loads((run / "train_config.json").read_text())
    assert tc["resolved"]["model"]["init"] == str(ckpt)
    from rosa.policy import load_policy

    pol = load_policy(run)
    # The run's bounds (the demos' range plus the feasible-space margin), not pretrain's.
    from rosa.core import FEASIBLE_MARGIN

    assert pol.processor.bounds.low == bounds_of(tmp_path / "actions").widen(*FEASIBLE_MARGIN).low
    assert pol.predict(_samples(1, "action", 3)[0].image, "pick up the red cube").shape == (7,)


@pytest.mark.parametrize("preset", ["xs", "xs-clip"])  # a keypoint tower and a patch-token ViT
def test_phase_one_trains_the_tower_that_the_vla_starts_from(preset, tmp_path):
    import torch

    from rosa.pretrain import load_vqa, where_rows
    from rosa.pretrain.adapter import VQAAdapter
    from rosa.train import TrainConfig

    cfg = PretrainConfig(out=str(tmp_path), scenes=4, tower_steps=25, tower_batch_size=8, progress=False)
    data_dir = generate_vqa(tmp_path / "data", cfg.data_plan(96), progress=False)
    data = load_vqa(data_dir, cfg.seed, val_fraction=0.25)
    rows, names, uv = where_rows(data, data.train_actions)
    assert len(rows) > 0 and len(names) == len(rows) and uv.shape == (len(rows), 2)
    assert np.all(np.abs(uv) <= 1)
    tcfg = TrainConfig(data=(str(data_dir),), out=str(tmp_path), preset=preset, progress=False)

    torch.manual_seed(0)
    fresh, _, _ = VQAAdapter(data.table.instructions, data.table.answers).build(tcfg, data)
    torch.manual_seed(0)
    adapter = VQAAdapter(data.table.instructions, data.table.answers, cfg)
    model, _, info = adapter.build(tcfg, data)
    m = info["tower_pretrain"]
    assert m["steps"] == 25 and m["last_loss"] < m["first_loss"]  # the regression learns on its data
    assert json.loads((tmp_path / "tower_pretrain.json").read_text())["metrics"]["steps"] == 25
    tower = model.model.vision_tower.state_dict()
    init = fresh.model.vision_tower.state_dict()
    # The LLaVA starts phase 2 from the phase-1 tower, which is not the random init.
    assert all(torch.equal(tower[k], adapter.tower_state[k]) for k in tower)
    assert any(not torch.equal(tower[k], init[k]) for k in tower if tower[k].is_floating_point())
    # ...and only the tower was touched: the LM matches a build without phase 1.
    lm, lm0 = model.model.language_model.state_dict(), fresh.model.language_model.state_dict()
    assert all(torch.equal(lm[k], lm0[k]) for k in lm)


def test_attend_readout_answers_with_a_keypoint_of_the_tower():
    """The phase-1 head points at the tower's own keypoints: its answer is a convex combination of
    them, so a keypoint must sit on the named object (what makes the tokens readable by the LM)."""
    import torch

    from rosa.model.tower import KeypointVisionConfig, KeypointVisionModel
    from rosa.pretrain import TowerRegressor

    torch.manual_seed(0)
    tower = KeypointVisionModel(
        KeypointVisionConfig(image_size=32, channels=(8, 8), strides=(2, 1), num_keypoints=4, hidden_size=16)
    )
    net = TowerRegressor(tower, ["bowl", "plate"])
    pix = torch.randn(3, 3, 32, 32)
    uv = net(pix, ["bowl", "plate", "bowl"])
    xy, _ = tower.keypoints(pix)
    assert uv.shape == (3, 2)
    lo, hi = xy.min(1).values, xy.max(1).values
    assert torch.all(uv >= lo - 1e-6) and torch.all(uv <= hi + 1e-6)


def _tiny_vit(image_size: int = 32, patch: int = 8):
    from transformers import CLIPVisionConfig, CLIPVisionModel

    cfg = CLIPVisionConfig(
        image_size=image_size, patch_size=patch, hidden_size=32, num_hidden_layers=2, num_attention_heads=2,
        intermediate_size=64,
    )  # fmt: skip
    return CLIPVisionModel(cfg)


def test_the_patch_head_reads_llavas_own_patch_tokens_and_answers_inside_the_image():
    """The ViT's phase-1 head attends over the tokens LLaVA hands its projector (the chosen hidden layer, CLS
    dropped), and answers with a point of the patch grid moved at most half a patch."""
    import torch

    from rosa.pretrain.tower_phase import PatchRegressor, regressor_for

    torch.manual_seed(0)
    tower = _tiny_vit()
    net = regressor_for(tower, ["bowl", "plate"], feature_layer=-2, strategy="default")
    assert isinstance(net, PatchRegressor)
    pix = torch.randn(3, 3, 32, 32)
    tokens = net.patch_tokens(pix)
    hidden = tower(pixel_values=pix, output_hidden_states=True).hidden_states
    assert tokens.shape == (3, 16, 32) and torch.equal(tokens, hidden[-2][:, 1:])
    uv = net(pix, ["bowl", "plate", "bowl"])
    assert uv.shape == (3, 2) and torch.all(uv.abs() <= 1)
    with pytest.raises(ValueError, match="strategy"):
        PatchRegressor(tower, ["bowl"], -1, "cls")


def test_the_patch_head_learns_where_a_square_is_in_the_image():
    """Learnable, and the patch order is the ViT's: a bright square is localised to under a patch. A transposed
    grid (x for y) could not get below half the image, since the offsets move a point by at most half a patch."""
    import torch

    from rosa.pretrain.tower_phase import PatchRegressor

    torch.manual_seed(0)
    gen = torch.Generator().manual_seed(1)
    net = PatchRegressor(_tiny_vit(), ["square"], -1, "default")
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)

    def batch(n: int) -> tuple[torch.Tensor, torch.Tensor]:
        corner = torch.randint(0, 28, (n, 2), generator=gen)  # (x, y) of a 4 px square
        pix = torch.full((n, 3, 32, 32), -1.0)
        for i, (x, y) in enumerate(corner.tolist()):
            pix[i, :, y : y + 4, x : x + 4] = 1.0
        return pix, (corner.float() + 2) / 32 * 2 - 1

    for _ in range(300):
        pix, uv = batch(32)
        loss = torch.nn.functional.mse_loss(net(pix, ["square"] * 32), uv)
        opt.zero_grad()
        loss.backward()
        opt.step()
    pix, uv = batch(64)
    with torch.no_grad():
        err_px = ((net(pix, ["square"] * 64) - uv).norm(dim=1) * 16).mean()
    assert err_px < 4.0  # pixels; a patch is 8


def test_bundled_vlm_is_the_one_the_default_demo_asks_for(tmp_path):
    """The shipped xs VLM was made by exactly the recipe the workspace computes for the default PretrainSpec,
    so `rosa demo` reuses it instead of pretraining for ~30 minutes; it loads as a policy."""
    from rosa.experiments.demo import DemoConfig
    from rosa.experiments.harness.runner import PretrainSpec, Workspace
    from rosa.policy import load_policy
    from rosa.pretrain import bundled_checkpoint, recipe_of

    d = DemoConfig()  # what `rosa demo` asks for, spelled as run_demo spells it
    spec = PretrainSpec(d.preset, d.pretrain_scenes, d.pretrain_epochs, d.seed, d.pretrain_tower_steps)
    cfg = Workspace(tmp_path, progress=False).pretrain_config(spec)
    ckpt = bundled_checkpoint(recipe_of(cfg))
    assert Workspace(tmp_path, progress=False).pretrained(spec) == ckpt  # reused, nothing built
    assert ckpt is not None and (ckpt / "model.safetensors").is_file()
    pol = load_policy(ckpt)
    a = pol.predict(np.zeros((96, 96, 3), dtype=np.uint8), "where is the plate in the image?")
    assert a.shape == (7,) and np.all(np.isfinite(a))
    # Any other recipe never reuses it.
    assert bundled_checkpoint(recipe_of(dataclasses.replace(cfg, epochs=cfg.epochs + 1))) is None
    assert bundled_checkpoint({**recipe_of(cfg), "preset": "s"}) is None


def test_a_second_bundled_vlm_of_a_preset_is_found_by_its_recipe(tmp_path, monkeypatch):
    import json

    from rosa.pretrain import bundled

    for name, recipe in (("xs", {"preset": "xs", "epochs": 8}), ("xs-wide", {"preset": "xs", "epochs": 9})):
        (tmp_path / name / "final").mkdir(parents=True)
        (tmp_path / name / "final" / "model.safetensors").write_bytes(b"x")
        (tmp_path / name / "recipe.json").write_text(json.dumps({"recipe": recipe}))
    monkeypatch.setattr(bundled, "BUNDLED_DIR", tmp_path)
    assert bundled.bundled_checkpoint({"preset": "xs", "epochs": 8}) == tmp_path / "xs" / "final"
    assert bundled.bundled_checkpoint({"preset": "xs", "epochs": 9}) == tmp_path / "xs-wide" / "final"
    assert bundled.bundled_checkpoint({"preset": "xs", "epochs": 7}) is None


@pytest.mark.parametrize(
    "field,value",
    [
        ("scenes", 0),
        ("epochs", 0),
        ("lr", 0.0),
        ("tower_steps", -1),
        ("arm_fraction", 1.5),
        ("arm_near_fraction", -0.1),
        ("unseen_fraction", 1.01),
        ("tasks", ()),
        ("tasks", ("pick_place", "fly")),
    ],
)
def test_bad_pretrain_config_is_refused_by_name(field, value):
    with pytest.raises(ValueError, match=f"PretrainConfig.{field}"):
        PretrainConfig(out="x", **{field: value})


def test_rosa_pretrain_takes_a_task_list_and_names_a_bad_one(tmp_path, monkeypatch):
    from typer.testing import CliRunner

    import rosa.pretrain as pre
    import rosa.train.pretrain as run
    from rosa.cli.app import app

    seen = []
    monkeypatch.setattr(run, "pretrain", lambda cfg: seen.append(cfg) or tmp_path / "final")
    r = CliRunner().invoke(app, ["pretrain", "--out", str(tmp_path), "--tasks", "slide_block, open_drawer"])
    assert r.exit_code == 0, r.output
    assert seen[0].tasks == ("slide_block", "open_drawer")
    r = CliRunner().invoke(app, ["pretrain", "--out", str(tmp_path), "--tasks", "all"])
    assert r.exit_code == 0 and seen[1].tasks == pre.EVERY_TASK
    r = CliRunner().invoke(app, ["pretrain", "--out", str(tmp_path), "--tasks", "pick_place,fly"])
    assert r.exit_code != 0 and "PretrainConfig.tasks" in r.output and "fly" in r.output
    assert len(seen) == 2
    r = CliRunner().invoke(app, ["pretrain", "--out", str(tmp_path), "--unseen-fraction", "0.25"])
    assert r.exit_code == 0 and seen[2].unseen_fraction == 0.25


def test_held_out_variant_scenes_caption_the_objects_the_demos_never_show_and_old_recipes_keep_their_key():
    from rosa.pretrain import recipe_of
    from rosa.pretrain.vqa import scene_variant

    seen = scene_questions("pick_place", 7, 96)
    cube = scene_questions("pick_place", 7, 96, variant="unseen_both")
    names = lambda qs: next(q["answer"] for q in qs if q["kind"] == "objects")  # noqa: E731
    assert "cube" not in names(seen) and "box" not in names(seen)
    assert names(cube) == "the box and the cube"
    assert {"where is the cube in the image?", "what colour is the box?"} <= {q["question"] for q in cube}
    assert all(q["scene"] == "pick_place/seed7/unseen_both" for q in cube)
    puck = scene_questions("slide_block", 7, 96, variant="novel_block")
    assert any("puck" in q["question"] for q in puck)
    # Each variant equally often among a fraction of the scenes; none without the option or without variants.
    drawn = [scene_variant("pick_place", 0, i, 0.5) for i in range(2000)]
    held = [v for v in drawn if v is not None]
    assert 0.45 < len(held) / len(drawn) < 0.55
    assert set(held) == {"unseen_object", "unseen_container", "unseen_both", "distractors"}
    assert min(held.count(v) for v in set(held)) > 200
    assert all(scene_variant("pick_place", 0, i, 0.0) is None for i in range(100))
    assert all(scene_variant("open_drawer", 0, i, 1.0) is None for i in range(100))
    # Absent at 0: the bundled VLM's recipe and every earlier VQA set keep their key.
    assert "unseen_fraction" not in recipe_of(PretrainConfig(out="x"))
    assert "unseen_fraction" not in PretrainConfig(out="x").data_plan(96)
    wide = PretrainConfig(out="x", unseen_fraction=0.3)
    assert recipe_of(wide)["unseen_fraction"] == 0.3 and wide.data_plan(96)["unseen_fraction"] == 0.3


def test_grounding_scores_the_vlms_own_where_answers_per_object_name():
    from rosa.core import EVAL_SEED_START
    from rosa.pretrain import BUNDLED_DIR
    from rosa.train.where_eval import grounding

    vlm = BUNDLED_DIR / "xs" / "final"
    qs = [q for i in range(3) for q in scene_questions("pick_place", EVAL_SEED_START + i, 96)]
    held = [
        q
        for i in range(3)
        for q in scene_questions("pick_place", EVAL_SEED_START + i, 96, variant="unseen_both")
    ]
    seen, unseen = grounding(vlm, qs), grounding(vlm, held)
    assert sum(r["n"] for r in seen.values()) == sum(q["kind"] == "where" for q in qs) == 6
    assert set(unseen) == {"box", "cube"} and unseen["cube"]["n"] == 3
    # The bundled VLM was pretrained on these objects (1-2 px on its validation scenes): it points at each.
    assert all(r["grounded"] == 1.0 and r["mean_px"] < 4 for r in seen.values())
    # Scored against the scene's other objects: with the two objects' true places swapped, the same answers
    # point at the other object, and none is grounded.
    a, b = (q for q in qs[:6] if q["kind"] == "where" and q["scene"] == qs[0]["scene"])
    swapped = grounding(vlm, [a | {"answer": b["answer"]}, b | {"answer": a["answer"]}])
    assert all(r["grounded"] == 0.0 for r in swapped.values())


def test_a_resumed_pretraining_does_not_redo_phase_one(tmp_path):
    # A killed run resumes past phase 1 (the trainer then loads every weight from its resume state), so phase 1's
    # recorded metrics are reused; without a resume position, or with an unreadable record, phase 1 runs.
    import torch

    from rosa.pretrain import load_vqa
    from rosa.pretrain.adapter import RESUME_POSITION, VQAAdapter
    from rosa.train import TrainConfig
    from rosa.train.run_dir import RESUME_DIR

    assert RESUME_POSITION[0] == RESUME_DIR
    cfg = PretrainConfig(out=str(tmp_path), scenes=4, tower_steps=5, tower_batch_size=8, progress=False)
    data_dir = generate_vqa(tmp_path / "data", cfg.data_plan(96), progress=False)
    data = load_vqa(data_dir, cfg.seed, val_fraction=0.25)
    tcfg = TrainConfig(data=(str(data_dir),), out=str(tmp_path), preset="xs", progress=False)
    recorded = {"steps": 5, "first_loss": 1.0, "last_loss": 0.5}
    (tmp_path / "tower_pretrain.json").write_text(json.dumps({"metrics": recorded}))
    (tmp_path / "resume").mkdir()
    (tmp_path / "resume" / "trainer_state.json").write_text("{}")
    torch.manual_seed(0)
    resumed = VQAAdapter(data.table.instructions, data.table.answers, cfg)
    _, _, info = resumed.build(tcfg, data)
    assert info["tower_pretrain"] == recorded and resumed.tower_state is None
    for damage in ("not json", json.dumps({"no": "metrics"})):
        (tmp_path / "tower_pretrain.json").write_text(damage)
        again = VQAAdapter(data.table.instructions, data.table.answers, cfg)
        assert again.build(tcfg, data)[2]["tower_pretrain"]["steps"] == 5 and again.tower_state is not None
    (tmp_path / "resume" / "trainer_state.json").unlink()
    fresh = VQAAdapter(data.table.instructions, data.table.answers, cfg)
    assert fresh.build(tcfg, data)[2]["tower_pretrain"] != recorded and fresh.tower_state is not None
