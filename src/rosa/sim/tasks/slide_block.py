"""slide_block: "slide the block to the {colour} target" (RLBench's slide_block_to_color_target).

A 5 cm cube and four flat coloured target squares (red, green, blue, yellow; 8 cm sides) lie on
the table. The block must be *pushed* onto the named square: the expert closes the gripper, lowers
it behind the block (opposite the target), pushes through the block's centre towards the target's
centre with the fingers' broad side, lifts, and repeats a corrective push (from the block's actual
position) while the block is more than 1.5 cm off the centre.

Variations: ``red``, ``green``, ``blue``, ``yellow`` (the target colour). Held-out variants
(split="unseen" only): ``distractors`` (two extra objects on the table, away from the push path)
and ``novel_block`` (a magenta puck instead of the cube).

Layout per seed: the block and the four squares at non-overlapping uniform positions in the
workspace (x in [0.35, 0.65], y in [-0.20, 0.20]); block yaw uniform; the squares keep yaw 0 but
their colours are shuffled over the four positions.

Success: the block's centre lies within the named square (in the square's frame), the block rests
on the table, the gripper is not holding it, and it was never lifted during the episode (sliding,
not pick-and-place; tracked across steps in the task state).
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from rosa.sim.tasks.base import FINGERTIP_BELOW_TCP, Task, register, sample_layout, top_down

COLOURS: dict[str, tuple[float, float, float]] = {
    "red": (0.85, 0.12, 0.12),
    "green": (0.15, 0.68, 0.22),
    "blue": (0.15, 0.32, 0.88),
    "yellow": (0.95, 0.85, 0.12),
}
BLOCK = "block"
BLOCK_HALF = 0.025
TARGET_HALF = 0.04
PUSH_Z = FINGERTIP_BELOW_TCP + 0.008  # TCP height while pushing: fingertips 8 mm above the table
PUSHER_HALF = 0.012  # closed fingers' half thickness along the push
ON_TARGET = 0.015  # the expert re-pushes while the block is further than this from the centre
BLOCK_TABLE_FRICTION = 0.3
LIFTED = 0.02  # block centre this much above its resting height counts as picked up
DISTRACTORS = {
    "mug": '<geom class="object" type="cylinder" size="0.028 0.035" pos="0 0 0.035" rgba="0.9 0.9 0.92 1"/>',
    "can": '<geom class="object" type="cylinder" size="0.022 0.045" pos="0 0 0.045" rgba="0.55 0.2 0.6 1"/>',
}


def _target_name(colour: str) -> str:
    return f"target_{colour}"


@register
class SlideBlock(Task):
    name = "slide_block"
    variations = tuple(COLOURS)
    unseen_variants = ("distractors", "novel_block")
    max_steps = 12
    templates = {
        "*": (
            "slide the block to the {colour} target",
            "push the block onto the {colour} square",
            "slide the block onto the {colour} target",
            "push the {block} to the {colour} area",
            "{block} to {colour} target",
        )
    }

    def __init__(self, variation: str, variant: str | None = None) -> None:
        super().__init__(variation, variant)
        self.lifted = False

    def scene_key(self):
        return self.variant  # the target colour is a per-seed rgba, not model content

    def scene(self):
        from rosa.sim.world import SceneXML

        if self.variant == "novel_block":
            block = f'<geom class="object" type="cylinder" name="{BLOCK}_geom" size="0.026 {BLOCK_HALF}" pos="0 0 {BLOCK_HALF}" rgba="0.85 0.2 0.75 1"/>'
        else:
            block = (
                f'<geom class="object" name="{BLOCK}_geom" type="box" size="{BLOCK_HALF} {BLOCK_HALF} {BLOCK_HALF}" '
                f'pos="0 0 {BLOCK_HALF}" rgba="0.3 0.3 0.32 1"/>'
            )
        parts = [f'<body name="{BLOCK}" pos="0 0 -1"><freejoint/>{block}</body>']
        # The squares are thin visual tiles on mocap bodies, moved per seed without recompiling.
        for c in COLOURS:
            parts.append(
                f'<body name="{_target_name(c)}" mocap="true" pos="0.5 0 0">'
                f'<geom name="{_target_name(c)}" class="visual" type="box" size="{TARGET_HALF} {TARGET_HALF} 0.0008" '
                f'pos="0 0 0.0008" rgba="1 1 1 1"/></body>'
            )
        if self.variant == "distractors":
            parts += [f'<body name="{n}" pos="0 0 -1"><freejoint/>{g}</body>' for n, g in DISTRACTORS.items()]
        # The block slides on low friction: with the table's own (1.0) a push at fingertip height
        # would tip the cube over its front edge instead of sliding it.
        pair = f'<pair geom1="{BLOCK}_geom" geom2="table" condim="3" friction="{BLOCK_TABLE_FRICTION} {BLOCK_TABLE_FRICTION}"/>'
        return SceneXML(worldbody="\n".join(parts), contact=pair)

    def object_bodies(self) -> tuple[str, ...]:
        extra = tuple(DISTRACTORS) if self.variant == "distractors" else ()
        return (BLOCK, *(_target_name(c) for c in COLOURS), *extra)

    def object_word(self, body: str) -> str:
        if body.startswith("target_"):  # "target_red" -> "red target", as the instructions say it
            return f"{body.removeprefix('target_')} target"
        if body == BLOCK:
            return self.words()["block"]  # the novel variant's puck is named as its instructions name it
        return super().object_word(body)

    def words(self) -> dict[str, str]:
        return {"colour": self.variation, "block": "puck" if self.variant == "novel_block" else "block"}

    def reset(self, sim, rng: np.random.Generator) -> None:
        self.lifted = False
        n_extra = len(DISTRACTORS) if self.variant == "distractors" else 0
        for _ in range(200):  # distractors must stay clear of the push corridor; resampling is deterministic
            xy = sample_layout(rng, [0.045] + [TARGET_HALF * 1.42] * 4 + [0.035] * n_extra, gap=0.015)
            order = rng.permutation(len(COLOURS))
            colours = [list(COLOURS)[i] for i in order]
            target_xy = xy[1 + colours.index(self.variation)]
            d = (target_xy - xy[0]) / max(float(np.linalg.norm(target_xy - xy[0])), 1e-9)
            if all(_segment_distance(p, xy[0] - 0.07 * d, target_xy) > 0.075 for p in xy[5:]):
                break
        else:
            raise ValueError(
                "slide_block: could not keep the distractors clear of the push path in 200 layouts"
            )
        sim.set_free_pose(BLOCK, [xy[0][0], xy[0][1], 0.0005], yaw=float(rng.uniform(-np.pi, np.pi)))
        for c, p in zip(colours, xy[1:5], strict=True):
            mid = sim.model.body_mocapid[sim.body_id(_target_name(c))]
            sim.data.mocap_pos[mid] = [p[0], p[1], 0.0]
            sim.set_rgba(_target_name(c), (*COLOURS[c], 1.0))
        for name, p in zip(DISTRACTORS, xy[5:], strict=False):
            sim.set_free_pose(name, [p[0], p[1], 0.0005], yaw=float(rng.uniform(-np.pi, np.pi)))

    def _offset(self, sim) -> np.ndarray:
        """Block centre relative to the named square's centre, in the square's frame (yaw 0)."""
        return (sim.body_pos(BLOCK) - sim.body_pos(_target_name(self.variation)))[:2]

    def success(self, sim) -> bool:
        # Height of the block's centre above its resting height (the same whichever face it rests on).
        z = float(sim.data.geom_xpos[sim.geom_id(f"{BLOCK}_geom")][2]) - BLOCK_HALF
        self.lifted = self.lifted or z > LIFTED
        on = bool(np.all(np.abs(self._offset(sim)) < TARGET_HALF))
        return on and not self.lifted and z < 0.005 and not sim.grasped(BLOCK)

    def expert(self, sim) -> Iterator[np.ndarray]:
        for _ in range(3):  # one push, then up to two corrections
            block = sim.body_pos(BLOCK)[:2]
            goal = sim.body_pos(_target_name(self.variation))[:2]
            off = goal - block
            dist = float(np.linalg.norm(off))
            if dist < ON_TARGET:
                return
            d = off / dist
            # Fingers' broad side faces the push: the finger line (tool y) is perpendicular to d.
            yaw = float(np.arctan2(d[1], d[0]))
            behind = block - d * (BLOCK_HALF * 1.3 + PUSHER_HALF + 0.02)
            end = goal - d * (BLOCK_HALF + PUSHER_HALF)
            yield top_down([*behind, PUSH_Z + 0.08], yaw, 0.0)
            yield top_down([*behind, PUSH_Z], yaw, 0.0)
            yield top_down([*end, PUSH_Z], yaw, 0.0)
            yield top_down([*end, PUSH_Z + 0.08], yaw, 0.0)


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """Distance from point ``p`` to the segment ``a``-``b`` (all 2-D)."""
    ab = b - a
    t = float(np.clip(np.dot(p - a, ab) / max(float(np.dot(ab, ab)), 1e-12), 0.0, 1.0))
    return float(np.linalg.norm(p - (a + t * ab)))
