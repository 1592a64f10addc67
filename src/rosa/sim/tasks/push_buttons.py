"""push_buttons: "push the red button, then the green button" (RLBench's push_buttons).

Three round push buttons stand on the table, each a grey housing with a coloured cap on a vertical
``slide`` joint. The caps *latch*: a gravity-compensated cap with dry friction on its joint stays
down when pressed, 1.5 cm lower and just proud of its housing, so which buttons are done stays
visible in the image (a policy without memory can see its progress). A cap counts as pressed
once it is :data:`PRESSED` below its rest height.

Variations: every ordered sequence of 1 to 3 distinct colours from red, green, blue, yellow,
named by joining them with "_" (``red``, ``red_green``, ``blue_yellow_red``, ...; 40 in all). The
three buttons take the named colours plus random others from the same four. Held-out variant
(split="unseen" only): ``distractor_button``, a fourth button in an unseen colour (purple).

Layout per seed: button centres at non-overlapping uniform positions in the workspace (x in
[0.35, 0.65], y in [-0.20, 0.20]) at least 3 cm apart rim to rim; colours shuffled over them.

Press order is tracked in the task state: :meth:`PushButtons.update` records newly pressed caps
each time the env evaluates success (after every keyframe move) and before every expert move. A
press is therefore registered at the end of the move that made it; caps pressed within the same
move are recorded in colour order. Success: the recorded presses equal the instruction's sequence
exactly (no other button pressed) and the fingers are not on a cap.
"""

from __future__ import annotations

from collections.abc import Iterator
from itertools import permutations

import numpy as np

from rosa.sim.tasks.base import FINGERTIP_BELOW_TCP, Task, register, sample_layout, top_down

COLOURS: dict[str, tuple[float, float, float]] = {
    "red": (0.85, 0.12, 0.12),
    "green": (0.15, 0.68, 0.22),
    "blue": (0.15, 0.32, 0.88),
    "yellow": (0.95, 0.85, 0.12),
}
UNSEEN_COLOURS: dict[str, tuple[float, float, float]] = {"purple": (0.55, 0.2, 0.75)}
N_BUTTONS = 3
HOUSING_R, HOUSING_H = 0.032, 0.026
CAP_R, CAP_HALF = 0.022, 0.01
TRAVEL = 0.015  # cap travel
CAP_TOP = HOUSING_H + 0.003 + TRAVEL  # rest height of the cap top; pressed, it stands 3 mm proud
PRESSED = 0.009  # depth at which a press registers
SEPARATOR = "_"


def _sequences() -> tuple[str, ...]:
    out: list[str] = []
    for n in (1, 2, 3):
        out += [SEPARATOR.join(p) for p in permutations(COLOURS, n)]
    return tuple(out)


def button_xml(k: int) -> str:
    """Button ``k``: a mocap housing (placed per seed) with the cap on a latching slide joint.

    The cap is gravity-compensated and its joint has dry friction, so it stays wherever the
    fingers leave it (dry friction alone creeps under a light body's weight in MuJoCo's soft model).
    """
    z_cap = CAP_TOP - CAP_HALF
    return (
        f'<body name="button{k}" mocap="true" pos="0.5 0 0">'
        f'<geom class="fixture" type="cylinder" size="{HOUSING_R} {HOUSING_H / 2}" pos="0 0 {HOUSING_H / 2}" '
        f'rgba="0.35 0.35 0.38 1"/>'
        f'<body name="button{k}_cap" pos="0 0 {z_cap}" gravcomp="1">'
        f'<joint name="button{k}_press" type="slide" axis="0 0 1" range="{-TRAVEL} 0" frictionloss="0.5" damping="2" '
        f'armature="0.01"/>'
        f'<geom name="button{k}_cap" class="object" type="cylinder" size="{CAP_R} {CAP_HALF}" rgba="1 1 1 1" '
        f'density="400"/>'
        f"</body></body>"
    )


@register
class PushButtons(Task):
    name = "push_buttons"
    variations = _sequences()
    unseen_variants = ("distractor_button",)
    max_steps = 12
    templates = {
        v: (
            (
                "push the {seq_the_button}",
                "press the {seq_the_button}",
                "push {seq_plain}",
                "press the buttons in this order: {seq_list}",
                "buttons: {seq_plain}",
            )
            if SEPARATOR in v
            else (
                "push the {seq_the_button}",
                "press the {seq_the_button}",
                "push the {seq_plain} one",
                "press the button that is {seq_plain}",
                "{seq_plain} button",
            )
        )
        for v in _sequences()
    }

    def __init__(self, variation: str, variant: str | None = None) -> None:
        super().__init__(variation, variant)
        self.sequence: tuple[str, ...] = tuple(variation.split(SEPARATOR))
        self.n_buttons = N_BUTTONS + (1 if variant == "distractor_button" else 0)
        self.colours: list[str] = []  # colour of button k, set in reset
        self.pressed: list[str] = []  # colours in the order their presses were registered

    def scene_key(self):
        return self.n_buttons

    def scene(self):
        from rosa.sim.world import SceneXML

        return SceneXML(worldbody="\n".join(button_xml(k) for k in range(self.n_buttons)))

    def object_bodies(self) -> tuple[str, ...]:
        return tuple(f"button{k}" for k in range(self.n_buttons))

    def words(self) -> dict[str, str]:
        seq = self.sequence
        first = f"{seq[0]} button"
        rest = [f"then the {c} button" for c in seq[1:]]
        return {
            "seq_the_button": ", ".join([first, *rest]),
            "seq_plain": ", then ".join(seq),
            "seq_list": ", ".join(seq),
        }

    def reset(self, sim, rng: np.random.Generator) -> None:
        others = [c for c in COLOURS if c not in self.sequence]
        extra = [others[i] for i in rng.permutation(len(others))[: N_BUTTONS - len(self.sequence)]]
        colours = list(self.sequence) + extra + list(UNSEEN_COLOURS)[: self.n_buttons - N_BUTTONS]
        self.colours = [colours[i] for i in rng.permutation(len(colours))]
        xy = sample_layout(rng, [HOUSING_R] * self.n_buttons, gap=0.03 + 0.005)
        palette = {**COLOURS, **UNSEEN_COLOURS}
        for k, (c, p) in enumerate(zip(self.colours, xy, strict=True)):
            sim.data.mocap_pos[sim.model.body_mocapid[sim.body_id(f"button{k}")]] = [p[0], p[1], 0.0]
            sim.set_joint_qpos(f"button{k}_press", 0.0)
            sim.set_rgba(f"button{k}_cap", (*palette[c], 1.0))
        self.pressed = []

    # -------------------------------------------------------------- press tracking
    def update(self, sim) -> None:
        """Append colours of caps newly pressed since the last call (see the module docstring)."""
        for k, c in enumerate(self.colours):
            if c not in self.pressed and sim.joint_qpos(f"button{k}_press") < -PRESSED:
                self.pressed.append(c)

    def success(self, sim) -> bool:
        self.update(sim)
        touching = any(any(sim.finger_contact(f"button{k}_cap")) for k in range(self.n_buttons))
        return self.pressed == list(self.sequence) and not touching

    def expert(self, sim) -> Iterator[np.ndarray]:
        # Fingers closed: the fingertip pair is a 2 x 2.4 cm pad, smaller than the 4.4 cm cap.
        press_z = CAP_TOP - TRAVEL - 0.003 + FINGERTIP_BELOW_TCP
        above_z = CAP_TOP + FINGERTIP_BELOW_TCP + 0.05
        for c in self.sequence:
            self.update(sim)
            p = sim.body_pos(f"button{self.colours.index(c)}")
            yield top_down([p[0], p[1], above_z], 0.0, 0.0)
            yield top_down([p[0], p[1], press_z], 0.0, 0.0)
            yield top_down([p[0], p[1], above_z], 0.0, 0.0)
