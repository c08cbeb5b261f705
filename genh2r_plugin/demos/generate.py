"""genh2r-generate: run an expert on many scenes and write the episodes as one LeRobotDataset.

Workers (local processes, or Ray tasks with ``--ray-address``) simulate episodes; the main process is
the only writer, so the dataset's episode order follows the scene order whatever the worker count.
The run is resumable: the scenes already in the dataset (its ``scene_index`` column) and the failed
attempts listed in ``<root>.genh2r/generation_state.json`` (beside the dataset, which stays LeRobot's
own folder) are skipped on restart, and the dataset is finalized
every ``--checkpoint-every`` episodes, so an interruption loses at most the episodes since then.

    genh2r-generate --split simple_train --planner scripted --num-scenes 20 --workers 2 \\
        --root data/simple_scripted --repo-id local/genh2r_simple_scripted
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import multiprocessing as mp
import os
import shutil
import time
import zlib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Protocol

import numpy as np

from ..constants import ENV_ID
from . import DEFAULT_CARRY_GUARD, DEFAULT_GRASP_CHOICE, DEFAULT_HAND_CHECK, DEFAULT_LABEL_REACH

log = logging.getLogger("genh2r.generate")

# Experts by name: the three planners of demos/planners.py, and "scripted", the privileged reference
# of genh2r_plugin.demos.scripted (no planning; for smoke runs).
EXPERTS = ("destination", "dense", "landmark", "scripted")
STATE_FILE = "generation_state.json"
STATE_FORMAT = 2  # with checkpoints (demos/checkpoint.py)
# The options that decide what an episode holds: a resumed run must use the recorded ones, or the dataset
# would mix episodes of two recipes. The rest (scene range, workers, checkpoints, Ray, Hub) may change.
RECIPE_FIELDS = (
    "split",
    "planner",
    "camera",
    "num_points",
    "keep_failures",
    "dart_fraction",
    "dart_steps",
    "dart_translation",
    "dart_rotation",
    "endpoints",
    "wrist_rgb",
    "labels",
    "label_lead",
    "label_reach",
    "act_by_label",
    "object_source",
    "grasp_choice",
    "carry_guard",
    "hand_margin",
    "hand_check",
    "goal_labels",
)
# What the ``action`` column holds: "plan", the action the expert executed from its current plan (the
# paper's); "replan", the expert's state-based label (``HandoverPlanner.label``: planned afresh from the
# frame's state, so DART's perturbed frames carry the correction the frame shows). A "replan" dataset
# also records what was executed and the DAgger round each episode comes from.
LABELS = ("plan", "replan")


@dataclass(frozen=True)
class GenerateConfig:
    split: str
    planner: str
    num_scenes: int
    root: Path
    repo_id: str
    start: int = 0
    workers: int = 1
    camera: str = "raycast"
    num_points: int = 1024
    keep_failures: bool = False
    checkpoint_every: int = 20
    ray_address: str | None = None
    dart_fraction: float = 0.0  # share of episodes with DART noise on the executed actions (paper: 0.5)
    dart_steps: int = 30  # noise during the first steps only
    dart_translation: float = 0.04  # uniform in +-, metres per axis
    dart_rotation: float = 0.2  # uniform in +-, radians per axis
    push_to_hub: bool = False
    endpoints: str = "forecast"  # landmark's endpoints: forecast | true | none
    wrist_rgb: int = 0  # > 0: also store the wrist camera's RGB, this many pixels square (camera "sapien")
    labels: str = "plan"  # LABELS
    # with labels "replan": the waypoint of the fresh path the reach label steps to (PlannerConfig.label_lead;
    # 2 is about the step the planning expert executes, 1 the first waypoint of a fresh plan)
    label_lead: int = 1
    # how the state-based label steps toward the grasp's stand-off (PlannerConfig.label_reach: "straight",
    # a bounded straight step from the TCP; "clear", that step turned around the hand; "along", the straight
    # step turning in proportion to it; "path", along the optimised joint path). None: the experts' own
    # (planners.DEFAULT_LABEL_REACH) wherever a label is computed (--act-by-label or --labels replan), else
    # "path" (no label: nothing to shape)
    label_reach: str | None = None
    # the planner executes its own state-based label each step instead of its plan
    # (PlannerConfig.act_by_label: the memoryless, reactive experts of version 5; their demonstrations are
    # their labels). None: True for the planners, False for the scripted reference (which has no label);
    # False: version 4's planning experts
    act_by_label: bool | None = None
    # a folder of the user's own meshes (OBJ/GLB/GLTF/STL/PLY) instead of the procedural objects, as the
    # env's object_source; unusable files are skipped with their reason logged and recorded in the card
    object_source: str | None = None
    # the planners' grasp rule (planners.GRASP_CHOICES; the experts' own: planners.DEFAULT_GRASP_CHOICE)
    grasp_choice: str = DEFAULT_GRASP_CHOICE
    # the planners' carry checks the stepped arm against the hand and backs away, gripper closed
    # (PlannerConfig.carry_guard; the experts' default since version 8)
    carry_guard: bool = DEFAULT_CARRY_GUARD
    # metres a grasp's gripper should keep from the hand (PlannerConfig.hand_margin; 0: off, the default)
    hand_margin: float = 0.0
    # which gripper the candidates keep 6 mm from the hand with (PlannerConfig.hand_check; HAND_CHECKS)
    hand_check: str = DEFAULT_HAND_CHECK
    # with labels "replan": also record the grasp each label heads for, in the frame's TCP frame
    # (``writer.GOAL_FEATURES``), the target of the policy's goal head (``GenH2RConfig.goal_head``)
    goal_labels: bool = False
    # DAgger (genh2r-dagger): who drives the episodes instead of the expert (a picklable spec with
    # ``make(env)``, see ``EpisodeDriver``), and the round number recorded in ``dagger_round``
    driver: object | None = None
    dagger_round: int = 0

    def __post_init__(self):
        """The defaults that depend on the planner and the labels, resolved, so that what is recorded (the
        generation state, the card) is what ran."""
        if self.act_by_label is None:
            object.__setattr__(self, "act_by_label", self.planner != "scripted")
        if self.label_reach is None:
            labelled = self.act_by_label or self.labels == "replan"
            object.__setattr__(self, "label_reach", DEFAULT_LABEL_REACH if labelled else "path")

    def validate(self) -> None:
        """Every option is checked before any work starts."""
        from ..scenes import check_split
        from ..sim.camera import CAMERA_BACKENDS

        info = check_split(self.split)
        if self.planner not in EXPERTS:
            raise ValueError(f"unknown planner {self.planner!r}; allowed: {list(EXPERTS)}")
        if self.num_scenes < 1:
            raise ValueError(f"--num-scenes must be >= 1, got {self.num_scenes}")
        if self.workers < 1:
            raise ValueError(f"--workers must be >= 1, got {self.workers}")
        from .planners import ENDPOINTS

        if self.endpoints not in ENDPOINTS:
            raise ValueError(f"unknown endpoints {self.endpoints!r}; allowed: {list(ENDPOINTS)}")
        if not 0.0 <= self.dart_fraction <= 1.0:
            raise ValueError(f"--dart-fraction must be in [0, 1], got {self.dart_fraction}")
        if self.dart_steps < 0 or self.dart_translation < 0 or self.dart_rotation < 0:
            raise ValueError("--dart-steps, --dart-translation and --dart-rotation must be >= 0")
        if self.labels not in LABELS:
            raise ValueError(f"unknown labels {self.labels!r}; allowed: {list(LABELS)}")
        if self.labels == "replan" and self.planner == "scripted":
            raise ValueError("--labels replan needs a planner (destination, dense, landmark), not 'scripted'")
        if self.label_lead < 1:
            raise ValueError(
                f"--label-lead must be >= 1 (the fresh path's first waypoint is 1), got {self.label_lead}"
            )
        if self.label_lead != 1 and self.labels != "replan":
            raise ValueError(
                f"--label-lead {self.label_lead} needs --labels replan: it places the state-based label"
            )
        from .planners import LABEL_REACH

        if self.label_reach not in LABEL_REACH:
            raise ValueError(f"unknown --label-reach {self.label_reach!r}; allowed: {list(LABEL_REACH)}")
        if self.label_reach != "path" and self.labels != "replan" and not self.act_by_label:
            raise ValueError(
                f"--label-reach {self.label_reach} needs --labels replan or --act-by-label: it shapes the "
                "state-based label"
            )
        from .planners import GRASP_CHOICES, HAND_CHECKS, MAX_HAND_MARGIN

        if self.grasp_choice not in GRASP_CHOICES:
            raise ValueError(f"unknown --grasp-choice {self.grasp_choice!r}; allowed: {list(GRASP_CHOICES)}")
        if not self.carry_guard and self.planner == "scripted":
            raise ValueError(
                "--no-carry-guard needs a planner (destination, dense, landmark), not 'scripted'"
            )
        if self.hand_margin and self.planner == "scripted":
            raise ValueError("--hand-margin needs a planner (destination, dense, landmark), not 'scripted'")
        if not 0.0 <= self.hand_margin <= MAX_HAND_MARGIN:
            raise ValueError(
                f"--hand-margin must be in [0, {MAX_HAND_MARGIN}] metres (0: off), got {self.hand_margin}"
            )
        if self.hand_check not in HAND_CHECKS:
            raise ValueError(f"unknown --hand-check {self.hand_check!r}; allowed: {list(HAND_CHECKS)}")
        if self.hand_check != DEFAULT_HAND_CHECK and self.planner == "scripted":
            raise ValueError("--hand-check needs a planner (destination, dense, landmark), not 'scripted'")
        if self.act_by_label and self.planner == "scripted":
            raise ValueError("--act-by-label needs a planner (destination, dense, landmark), not 'scripted'")
        if self.goal_labels and self.labels != "replan":
            raise ValueError(
                "--goal-labels needs --labels replan: it records where the state-based label aims"
            )
        if self.driver is not None and self.labels != "replan":
            raise ValueError("a driven (DAgger) run needs --labels replan: the expert labels what it visits")
        if self.object_source is not None:
            from ..scenes.objects.user_meshes import load_mesh_folder

            load_mesh_folder(str(self.object_source))  # a MeshFolderError (a ValueError) names the folder
        if self.checkpoint_every < 1:
            raise ValueError(f"--checkpoint-every must be >= 1, got {self.checkpoint_every}")
        if not 0 <= self.start or self.start + self.num_scenes > info.size:
            raise ValueError(
                f"scenes {self.start}..{self.start + self.num_scenes - 1} out of range for split "
                f"{self.split!r}; allowed: 0..{info.size - 1}"
            )
        if self.camera not in CAMERA_BACKENDS:
            raise ValueError(f"unknown camera {self.camera!r}; allowed: {list(CAMERA_BACKENDS)}")
        if self.wrist_rgb and not 16 <= self.wrist_rgb <= 1024:
            raise ValueError(f"--wrist-rgb must be 0 (no images) or 16..1024 pixels, got {self.wrist_rgb}")
        if self.wrist_rgb and self.camera != "sapien":
            raise ValueError(
                f"--wrist-rgb needs --camera sapien (got {self.camera!r}): the images and the point cloud "
                "come from one rendered wrist camera, as in lerobot-eval --env.wrist_pixels=true"
            )
        if self.camera == "sapien":
            from ..sim.render_check import has_render_device

            if not has_render_device():
                raise ValueError(
                    "camera 'sapien' needs a Vulkan render device and this machine has none; "
                    "use camera 'raycast' or run scripts/setup.sh"
                )


@dataclass
class EpisodeRecord:
    scene_index: int
    outcome: str
    time: float
    steps: int
    wall_s: float
    frames: list = field(default_factory=list)
    dart: bool = False
    trace: dict | None = None  # the planner's ExpertTrace (demos/failures.py); None: scripted or driven


_WORKER_ENV = {}


@dataclass(frozen=True)
class Dart:
    """DART-style noise: perturb the executed action, record the expert's own action as the label."""

    steps: int = 0
    translation: float = 0.0
    rotation: float = 0.0
    seed: int = 0

    def noise(self, rng: np.random.Generator) -> np.ndarray:
        t = rng.uniform(-self.translation, self.translation, 3)
        r = rng.uniform(-self.rotation, self.rotation, 3)
        return np.concatenate([t, r, [0.0]]).astype(np.float32)


def dart_for_scene(cfg: GenerateConfig, index: int) -> Dart | None:
    """Whether scene ``index`` gets noise, and its seed: a pure function of (split, index)."""
    if cfg.dart_fraction <= 0:
        return None
    seed = (zlib.crc32(f"dart/{cfg.split}".encode()) << 32) | index
    if np.random.default_rng(seed).random() >= cfg.dart_fraction:
        return None
    return Dart(cfg.dart_steps, cfg.dart_translation, cfg.dart_rotation, seed)


class EpisodeDriver(Protocol):
    """What drives a DAgger episode in place of the expert (built in the worker by ``spec.make(env)``)."""

    def start(self, scene_index: int) -> None: ...

    def act(self, obs: dict, label: np.ndarray, phase: str) -> np.ndarray:
        """The action executed from ``obs``, given the expert's state-based label and its phase."""

    @property
    def closed(self) -> bool:
        """Whether the driver's own grasp script has taken over (later frames carry no expert label)."""


def run_episode(
    split: str,
    index: int,
    planner: str,
    camera: str,
    num_points: int,
    dart: Dart | None = None,
    endpoints: str = "forecast",
    keep_failures: bool = True,
    wrist_rgb: int = 0,
    labels: str = "plan",
    driver_spec=None,
    dagger_round: int = 0,
    label_lead: int = 1,
    object_source: str | None = None,
    label_reach: str = DEFAULT_LABEL_REACH,
    act_by_label: bool = True,
    grasp_choice: str = DEFAULT_GRASP_CHOICE,
    carry_guard: bool = DEFAULT_CARRY_GUARD,
    hand_margin: float = 0.0,
    hand_check: str = DEFAULT_HAND_CHECK,
    goal_labels: bool = False,
) -> EpisodeRecord:
    """Simulate one expert episode (in a worker) and return its outcome, and its frames if it is kept
    (a failure is dropped here unless ``keep_failures``: no motion tracking, nothing sent back). With
    ``wrist_rgb`` pixels, the wrist camera renders at that size and each frame also holds its RGB.

    With ``labels="replan"`` each frame's label is the expert's state-based one until the expert (or the
    driver) closes the gripper; with a ``driver_spec`` (DAgger) the driver's actions are executed, no
    DART noise is added, and the episode is kept whatever its outcome (its failures are the point)."""
    import torch

    from ..sim.rules import Outcome
    from .failures import TraceRecorder
    from .planners import HandoverPlanner, PlannerConfig, grasp_choice_fields
    from .scripted import ScriptedHandover
    from .writer import add_object_motions, frame_from_step, goal_columns

    torch.set_num_threads(1)
    env = worker_env(WorkerEnvKey(split, camera, num_points, wrist_rgb, object_source))
    t0 = time.perf_counter()
    obs, info = env.reset(options={"scene_index": index})
    expert = (
        ScriptedHandover(env)
        if planner == "scripted"
        else HandoverPlanner(
            env,
            PlannerConfig(
                planner,
                endpoints=endpoints,
                label_lead=label_lead,
                label_reach=label_reach,
                act_by_label=act_by_label,
                carry_guard=carry_guard,
                hand_margin=hand_margin,
                hand_check=hand_check,
                **grasp_choice_fields(grasp_choice),
            ),
        )
    )
    driver = None
    if driver_spec is not None:
        driver, dart, keep_failures = driver_spec.make(env), None, True
        driver.start(index)
    frames, steps, closed = [], 0, False
    recorder = TraceRecorder() if driver is None and planner != "scripted" else None
    rng = np.random.default_rng(dart.seed) if dart else None
    while True:
        if driver is not None:  # DAgger: the driver acts; the expert labels until the driver closes
            fresh = None if driver.closed else expert.label()
            executed = driver.act(obs, fresh.action if fresh else None, fresh.phase if fresh else "")
            label = fresh.action if fresh is not None else executed
        else:  # the expert acts on its plan; the label: that action, or the state-based one before the close
            fresh = expert.label() if labels == "replan" and not closed else None
            planned = expert.act() if fresh is None else expert.act(fresh)
            closed = closed or planned[6] < 0
            label = fresh.action if fresh is not None and not closed else planned
            executed = planned + dart.noise(rng) if dart and steps < dart.steps else planned
        frame = frame_from_step(env, obs, info, label, bool(wrist_rgb))
        if labels == "replan":
            frame["executed_action"] = np.asarray(executed, np.float32)
            frame["dagger_round"] = np.array([dagger_round], np.int64)
        if goal_labels:  # the aim of the label this frame holds (none once the gripper has closed)
            labelled = fresh is not None and label is fresh.action and fresh.grasp_in_object is not None
            u = env.unwrapped
            aim = fresh.aim if labelled else None
            now = u.object_world_pose(0) @ fresh.grasp_in_object if labelled else None
            frame.update(goal_columns(u.tcp_world_pose(0), aim, now))
        frames.append(frame)
        obs, _, term, trunc, info = env.step(executed)
        steps += 1
        if recorder is not None:
            recorder.observe(expert, env.unwrapped.tcp_world_pose(0)[:3, 3])
        if term or trunc:
            break
    outcome = Outcome(int(info["outcome"])).label
    if outcome == "success" or keep_failures:
        add_object_motions(frames)
    else:
        frames = []
    return EpisodeRecord(
        index,
        outcome,
        float(info["outcome_time"]),
        steps,
        time.perf_counter() - t0,
        frames,
        dart is not None,
        recorder.trace(expert).to_dict() if recorder is not None else None,
    )


@dataclass(frozen=True)
class WorkerEnvKey:
    """What a worker's env is built from: one env per worker, rebuilt only when this changes."""

    split: str
    camera: str
    num_points: int
    wrist_rgb: int = 0
    object_source: str | None = None

    @classmethod
    def of_episode(cls, kwargs: dict) -> WorkerEnvKey:
        """The key of an episode's ``run_episode`` keyword arguments (``_episode_kwargs``)."""
        return cls(**{f.name: kwargs[f.name] for f in fields(cls)})


def worker_env(key: WorkerEnvKey):
    """This process's env for ``key``, built on first use (SAPIEN's scene, the robot, the camera)."""
    if key not in _WORKER_ENV:
        import gymnasium as gym

        import genh2r_plugin  # noqa: F401  (registers the task)

        for replaced in _WORKER_ENV.values():  # one env per worker: the last key's is closed
            replaced.close()
        _WORKER_ENV.clear()
        size = {"camera_size": key.wrist_rgb} if key.wrist_rgb else {}  # as --env.wrist_pixels does
        _WORKER_ENV[key] = gym.make(
            ENV_ID,
            split=key.split,
            camera=key.camera,
            num_points=key.num_points,
            object_source=key.object_source,
            **size,
        )
    return _WORKER_ENV[key]


def _warm_worker(key: WorkerEnvKey) -> None:
    """Pool initializer: import the simulator and build the env while the main process is still importing
    LeRobot and reading the run's state, so the workers' start-up overlaps the main process's instead of
    following it (the fixed part of 1 -> 2 worker scaling: docs/benchmarks.md)."""
    import torch

    torch.set_num_threads(1)
    try:
        worker_env(key)
    except Exception:  # a failing initializer would make the pool restart workers forever;
        _WORKER_ENV.clear()  # the first episode builds the env again and raises with its own message


def _run_episode_args(kwargs: dict) -> EpisodeRecord:
    return run_episode(**kwargs)


@contextlib.contextmanager
def one_thread_per_worker():
    """Processes started inside get ``OMP_NUM_THREADS=1`` unless the user set it. Each of ``--workers``
    shares the cores with the others, and the libraries a worker loads at import (SAPIEN's CoACD and its
    own libgomp, which decomposes each new object's mesh at scene load; NumPy's OpenBLAS) would otherwise
    start a thread per core in each worker. It must be in the environment the process starts with: they
    read it when they load, before a pool initializer runs."""
    if "OMP_NUM_THREADS" in os.environ:
        yield
        return
    os.environ["OMP_NUM_THREADS"] = "1"
    try:
        yield
    finally:
        del os.environ["OMP_NUM_THREADS"]


def sidecar(root: Path) -> Path:
    """The folder beside the dataset with the generation state, report and log."""
    return root.with_name(root.name + ".genh2r")


def _done_scenes(root: Path) -> tuple[set[int], dict]:
    state_path = sidecar(root) / STATE_FILE
    state = (
        json.loads(state_path.read_text())
        if state_path.exists()
        else {"attempts": {}, "format": STATE_FORMAT}
    )
    done = {int(k) for k in state["attempts"]}
    if (root / "meta" / "info.json").exists():
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        from .writer import episode_and_scene_indices

        _, scenes = episode_and_scene_indices(LeRobotDataset(root.name, root=root))
        done |= {int(x) for x in np.unique(scenes)}
    return done, state


def _checkpoint(root: Path, state: dict) -> None:
    """After a finalize: snapshot the dataset, then record it (and the episodes it confirms) atomically."""
    from .checkpoint import drop_stale, write_checkpoint

    state["checkpoint"] = write_checkpoint(root, sidecar(root), state.get("checkpoint"))
    state["pending"] = []
    _write_state(root, state)
    drop_stale(sidecar(root), state["checkpoint"]["n"])


def _recover_interrupted(root: Path) -> None:
    """Undo what a killed run left unfinished; its kept-but-unfinalized episodes are run again."""
    from .checkpoint import recover

    path = sidecar(root) / STATE_FILE
    if not path.exists():
        if root.exists() and any(root.iterdir()):
            recover(root, sidecar(root), None)
        return
    state = json.loads(path.read_text())
    if state.get("format") != STATE_FORMAT:  # written before checkpoints existed: keep it only if it loads
        state["format"] = STATE_FORMAT
        if not (root / "meta" / "info.json").exists():  # no dataset: only failed attempts, keep them
            _write_state(root, state)
            return
        try:
            from lerobot.datasets.lerobot_dataset import LeRobotDataset

            LeRobotDataset(root.name, root=root)
            _checkpoint(root, state)
            return
        except Exception as exc:  # noqa: BLE001 - any failure to load means it was never finalized
            log.warning("%s does not load (%s: %s); starting it again", root, type(exc).__name__, exc)
            state = {"attempts": {}, "format": STATE_FORMAT}
            _write_state(root, state)
            if root.exists():
                shutil.rmtree(root)
            return
    recover(root, sidecar(root), state.get("checkpoint"))
    lost = state.pop("pending", [])
    for scene in lost:
        state["attempts"].pop(str(scene), None)
    if lost:
        log.warning("%d episodes were not finalized before the interruption and will be run again", len(lost))
    _write_state(root, state)


class ExpertVersionError(ValueError):
    """A dataset started by experts of another version (``genh2r_plugin.demos.EXPERT_VERSION``)."""


# What a run recorded before a recipe field existed did, where that is not the field's default now
RECORDED_BEFORE_FIELD = {
    "label_reach": "path",
    "act_by_label": False,
    "carry_guard": False,
    "hand_check": "points",
}


class RecipeMismatchError(ValueError):
    """A resumed run whose options would change what the dataset's episodes hold (``RECIPE_FIELDS``)."""


def _record_config(root: Path, state: dict, cfg: GenerateConfig) -> None:
    """Record this run's options; on a resume, refuse any recipe option that differs from the recorded one."""
    current = {f.name: str(getattr(cfg, f.name)) for f in fields(cfg)}
    recorded = state.get("config")
    if recorded is not None:
        # a field added since: the old runs had its default then
        defaults = {f.name: str(f.default) for f in fields(cfg)}
        defaults |= {name: str(value) for name, value in RECORDED_BEFORE_FIELD.items()}
        for name in RECIPE_FIELDS:
            was = recorded.get(name, defaults[name])
            if was != current[name]:
                raise RecipeMismatchError(
                    f"{sidecar(root) / STATE_FILE}: config.{name} is {was!r} for the episodes already in "
                    f"{root}, got {current[name]!r}; resume with {name} = {was!r}, or generate into a new "
                    "--root"
                )
    state["config"] = current  # the scene range, workers and so on of the latest run


def _check_version(root: Path, state: dict, key: str, current: int, what: str) -> None:
    """Refuse to add to a dataset whose ``state[key]`` (recorded when it started; 1 for datasets started
    before versions were recorded) is not this code's ``current``: one dataset must not mix them."""
    started = bool(state["attempts"]) or (root / "meta" / "info.json").exists()
    version = state.setdefault(key, 1 if started else current)
    if version != current:
        raise ExpertVersionError(
            f"{sidecar(root) / STATE_FILE}: {key} is {version}, but this code's {what} are version "
            f"{current}; one dataset must not mix them: generate into a new --root"
        )


def _check_label_version(root: Path, state: dict, cfg: GenerateConfig) -> None:
    """Refuse to add state-based labels of another labeller version to a ``--labels replan`` dataset."""
    if cfg.labels == "replan":
        from .planners import LABEL_VERSION

        _check_version(root, state, "label_version", LABEL_VERSION, "state-based labels")


def _check_expert_version(root: Path, state: dict) -> None:
    """Refuse to add episodes from these experts to a dataset started by experts of another version."""
    from . import EXPERT_VERSION

    _check_version(root, state, "expert_version", EXPERT_VERSION, "experts")


def _write_state(root: Path, state: dict) -> None:
    tmp = sidecar(root) / f"{STATE_FILE}.tmp"
    tmp.write_text(json.dumps(state, indent=1, sort_keys=True))
    os.replace(tmp, sidecar(root) / STATE_FILE)  # atomic: never a half-written state


def _episode_kwargs(cfg: GenerateConfig, index: int) -> dict:
    """``run_episode``'s keyword arguments for one scene of this run (what a worker is sent)."""
    return {
        "split": cfg.split,
        "index": index,
        "planner": cfg.planner,
        "camera": cfg.camera,
        "num_points": cfg.num_points,
        "dart": dart_for_scene(cfg, index),
        "endpoints": cfg.endpoints,
        "keep_failures": cfg.keep_failures,
        "wrist_rgb": cfg.wrist_rgb,
        "labels": cfg.labels,
        "driver_spec": cfg.driver,
        "dagger_round": cfg.dagger_round,
        "label_lead": cfg.label_lead,
        "object_source": cfg.object_source,
        "label_reach": cfg.label_reach,
        "act_by_label": cfg.act_by_label,
        "grasp_choice": cfg.grasp_choice,
        "carry_guard": cfg.carry_guard,
        "hand_margin": cfg.hand_margin,
        "hand_check": cfg.hand_check,
        "goal_labels": cfg.goal_labels,
    }


def _episode_results(cfg: GenerateConfig, todo: list[int], pool: mp.pool.Pool | None):
    args = [_episode_kwargs(cfg, i) for i in todo]
    if cfg.ray_address:
        import ray

        ray.init(
            address=None if cfg.ray_address == "local" else cfg.ray_address,
            include_dashboard=False,
            num_cpus=cfg.workers if cfg.ray_address == "local" else None,
            log_to_driver=False,
        )
        remote = ray.remote(num_cpus=1)(run_episode)
        refs = [remote.remote(**a) for a in args]
        try:
            for ref in refs:  # in scene order
                yield ray.get(ref)
        finally:
            ray.shutdown()
    elif pool is None:
        for a in args:
            yield run_episode(**a)
    else:
        yield from pool.imap(_run_episode_args, args)


def start_workers(cfg: GenerateConfig) -> mp.pool.Pool | None:
    """The ``--workers`` pool (None for one worker or Ray), each worker building its env as it starts."""
    if cfg.ray_address or cfg.workers == 1:
        return None
    key = WorkerEnvKey.of_episode(_episode_kwargs(cfg, cfg.start))  # the env every episode looks up
    with one_thread_per_worker():
        return mp.get_context("spawn").Pool(cfg.workers, initializer=_warm_worker, initargs=(key,))


def generate(cfg: GenerateConfig) -> dict:
    """Generate (or resume) the dataset; returns the report, also written as ``generation_report.json``."""
    cfg.validate()
    pool = start_workers(cfg)  # first: the workers build their envs while this process imports LeRobot
    with pool or contextlib.nullcontext():
        return _generate(cfg, pool)


def _generate(cfg: GenerateConfig, pool: mp.pool.Pool | None) -> dict:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from tqdm import tqdm

    from ..constants import FPS
    from ..lerobot_compat import skip_image_embedding_without_images
    from .writer import dataset_features

    skip_image_embedding_without_images()
    cfg.root.parent.mkdir(parents=True, exist_ok=True)
    sidecar(cfg.root).mkdir(exist_ok=True)
    _recover_interrupted(cfg.root)
    done, state = _done_scenes(cfg.root)
    _check_expert_version(cfg.root, state)
    _check_label_version(cfg.root, state, cfg)
    _record_config(cfg.root, state, cfg)
    if cfg.driver is not None:  # what drove this round's episodes, for the card
        state.setdefault("dagger_rounds", {})[str(cfg.dagger_round)] = {
            "scenes": f"{cfg.start}..{cfg.start + cfg.num_scenes - 1}",
            "checkpoint": str(getattr(cfg.driver, "checkpoint", cfg.driver)),
            "beta": getattr(cfg.driver, "beta", None),
            "policy": getattr(cfg.driver, "policy", {}),
        }
    if cfg.object_source is not None:  # what the card says about the folder
        from ..scenes.objects.user_meshes import load_mesh_folder

        usable, skipped = load_mesh_folder(str(cfg.object_source))
        state["object_source"] = {
            "folder": str(cfg.object_source),
            "meshes": len(usable),
            "skipped": [{"path": m.path, "reason": m.reason} for m in skipped],
        }
    state["format"] = STATE_FORMAT
    _write_state(cfg.root, state)  # from now on, an interruption is recognised as one
    todo = [i for i in range(cfg.start, cfg.start + cfg.num_scenes) if i not in done]
    log.info("%d of %d scenes already done; %d to run", cfg.num_scenes - len(todo), cfg.num_scenes, len(todo))

    def open_dataset():
        if (cfg.root / "meta" / "info.json").exists():
            return LeRobotDataset.resume(cfg.repo_id, root=cfg.root)
        return LeRobotDataset.create(
            cfg.repo_id,
            fps=FPS,
            features=dataset_features(
                cfg.num_points, cfg.wrist_rgb, dagger=cfg.labels == "replan", goal=cfg.goal_labels
            ),
            root=cfg.root,
            use_videos=False,
            robot_type="panda",
        )

    ds, since_checkpoint, t0 = None, 0, time.perf_counter()
    bar = tqdm(total=len(todo), desc=f"{cfg.planner} on {cfg.split}", unit="scene")
    try:
        for rec in _episode_results(cfg, todo, pool):
            if rec.frames:  # kept (a driven episode always is)
                ds = ds or open_dataset()
                for frame in rec.frames:
                    ds.add_frame(frame)
                ds.save_episode()
                since_checkpoint += 1
                state.setdefault("pending", []).append(rec.scene_index)  # kept, not yet finalized
            state["attempts"][str(rec.scene_index)] = {
                "outcome": rec.outcome,
                "time": rec.time,
                "steps": rec.steps,
                "wall_s": rec.wall_s,
                "dart": rec.dart,
                **({"trace": rec.trace} if rec.trace is not None else {}),
                **({"dagger_round": cfg.dagger_round} if cfg.driver is not None else {}),
            }
            if since_checkpoint >= cfg.checkpoint_every:
                ds.finalize()
                _checkpoint(cfg.root, state)
                ds, since_checkpoint = None, 0
            _write_state(cfg.root, state)
            bar.update(1)
            bar.set_postfix(outcome=rec.outcome)
    finally:
        bar.close()
        if ds is not None:
            ds.finalize()
            _checkpoint(cfg.root, state)
        _write_state(cfg.root, state)
    report = _report(cfg, state, time.perf_counter() - t0)
    if (cfg.root / "meta" / "info.json").exists():
        _write_card_and_metadata(cfg, state, report)
        if cfg.push_to_hub:
            from .card import push_dataset

            push_dataset(cfg.root, cfg.repo_id, _card_config(state), report)
    return report


def _write_card_and_metadata(cfg: GenerateConfig, state: dict, report: dict) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from .card import episode_metadata, write_card, write_episode_metadata
    from .writer import episode_and_scene_indices

    ds = LeRobotDataset(cfg.repo_id, root=cfg.root)
    episodes, scenes = episode_and_scene_indices(ds)
    kept = [int(scenes[np.flatnonzero(episodes == e)[0]]) for e in range(ds.num_episodes)]
    write_episode_metadata(cfg.root, episode_metadata(state, kept, cfg.split, cfg.planner))
    write_card(cfg.root, cfg.repo_id, _card_config(state), report)


def _card_config(state: dict) -> dict:
    from .card import scene_ranges

    return {
        **state["config"],
        "scenes": scene_ranges([int(k) for k, v in state["attempts"].items() if not v.get("dagger_round")]),
        "dagger_rounds": state.get("dagger_rounds", {}),
        "object_source_record": state.get("object_source"),
    }


def _report(cfg: GenerateConfig, state: dict, wall: float) -> dict:
    from ..sim.metrics import EpisodeResult, compute_metrics

    attempts = {
        int(k): v for k, v in state["attempts"].items() if cfg.start <= int(k) < cfg.start + cfg.num_scenes
    }
    results = [EpisodeResult(v["outcome"], v["time"]) for _, v in sorted(attempts.items())]
    metrics = compute_metrics(results) if results else None
    keep_all = cfg.keep_failures or cfg.driver is not None
    report = {
        "split": cfg.split,
        "planner": cfg.planner,
        "scenes": len(attempts),
        "wall_s_this_run": wall,
        # a driven (DAgger) episode is kept whatever its outcome
        "kept_episodes": sum(v["outcome"] == "success" or keep_all for v in attempts.values()),
        "expert_version": state["expert_version"],
        "metrics": metrics.to_dict() if metrics else None,
        "summary": metrics.summary() if metrics else "",
    }
    (sidecar(cfg.root) / "generation_report.json").write_text(json.dumps(report, indent=2))
    log.info("%s", report["summary"])
    return report


RECIPE_EXTRAS = ("num_scenes", "start")  # a recipe file may also fix the scene range


def read_recipe(path: Path) -> dict:
    """A dataset recipe file (``datasets/<name>.json``): ``RECIPE_FIELDS`` (and ``RECIPE_EXTRAS``) by
    name, plus a free-text ``description``; an unknown field names the file and the fields allowed."""
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"--recipe {path}: cannot read it as JSON ({exc})") from None
    allowed = (*RECIPE_FIELDS, *RECIPE_EXTRAS)
    unknown = sorted(set(data) - set(allowed) - {"description"})
    if unknown:
        raise ValueError(f"{path}: unknown field {unknown}; allowed: description, {', '.join(allowed)}")
    return {k: v for k, v in data.items() if k != "description"}


def main(argv: list[str] | None = None) -> None:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    p = argparse.ArgumentParser(
        prog="genh2r-generate", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument(
        "--recipe",
        type=Path,
        default=None,
        help="a dataset recipe (datasets/*.json): the recipe fields and optionally num_scenes and start; "
        "options given on the command line override it",
    )
    p.add_argument("--split", default=None, help="required unless the recipe gives it")
    p.add_argument(
        "--planner", default=None, help=f"one of {list(EXPERTS)}; required unless the recipe gives it"
    )
    p.add_argument("--num-scenes", type=int, default=None, help="required unless the recipe gives it")
    p.add_argument("--start", type=int, default=0)
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--root", type=Path, required=True)
    p.add_argument("--repo-id", required=True)
    p.add_argument("--camera", default="raycast")
    p.add_argument("--num-points", type=int, default=1024)
    p.add_argument("--keep-failures", action="store_true")
    p.add_argument("--checkpoint-every", type=int, default=20)
    p.add_argument(
        "--ray-address", default=None, help="'local' for a local Ray cluster, or a cluster address"
    )
    p.add_argument("--dart-fraction", type=float, default=0.0, help="share of episodes with DART noise")
    p.add_argument("--dart-steps", type=int, default=30)
    p.add_argument("--dart-translation", type=float, default=0.04)
    p.add_argument("--dart-rotation", type=float, default=0.2)
    p.add_argument("--endpoints", default="forecast", help="landmark endpoints: forecast | true | none")
    p.add_argument(
        "--labels",
        default="plan",
        help="the action column: plan (the expert's executed plan) | replan (its state-based label, "
        "planned afresh from every frame; adds executed_action and dagger_round)",
    )
    p.add_argument(
        "--label-lead",
        type=int,
        default=1,
        help="with --labels replan: the waypoint of the fresh path the reach label steps to (1: its first; "
        "2: about the step the planning expert executes)",
    )
    p.add_argument(
        "--label-reach",
        default=None,
        help="the state-based label's reach: along (the default since experts version 7: a bounded straight "
        "step toward the grasp's stand-off, which the wrist cloud shows, turning in proportion to it across "
        "the whole approach) | straight (that step with the whole turn at once: versions 5-6) | clear (the "
        "straight step turned smoothly around the hand) | path (along the optimised joint path, version 4's)",
    )
    p.add_argument(
        "--grasp-choice",
        default=DEFAULT_GRASP_CHOICE,
        help="the planners' grasp rule: steady (the default since experts version 7: by the stand-off, turn "
        "and approach side weighed, so the target rarely switches between neighbouring states) | nearest "
        "(versions 1-6: nearly by position) | steady_wide | away (planners.GRASP_CHOICES)",
    )
    p.add_argument(
        "--carry-guard",
        action=argparse.BooleanOptionalAction,
        default=DEFAULT_CARRY_GUARD,
        help="in the carry (after the close and the retreat) the planner checks the stepped arm against the "
        "person's hand and backs away, gripper closed (PlannerConfig.carry_guard; the experts' default since "
        "version 8; --no-carry-guard: version 7's script alone)",
    )
    p.add_argument(
        "--hand-margin",
        type=float,
        default=0.0,
        help="metres the open gripper should keep from the person's hand at the grasp the insert goes for: "
        "of the grasps whose insertion corridor holds the TCP, one that keeps it where any does "
        "(PlannerConfig.hand_margin; 0: off, the experts' default; every candidate keeps 6 mm)",
    )
    p.add_argument(
        "--hand-check",
        default=DEFAULT_HAND_CHECK,
        help="which gripper the grasp candidates keep 6 mm from the person's hand with: points (the scene's "
        "sampled gripper), collision (also the gripper's collision shapes, where any candidate keeps it), "
        "insert (only the insert prefers those) or prefer (the reach goes for one of those where one is "
        "reachable, the insert prefers them) (PlannerConfig.hand_check; default since experts version 8: "
        f"{DEFAULT_HAND_CHECK})",
    )
    p.add_argument(
        "--goal-labels",
        action=argparse.BooleanOptionalAction,
        default=False,
        help="with --labels replan: also record the grasp each label heads for, in the frame's TCP frame "
        "(columns expert_grasp, expert_grasp_now, expert_grasp_valid): the targets of --policy.goal_head",
    )
    p.add_argument(
        "--act-by-label",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="the planner executes its state-based label each step (the default since experts version 5: a "
        "memoryless, reactive expert); --no-act-by-label: it follows its optimised plan (version 4)",
    )
    p.add_argument(
        "--object-source",
        default=None,
        help="a folder of your own meshes (OBJ/GLB/GLTF/STL/PLY) instead of the procedural objects; "
        "unusable files are skipped, each with its reason logged and listed in the dataset card",
    )
    p.add_argument(
        "--wrist-rgb",
        type=int,
        default=0,
        help="also store the wrist camera's RGB as observation.images.wrist, this many pixels square "
        "(needs --camera sapien; 0: none)",
    )
    p.add_argument("--push-to-hub", action="store_true", help="upload with LeRobot's push_to_hub at the end")
    known, _ = p.parse_known_args(argv)
    if known.recipe is not None:
        try:
            p.set_defaults(**read_recipe(known.recipe))
        except ValueError as exc:
            p.error(str(exc))
    a = p.parse_args(argv)
    for name in ("split", "planner", "num_scenes"):
        if getattr(a, name) is None:
            p.error(f"--{name.replace('_', '-')} is required (on the command line or in --recipe)")
    cfg = GenerateConfig(
        split=a.split,
        planner=a.planner,
        num_scenes=a.num_scenes,
        root=a.root,
        repo_id=a.repo_id,
        start=a.start,
        workers=a.workers,
        camera=a.camera,
        num_points=a.num_points,
        keep_failures=a.keep_failures,
        checkpoint_every=a.checkpoint_every,
        ray_address=a.ray_address,
        dart_fraction=a.dart_fraction,
        dart_steps=a.dart_steps,
        dart_translation=a.dart_translation,
        dart_rotation=a.dart_rotation,
        push_to_hub=a.push_to_hub,
        endpoints=a.endpoints,
        wrist_rgb=a.wrist_rgb,
        labels=a.labels,
        label_lead=a.label_lead,
        label_reach=a.label_reach,
        act_by_label=a.act_by_label,
        object_source=a.object_source,
        grasp_choice=a.grasp_choice,
        carry_guard=a.carry_guard,
        hand_margin=a.hand_margin,
        hand_check=a.hand_check,
        goal_labels=a.goal_labels,
    )
    try:
        cfg.validate()
    except ValueError as exc:
        p.error(str(exc))
    try:
        report = generate(cfg)
    except (ExpertVersionError, RecipeMismatchError) as exc:
        p.error(str(exc))
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
