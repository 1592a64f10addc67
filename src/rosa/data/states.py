"""Robot-state data (paper Sec. 3.1): random safe motions in a scene, each sample = image + the current state.

Per scene (one collection unit): reset the env with the scene's seed (a benchmark task's randomised layout for
``scenes="relevant"``, a scene without any evaluation object for ``"irrelevant"``), then repeat until
``samples_per_scene`` samples are kept:

1. draw a target uniformly from the :class:`~rosa.data.workspace.WorkspaceConfig` (TCP position box,
   roll/pitch/yaw ranges, gripper open with probability ``p_open``);
2. reject it before moving if the TCP would be outside the camera's view (``visible_margin``), the robot
   would refuse it (reach / workspace limits), IK does not converge, the solution presses against a joint
   limit, or the arm -- at the goal or at any point of the straight path the
   controller will follow -- would come within ``clearance`` of the table or any scene object (checked on a
   copy of the model whose robot geoms carry that collision margin);
3. go there: ``motion="teleport"`` (default) sets the arm to the checked IK solution and the fingers open/closed,
   with the servos commanded to hold them, and lets physics run ``settle`` s; ``motion="move"`` (always, for
   Meta-World's mocap hand, which has no joint solution to teleport to) drives there
   with the env's controller instead (``env.step``: path tracking, servo settling, gripper), ~100 ms of
   physics per sample, which takes the collection well below the render rate. Both end at rest at the
   target; teleport only skips the path in between (step 2 has already checked the goal is collision-free,
   with both finger states). Then the free objects' poses before and after are compared: an object pushed
   by accident is counted and, with ``on_push="reset"`` (default), the scene is restored from its seed and
   the sample discarded; with ``"keep"`` the scene stays as it is now and the sample is kept;
4. record the rendered image and the **read-back** state: TCP pose from the simulator's kinematics and the
   gripper from the measured finger opening (open when the fingers are more than half open), not the
   commanded target; instruction :data:`rosa.core.STATE_INSTRUCTION`, ``kind="state"``.

Each scene's randomness comes from its own seed (derived from the base seed and the scene index), so output
does not depend on the number of workers, and a killed collection resumes (see :mod:`rosa.data.store`).
The workspace of step 1 and the checks of step 2 are the feasible action space, :mod:`rosa.data.workspace`.

The simulator (mujoco) and the dataset store are imported inside the functions that use them: the CLI imports
this module's config at startup, and ``rosa --help`` must not load them.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import asdict, dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from rosa.core import FEASIBLE_MARGIN, STATE_INSTRUCTION, Sample, quat_to_mat, rotation_angle_between
from rosa.data.collection import check_out_and_size, collection_plan, derive_seed, process_env
from rosa.data.workspace import (
    SafetyChecker,
    WorkspaceChecker,
    WorkspaceConfig,
    feasible_workspaces,
    make_checker,
)

SCENE_KINDS = ("relevant", "irrelevant")
PUSH_ACTIONS = ("reset", "keep")
MOTIONS = ("teleport", "move")
PUSH_POS_TOL = 0.005  # m an object may shift (contact settling) before it counts as pushed
PUSH_ROT_TOL = np.deg2rad(5.0)
FINGER_OPEN_DISTANCE = 0.04  # m between the fingers (fully open = 0.08): above it the gripper reads "open"


@dataclass(frozen=True)
class StateCollectionConfig:
    """Everything that determines a state dataset (``workers`` and ``out`` do not change its content)."""

    scenes: str = "relevant"
    """relevant (task scenes) or irrelevant (no task objects)."""
    num_scenes: int = field(default=10, metadata={"range": (1, 1_000_000)})
    """Scenes to draw states in."""
    samples_per_scene: int = field(default=20, metadata={"range": (1, 1_000_000)})
    """State samples kept per scene."""
    seed: int = field(default=0, metadata={"range": (0, 2_147_483_647)})
    """Base seed; every scene's seed derives from it."""
    out: str = field(default="", metadata={"path": True})
    """Dataset directory (resumable: rerun the same command)."""
    tasks: tuple[str, ...] | None = None  # None: every benchmark task / irrelevant scene
    """Comma-separated tasks whose scenes to use (relevant only)."""
    image_size: int = field(default=128, metadata={"range": (96, 336)})
    """Square image size in px."""
    workspace: WorkspaceConfig = field(default_factory=WorkspaceConfig)  # used when workspace_from is empty
    # A demos dataset: each task's scenes draw states in the box and angle arcs of that task's expert keyframes
    # widened by workspace_margin (m, rad), the feasible action space; irrelevant scenes use all tasks' keyframes.
    workspace_from: str = field(default="", metadata={"path": True})
    """A demos dataset: draw each task's states around its expert keyframes (the feasible action space). Without
    it: the wide default workspace."""
    workspace_margin: tuple[float, float] = FEASIBLE_MARGIN
    """Metres,radians added around the keyframes (with --workspace-from)."""
    on_push: str = "reset"
    """When a motion moves an object: reset or keep."""
    motion: str = "teleport"  # or "move": drive there with the env's controller (path, settling, gripper)
    """teleport (set the checked IK solution) or move (controller)."""
    settle: float = 0.06  # s of physics after a teleport (servos and contacts settle)
    clearance: float = 0.01  # m kept between the arm and the table / scene objects
    path_step: float = 0.02  # m between checked points of the straight path
    visible_margin: float = 0.06  # the TCP must project this fraction of the image inside its border
    max_tries: int = 60  # target draws per kept sample before the scene gives up (shortfall is reported)
    split: str = "train"
    workers: int = field(default=1, metadata={"range": (1, 256)})
    """Parallel worker processes (output does not depend on it)."""

    def plan(self) -> dict[str, Any]:
        d = collection_plan(self, "states")
        if not self.workspace_from:  # the wide workspace: the plan earlier datasets have
            d.pop("workspace_from")
            d.pop("workspace_margin")
        else:
            d.pop("workspace")
        return d


def scene_names(cfg: StateCollectionConfig) -> list[str]:
    """The scenes a collection cycles through, validated against the simulator's registry."""
    from rosa.sim import list_tasks

    if cfg.scenes not in SCENE_KINDS:
        raise ValueError(f"collect states: scenes must be one of {SCENE_KINDS}, got {cfg.scenes!r}")
    available = list_tasks("benchmark" if cfg.scenes == "relevant" else "scene")
    if not available:
        raise ValueError(f"collect states: the simulator registers no {cfg.scenes} scenes")
    if cfg.tasks is None:  # Meta-World's tasks only when named: the default stays the tabletop's
        return list(list_tasks("tabletop" if cfg.scenes == "relevant" else "scene"))
    unknown = [t for t in cfg.tasks if t not in available]
    if unknown:
        what = "task" if cfg.scenes == "relevant" else "irrelevant scene"
        raise KeyError(f"collect states: unknown {what}(s) {unknown}; valid: {sorted(available)}")
    if not cfg.tasks:
        raise ValueError("collect states: empty task list")
    return list(cfg.tasks)


def _check_state_config(cfg: StateCollectionConfig) -> list[str]:
    cfg.workspace.check()
    if cfg.motion not in MOTIONS:
        raise ValueError(f"collect states: motion must be one of {MOTIONS}, got {cfg.motion!r}")
    if cfg.settle < 0:
        raise ValueError(f"collect states: settle must be >= 0, got {cfg.settle}")
    if cfg.on_push not in PUSH_ACTIONS:
        raise ValueError(f"collect states: on_push must be one of {PUSH_ACTIONS}, got {cfg.on_push!r}")
    if cfg.num_scenes < 1 or cfg.samples_per_scene < 1:
        raise ValueError(
            f"collect states: num_scenes and samples_per_scene must be >= 1, got {cfg.num_scenes}, {cfg.samples_per_scene}"
        )
    if cfg.clearance < 0 or cfg.path_step <= 0 or cfg.max_tries < 1 or cfg.workers < 1:
        raise ValueError(
            "collect states: clearance >= 0, path_step > 0, max_tries >= 1 and workers >= 1 required"
        )
    if not 0.0 <= cfg.visible_margin < 0.5:
        raise ValueError(f"collect states: visible_margin must be in [0, 0.5), got {cfg.visible_margin}")
    if not cfg.out:
        raise ValueError("collect states: no output directory (out) given")
    check_out_and_size(cfg.out, cfg.image_size, "collect states")
    return scene_names(cfg)


def moved_objects(
    before: dict[str, np.ndarray],
    after: dict[str, np.ndarray],
    pos_tol: float = PUSH_POS_TOL,
    rot_tol: float = PUSH_ROT_TOL,
) -> list[str]:
    """Names of the objects whose pose (``env.object_poses()``) moved by more than the tolerances: pushed."""
    out = []
    for name, a in before.items():
        b = after[name]
        if (
            np.linalg.norm(a[:3] - b[:3]) > pos_tol
            or rotation_angle_between(quat_to_mat(a[3:]), quat_to_mat(b[3:])) > rot_tol
        ):
            out.append(name)
    return out


def reset_scene(env, seed: int) -> dict:
    """``env.reset(seed)`` and then let the objects come to rest: some (a banana on its curved side) still rock
    for ~0.4 s after the env's own short settle, which would read as "pushed" after the first motion."""
    _, info = env.reset(seed=seed)
    before = env.object_poses()
    for _ in range(15):
        env.settle(0.1)
        now = env.object_poses()
        if not moved_objects(before, now, 2e-4, np.deg2rad(0.2)):
            break
        before = now
    return info


# --------------------------------------------------------------------------- one scene
@dataclass(frozen=True)
class SceneUnit:
    index: int
    scene: str
    seed: int


def scene_env(scene: str, image_size: int, split: str):
    """One env per (scene, size, split) per process: building a world costs far more than a reset."""
    from rosa.sim import make_env

    return process_env(
        ("scene", scene, image_size, split), lambda: make_env(scene, image_size=image_size, split=split)
    )


def read_back_state(env) -> np.ndarray:
    """The robot's current 7-DoF state: TCP pose from kinematics, gripper from the measured finger opening."""
    st = env.robot_state()
    pose = np.asarray(st.pose, dtype=np.float32).copy()
    pose[6] = 1.0 if st.finger_distance > getattr(st, "open_distance", FINGER_OPEN_DISTANCE) else 0.0
    return pose


def teleport(env, q: np.ndarray, gripper_open: bool, settle: float) -> None:
    """Put the arm at joint configuration ``q`` with the gripper open/closed, servos holding it, then let physics
    run ``settle`` seconds. Only for targets :class:`SafetyChecker` passed (collision-free at the goal)."""
    import mujoco

    from rosa.sim.robot import FINGER_CLOSED, FINGER_OPEN

    d, p = env.sim.data, env.sim.robot
    f = FINGER_OPEN if gripper_open else FINGER_CLOSED
    d.qpos[p.qadr], d.qvel[p.dadr], d.ctrl[p.arm_act] = q, 0.0, q
    d.qpos[p.finger_qadr], d.qvel[p.finger_dadr], d.ctrl[p.finger_act] = f, 0.0, f
    p.gripper_cmd = 1.0 if gripper_open else 0.0
    mujoco.mj_forward(env.sim.model, d)
    env.settle(settle)


def next_state_sample(
    env,
    checker: SafetyChecker | WorkspaceChecker,
    rng: np.random.Generator,
    cfg: StateCollectionConfig,
    stats: Counter,
    reset_seed: int,
    workspace: WorkspaceConfig | None = None,
) -> tuple[Sample | None, np.ndarray | None]:
    """Draw targets until one is safe, go there, and return (sample, image); (None, None) after max_tries.
    ``workspace``: where targets are drawn (default ``cfg.workspace``)."""
    workspace = workspace or cfg.workspace
    for _ in range(cfg.max_tries):
        target = workspace.sample(rng)
        reason = checker.check(target)
        if reason is not None:
            stats[f"rejected_{reason}"] += 1
            continue
        before = env.object_poses()
        if cfg.motion == "move" or isinstance(checker, WorkspaceChecker):
            _, _, _, _, info = env.step(target.astype(np.float32))
            if info["invalid"] is not None:
                stats[f"aborted_{info['invalid']}"] += 1
                continue
        else:
            teleport(env, checker.last_solution, bool(target[6] >= 0.5), cfg.settle)
        pushed = moved_objects(before, env.object_poses())
        if pushed:
            stats["pushed"] += 1
            if cfg.on_push == "reset":
                reset_scene(env, reset_seed)
                checker.sync()
                continue
        stats["kept"] += 1
        image = env.render()
        return Sample(
            image=image, instruction=STATE_INSTRUCTION, target=read_back_state(env), kind="state"
        ), image
    stats["gave_up"] += 1
    return None, None


def state_unit_work(
    cfg: StateCollectionConfig, unit: SceneUnit, workspaces: dict[str, WorkspaceConfig] | None = None
) -> tuple[list[Sample], dict]:
    """All samples of one scene, and a record of what happened there. ``workspaces``: per scene name (from
    :func:`resolve_workspaces`); a scene missing there draws from ``cfg.workspace``."""
    workspace = (workspaces or {}).get(unit.scene, cfg.workspace)
    env = scene_env(unit.scene, cfg.image_size, cfg.split)
    info = reset_scene(env, unit.seed)
    checker = make_checker(env, cfg.clearance, cfg.path_step, cfg.visible_margin)
    checker.sync()
    rng = np.random.default_rng(derive_seed(unit.seed, "motions"))
    stats: Counter = Counter()
    samples = []
    variation = str(info.get("variation") or "")
    for k in range(cfg.samples_per_scene):
        s, _ = next_state_sample(env, checker, rng, cfg, stats, unit.seed, workspace)
        if s is None:
            break
        s.variation, s.episode, s.step, s.scene = variation, unit.index, k, f"{unit.scene}/seed{unit.seed}"
        samples.append(s)
    return samples, {
        "scene": unit.scene,
        "seed": unit.seed,
        "variation": variation,
        "samples": len(samples),
        "shortfall": cfg.samples_per_scene - len(samples),
        "stats": dict(sorted(stats.items())),
        "camera": np.asarray(env.camera_matrix()).tolist(),
    }


def resolve_workspaces(cfg: StateCollectionConfig, names: list[str]) -> dict[str, WorkspaceConfig]:
    """The workspace each scene of the collection draws from (see ``StateCollectionConfig.workspace_from``)."""
    if not cfg.workspace_from:
        return {n: cfg.workspace for n in names}
    per_task, overall = feasible_workspaces(cfg.workspace_from, cfg.workspace_margin)
    if cfg.scenes == "irrelevant":
        return {n: overall for n in names}
    missing = [n for n in names if n not in per_task]
    if missing:
        raise ValueError(
            f"collect states: workspace_from {cfg.workspace_from!r} holds no expert keyframes of task(s) "
            f"{missing} (it has {sorted(per_task)}); collect demos of them or pass those tasks' demos"
        )
    return {n: per_task[n] for n in names}


def collect_states(config: StateCollectionConfig, progress: bool = True) -> Path:
    """Collect (or resume collecting) robot-state samples into ``config.out``; returns the dataset directory."""
    from rosa.data.store import ShardedWriter, run_units

    names = _check_state_config(config)
    workspaces = resolve_workspaces(config, sorted(set(names)))
    for w in workspaces.values():
        w.check()
    units = [
        SceneUnit(i, names[i % len(names)], derive_seed(config.seed, "scene", i))
        for i in range(config.num_scenes)
    ]
    writer = ShardedWriter(config.out, config.plan(), len(units))
    if writer.complete:
        return Path(config.out)
    run_units(
        writer,
        units,
        partial(state_unit_work, config, workspaces=workspaces),
        config.workers,
        desc="states",
        progress=progress,
    )
    infos = writer.unit_infos()
    camera = next((r["camera"] for r in infos if r.get("camera") is not None), None)
    totals: Counter = Counter()
    for r in infos:
        r.pop("camera", None)
        totals.update(r["stats"])
    writer.finalize(
        {
            "collection": {
                "kind": "states",
                "scenes": config.scenes,
                "samples": sum(r["samples"] for r in infos),
                "shortfall": sum(r["shortfall"] for r in infos),
                "totals": dict(sorted(totals.items())),
                "workspace": {
                    "from": config.workspace_from or "wide (WorkspaceConfig defaults)",
                    "margin": list(config.workspace_margin) if config.workspace_from else None,
                    "scenes": {n: asdict(w) for n, w in workspaces.items()},
                },
                "units": infos,
            },
            "seeds": {"base": config.seed, "scenes": [u.seed for u in units]},
            "camera": {"matrix": camera, "image_size": config.image_size} if camera is not None else None,
        }
    )
    return Path(config.out)
