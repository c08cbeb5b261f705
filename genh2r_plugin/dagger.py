"""genh2r-dagger: DAgger with the privileged expert, round by round, into one LeRobotDataset.

    genh2r-dagger --recipe datasets/dagger_simple_cpu.json --out outputs/dagger_simple_cpu

Round 0 is the expert's own demonstrations with state-based labels (``genh2r-generate --labels
replan``, DART on a share of them). Every later round rolls out the last checkpoint on new training
scenes, executing the expert's label instead of the policy's action with probability ``beta`` at each
step, labels every visited frame with the expert's state-based label (``HandoverPlanner.label``; the
executed action goes in ``executed_action``), appends the episodes to the same dataset with their
``dagger_round``, and fine-tunes the checkpoint on the whole dataset with ``lerobot-train``. After each
round the checkpoint is evaluated with ``lerobot-eval`` on held-out scenes, and ``curve.json`` /
``curve.png`` give S against wall time and round.

Deterministic: the scenes and their DART noise are functions of (split, index), the same for every seed;
the recipe's seed gives the beta draws and ``lerobot-train --seed`` (the initialisation and the batch
order), so two seeds of one recipe differ in training, on the same expert episodes. Resumable after a
kill at any point: generation resumes as ``genh2r-generate`` does (crash-safe checkpoints), a training or
evaluation without its final file is run again from its start (``--resume-training``: a training from
its last ``save_every`` checkpoint), and ``dagger_state.json`` refuses a
changed recipe. A recipe that only appends rounds to a run's goes on from it (its finished stages kept):
more rounds on a finished run. ``--data-from RUN`` takes round 0's demonstrations from another run whose
recipe makes the same ones, to compare training settings at equal data.
"""

from __future__ import annotations

import argparse
import json
import logging
import re
import shutil
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path

import numpy as np

from .constants import METRICS_FILE
from .demos import DEFAULT_CARRY_GUARD, DEFAULT_GRASP_CHOICE, DEFAULT_HAND_CHECK, DEFAULT_LABEL_REACH

log = logging.getLogger("genh2r.dagger")

STATE_FILE = "dagger_state.json"
STATE_ONLY_DATASET = "dataset_state"  # ACT's copy of the dataset without the point cloud, remade each round
CURVE_FILE = "curve.json"
# the recipe fields that decide round 0's demonstrations (the seed does not: the scenes and their DART noise
# are the split's); two recipes alike in these can share them (``--data-from``)
ROUND0_FIELDS = (
    "split",
    "planner",
    "endpoints",
    "expert_scenes",
    "dart_fraction",
    "label_lead",
    "label_reach",
    "grasp_choice",
    "carry_guard",
    "hand_margin",
    "hand_check",
    "act_by_label",
    "goal_labels",
)
# the rates of a genh2r_metrics.json that each curve point keeps
CURVE_RATES = ("success_rate", "average_success", "hand_contact_rate", "drop_rate", "timeout_rate")
# the training's last logged values each curve point keeps (``lerobot-train``'s log line: the losses, the
# turn the network and its labels make a step, and the seconds an update and a batch's loading took)
TRAIN_LOG_FIELDS = ("loss", "loss_action", "turn_deg", "label_turn_deg", "turn_error_deg", "updt_s", "data_s")
_LOG_VALUE = re.compile(r"(?P<name>\w+):(?P<value>-?[0-9.]+(?:e-?[0-9]+)?)(?=\s|$)")


@dataclass(frozen=True)
class DaggerRound:
    """One round after the first: ``scenes`` new training scenes rolled out, then ``steps`` of training.
    ``driver_policy``: the learner's fields set on the checkpoint while it drives this round, as
    ``lerobot-eval --policy.<name>=`` would (run-time ones, e.g. ``{"hand_shield_clearance": 0.015}``: the
    states it visits are those of the policy as it is evaluated); its training is unchanged."""

    scenes: int
    beta: float
    steps: int
    driver_policy: dict = field(default_factory=dict)


@dataclass(frozen=True)
class TrainSettings:
    batch_size: int = 32
    first_steps: int = 1500  # round 0, from scratch
    peak_lr: float = 1e-3  # round 0's; decayed on a cosine to decay_lr
    round_lr: float = 3e-4  # every later round's peak (fine-tuning the previous checkpoint)
    decay_lr: float = 1e-5
    num_workers: int = 2
    # a checkpoint every this many steps of round 0's training as well as its last (0: the last only), so
    # one long run gives closed-loop points along its schedule
    save_every: int = 0
    # genh2r policy fields set in every round's training (``--policy.<name>=<value>``), e.g.
    # {"near_object_weight": 4.0}; a name GenH2RConfig lacks is refused
    policy: dict = field(default_factory=dict)

    def policy_args(self) -> list[str]:
        """``--policy.<name>=<value>`` with each value as draccus reads it: JSON for all but strings
        (``true``, not Python's ``True``: a fine-tuning round's ``--policy.path`` overrides refuse it)."""
        return [f"--policy.{k}={v if isinstance(v, str) else json.dumps(v)}" for k, v in self.policy.items()]


@dataclass(frozen=True)
class DaggerRecipe:
    """What a DAgger run holds (a JSON file; ``datasets/dagger_*.json``)."""

    split: str = "simple_train"
    planner: str = "landmark"
    endpoints: str = "forecast"
    expert_scenes: int = 160  # round 0
    dart_fraction: float = 0.5  # round 0's share of DART episodes
    label_lead: int = 1  # the waypoint of a fresh path the state-based label steps to (genh2r-generate)
    # the reach label and the grasp rule (genh2r-generate --label-reach, --grasp-choice): the experts' own
    # by default (experts version 7: along, steady; a recipe written for versions 5-6 names straight, nearest)
    label_reach: str = DEFAULT_LABEL_REACH
    grasp_choice: str = DEFAULT_GRASP_CHOICE
    # the expert's carry checks the arm against the hand (genh2r-generate --carry-guard; the default since
    # experts version 8)
    carry_guard: bool = DEFAULT_CARRY_GUARD
    hand_margin: float = 0.0  # metres (genh2r-generate --hand-margin; 0: off, the default)
    hand_check: str = DEFAULT_HAND_CHECK  # the gripper the candidates keep clear of the hand (--hand-check)
    # every round also records the grasp each label heads for (genh2r-generate --goal-labels), for a
    # policy trained with "goal_head" in train.policy
    goal_labels: bool = False
    # round 0's expert executes its own labels (genh2r-generate --act-by-label, experts version 5): its
    # demonstrations are the labels the rounds give the learner's states, from one labeller; False: it
    # follows its plan (version 4)
    act_by_label: bool = True
    # the learner: the genh2r policy (point clouds), or LeRobot's ACT from privileged state (the robot
    # state and the object and hand poses) with policies/act/train_genh2r_small.json, on the same rounds
    policy: str = "genh2r"
    rounds: tuple[DaggerRound, ...] = ()
    train: TrainSettings = field(default_factory=TrainSettings)
    eval_split: str = "simple_test"
    eval_scenes: int = 24  # evaluated after every round
    # the first evaluated scene: on the training split, scenes no round trains on (tuning there leaves the
    # test splits for the report)
    eval_start: int = 0
    seed: int = 1000
    workers: int = 2

    @classmethod
    def load(cls, path: Path, seed: int | None = None) -> DaggerRecipe:
        """Read and check a recipe file; an error names the file, the field and what is allowed. ``seed``
        replaces the file's (one recipe, several seeds)."""
        try:
            raw = json.loads(Path(path).read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise ValueError(f"{path}: not a readable JSON recipe ({exc})") from exc
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(raw) - known)
        if unknown:
            raise ValueError(f"{path}: unknown field(s) {unknown}; allowed: {sorted(known)}")
        try:
            rounds = tuple(DaggerRound(**r) for r in raw.pop("rounds", []))
            train = TrainSettings(**raw.pop("train", {}))
        except TypeError as exc:
            raise ValueError(f"{path}: rounds / train: {exc}") from exc
        if seed is not None:
            raw["seed"] = seed
        recipe = cls(**raw, rounds=rounds, train=train)
        recipe.validate(path)
        return recipe

    def validate(self, path: Path | str = "recipe") -> None:
        from .scenes import check_split

        for name in ("split", "eval_split"):
            try:
                check_split(getattr(self, name))
            except ValueError as exc:
                raise ValueError(f"{path}: {name}: {exc}") from exc
        if self.expert_scenes < 1:
            raise ValueError(f"{path}: expert_scenes must be >= 1, got {self.expert_scenes}")
        if not 0.0 <= self.dart_fraction <= 1.0:
            raise ValueError(f"{path}: dart_fraction must be in [0, 1], got {self.dart_fraction}")
        for k, r in enumerate(self.rounds, 1):
            if r.scenes < 1 or r.steps < 1 or not 0.0 <= r.beta <= 1.0:
                raise ValueError(
                    f"{path}: rounds[{k - 1}] needs scenes >= 1, steps >= 1 and beta in [0, 1]; got {r}"
                )
        if self.label_lead < 1:
            raise ValueError(
                f"{path}: label_lead must be >= 1 (a fresh path's first waypoint), got {self.label_lead}"
            )
        if self.eval_scenes < 1 or self.workers < 1 or self.train.first_steps < 1:
            raise ValueError(f"{path}: eval_scenes, workers and train.first_steps must be >= 1")
        if not 0 <= self.train.save_every <= self.train.first_steps:
            raise ValueError(
                f"{path}: train.save_every must be in [0, train.first_steps = {self.train.first_steps}] "
                f"(0: the last checkpoint only), got {self.train.save_every}"
            )
        from lerobot.policies.act.configuration_act import ACTConfig

        from .demos.planners import GRASP_CHOICES, HAND_CHECKS, LABEL_REACH, MAX_HAND_MARGIN
        from .policies.genh2r.configuration_genh2r import GenH2RConfig

        if not isinstance(self.hand_margin, (int, float)) or not 0.0 <= self.hand_margin <= MAX_HAND_MARGIN:
            raise ValueError(
                f"{path}: hand_margin must be in [0, {MAX_HAND_MARGIN}] metres (0: off), "
                f"got {self.hand_margin!r}"
            )
        for name in ("act_by_label", "carry_guard", "goal_labels"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{path}: {name} must be true or false, got {getattr(self, name)!r}")
        if self.label_reach not in LABEL_REACH:
            raise ValueError(
                f"{path}: label_reach must be one of {list(LABEL_REACH)}, got {self.label_reach!r}"
            )
        if self.grasp_choice not in GRASP_CHOICES:
            raise ValueError(
                f"{path}: grasp_choice must be one of {list(GRASP_CHOICES)}, got {self.grasp_choice!r}"
            )
        if self.hand_check not in HAND_CHECKS:
            raise ValueError(
                f"{path}: hand_check must be one of {list(HAND_CHECKS)}, got {self.hand_check!r}"
            )
        learners = {"genh2r": GenH2RConfig, "act": ACTConfig}  # what the rounds train and roll out
        if self.policy not in learners:
            raise ValueError(f"{path}: policy must be one of {list(learners)}, got {self.policy!r}")
        allowed = {f.name for f in fields(learners[self.policy])}
        unknown = sorted(set(self.train.policy) - allowed)
        if unknown:
            raise ValueError(f"{path}: train.policy: unknown {self.policy} policy field(s) {unknown}")
        base = learners[self.policy](device="cpu")
        for k, r in enumerate(self.rounds):
            try:
                driver_config(base, r.driver_policy)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"{path}: rounds[{k}].driver_policy: {exc}") from exc
        if self.train.policy.get("goal_head") and not self.goal_labels:
            raise ValueError(
                f"{path}: train.policy.goal_head learns the labels' aimed grasps: set goal_labels"
            )
        if self.eval_start < 0:
            raise ValueError(f"{path}: eval_start must be >= 0, got {self.eval_start}")
        trained_end = sum(self.scene_range(len(self.rounds)))
        if self.eval_split == self.split and self.eval_start < trained_end:
            raise ValueError(
                f"{path}: eval_start: the rounds train on {self.split} scenes 0-{trained_end - 1}, so the "
                f"evaluated scenes must start at {trained_end} or later, got {self.eval_start}"
            )

    def scene_range(self, round_index: int) -> tuple[int, int]:
        """(start, count) of the training scenes of a round: each round takes new ones."""
        start = self.expert_scenes + sum(r.scenes for r in self.rounds[: max(0, round_index - 1)])
        return (0, self.expert_scenes) if round_index == 0 else (start, self.rounds[round_index - 1].scenes)

    def to_dict(self) -> dict:
        """The recipe as JSON holds it (tuples as lists), so a recorded recipe compares equal to its own."""
        return json.loads(json.dumps(asdict(self)))


# ----------------------------------------------------------------------------------------- the driver


@dataclass(frozen=True)
class PolicyDriverSpec:
    """A genh2r checkpoint driving DAgger episodes, mixed with the expert at rate ``beta`` (picklable: it
    goes to ``genh2r-generate``'s workers, which build the driver with ``make``)."""

    checkpoint: str
    beta: float
    seed: int
    policy: dict = field(default_factory=dict)  # the round's ``driver_policy``

    def make(self, env) -> PolicyDriver:
        return PolicyDriver(self, env)


def driver_config(config, overrides: dict):
    """``config`` with the fields in ``overrides`` set and checked as the config's own ``__post_init__``
    checks them; an unknown field or a value out of range is a ValueError that names it."""
    if not isinstance(overrides, dict):
        raise ValueError(f"must be an object of policy fields, got {overrides!r}")
    if not overrides:  # the checkpoint as it was saved, as a round drove before driver_policy existed
        return config
    unknown = sorted(set(overrides) - {f.name for f in fields(config)})
    if unknown:
        raise ValueError(f"unknown {config.type} policy field(s) {unknown}")
    lists = {k: tuple(v) if isinstance(v, list) else v for k, v in overrides.items()}  # JSON has no tuples
    return replace(config, **lists)


@dataclass(frozen=True)
class LoadedPolicy:
    """A checkpoint as a driver runs it. ``preprocess`` is None for genh2r, whose network batch is built
    from the raw cloud and state (its processors pass them through); LeRobot's own policies normalise."""

    policy: object
    preprocess: object | None = None
    postprocess: object | None = None

    @property
    def is_genh2r(self) -> bool:
        return self.preprocess is None


def load_policy(checkpoint: str, overrides: dict | None = None) -> LoadedPolicy:
    """The policy of a ``lerobot-train`` pretrained folder, in eval mode on the CPU, with its processors;
    ``overrides``: config fields set on it (``driver_config``)."""
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors

    from .policies.genh2r.modeling_genh2r import GenH2RPolicy

    cfg = driver_config(PreTrainedConfig.from_pretrained(checkpoint), overrides or {})
    cfg.device = "cpu"
    if cfg.type == "genh2r":
        return LoadedPolicy(GenH2RPolicy.from_pretrained(checkpoint, config=cfg).eval())
    policy = get_policy_class(cfg.type).from_pretrained(checkpoint, config=cfg).eval()
    pre, post = make_pre_post_processors(
        cfg, pretrained_path=checkpoint, preprocessor_overrides={"device_processor": {"device": "cpu"}}
    )
    return LoadedPolicy(policy, pre, post)


_POLICIES: dict[str, LoadedPolicy] = {}  # per worker process: (checkpoint, overrides) -> loaded policy


class PolicyDriver:
    """The policy's action each step (through ``select_action``, as ``lerobot-eval`` runs it), or the
    expert's label with probability ``beta``. The close is always the policy's: genh2r's grasp rule, or
    the first gripper command below half open of a policy that outputs the gripper (ACT), the env's own
    close time; after it the expert labels no more."""

    def __init__(self, spec: PolicyDriverSpec, env):
        key = json.dumps([spec.checkpoint, spec.policy], sort_keys=True)
        if key not in _POLICIES:
            _POLICIES.clear()
            _POLICIES[key] = load_policy(spec.checkpoint, spec.policy)
        self.spec, self.env, self.loaded = spec, env, _POLICIES[key]
        self.policy = self.loaded.policy
        self.rng: np.random.Generator | None = None  # per episode, from the seed and the scene (start)
        self._commanded_close = False

    def start(self, scene_index: int) -> None:
        self.policy.reset()
        self.rng = np.random.default_rng([self.spec.seed, scene_index])
        self._commanded_close = False

    def policy_action(self, obs: dict) -> np.ndarray:
        """The policy's own 7D action from the env's observation."""
        import torch
        from lerobot.utils.constants import OBS_ENV_STATE, OBS_STATE

        from .observation import policy_observation
        from .policies.genh2r.processor_genh2r import network_batch

        seen = policy_observation(self.env, obs)
        if self.loaded.is_genh2r:
            return self.policy.select_action(network_batch(seen["pointcloud"], seen["agent_pos"]))[0].numpy()
        batch = {
            OBS_STATE: torch.from_numpy(seen["agent_pos"])[None],
            OBS_ENV_STATE: torch.from_numpy(seen["environment_state"])[None],
            "task": [""],
        }
        with torch.inference_mode():
            action = self.policy.select_action(self.loaded.preprocess(batch))
        return self.loaded.postprocess(action)[0].cpu().numpy().astype(np.float32)

    def act(self, obs: dict, label: np.ndarray | None, phase: str) -> np.ndarray:
        action = self.policy_action(obs)
        take_expert = self.rng.random() < self.spec.beta  # drawn every step: the draws do not shift
        if label is None or self.closed or phase == "close" or not take_expert:
            self._commanded_close = self._commanded_close or bool(action[6] < 0)
            return action
        return np.asarray(label, np.float32)

    @property
    def closed(self) -> bool:
        if self.loaded.is_genh2r:
            return self.policy.grasp_started(0)
        return self._commanded_close


# ----------------------------------------------------------------------------------------- the run


def _extends(recipe: dict, recorded: dict) -> bool:
    """Whether ``recipe`` is the recorded one with rounds appended (every other field the same, the
    recorded rounds its first ones): a finished run goes on with more DAgger rounds, its stages kept."""
    rounds, before = recipe["rounds"], recorded["rounds"]
    same_rest = {**recipe, "rounds": None} == {**recorded, "rounds": None}
    return same_rest and len(rounds) > len(before) and rounds[: len(before)] == before


def _recorded_recipe(state: dict) -> dict:
    """A run's recorded recipe (its ``dagger_state.json``), with each field added since the run started
    read as what the run did then: its default, or ``RECORDED_BEFORE_FIELD``'s value."""
    from .demos.generate import RECORDED_BEFORE_FIELD

    defaults = DaggerRecipe().to_dict() | RECORDED_BEFORE_FIELD
    recorded = {**defaults, **state["recipe"]}
    recorded["train"] = {**defaults["train"], **recorded["train"]}
    recorded["rounds"] = [{"driver_policy": {}, **r} for r in recorded["rounds"]]
    return recorded


class DaggerRun:
    def __init__(self, recipe: DaggerRecipe, out: Path, device: str = "cpu", resume_training: bool = False):
        self.recipe, self.out, self.device = recipe, Path(out), device
        self.resume_training = resume_training
        self.bin = Path(sys.executable).parent
        self.dataset = self.out / "dataset"
        self.out.mkdir(parents=True, exist_ok=True)
        self.state = self._load_state()

    # -- state
    def _load_state(self) -> dict:
        path = self.out / STATE_FILE
        if path.exists():
            state = json.loads(path.read_text())
            recorded, mine = _recorded_recipe(state), self.recipe.to_dict()
            if recorded != mine:
                if not _extends(mine, recorded):
                    raise ValueError(
                        f"{path}: recipe differs from the one this run was started with; use a new --out, "
                        "or the recipe it records (a recipe that only appends rounds to it goes on from it)"
                    )
                added = len(mine["rounds"]) - len(recorded["rounds"])
                log.info("%s: the recipe appends %d round(s) to the run's; going on from it", path, added)
                extension = {"rounds_before": len(recorded["rounds"]), "at": time.time()}
                state.setdefault("extended", []).append(extension)
                state["recipe"] = mine
            return state
        return {"recipe": self.recipe.to_dict(), "stages": {}}

    def _save(self) -> None:
        tmp = self.out / f"{STATE_FILE}.tmp"
        tmp.write_text(json.dumps(self.state, indent=1))
        tmp.replace(self.out / STATE_FILE)

    def _stage(self, name: str, done: Path, work) -> None:
        """Run ``work`` unless ``done`` exists; record its wall time."""
        if done.exists() and name in self.state["stages"]:
            return
        t0 = time.perf_counter()
        log.info("stage %s", name)
        work()
        self.state["stages"][name] = {"wall_s": time.perf_counter() - t0, "finished": time.time()}
        self._save()

    # -- the stages
    def checkpoint(self, k: int) -> Path:
        return self.out / "train" / f"round_{k}" / "checkpoints" / "last" / "pretrained_model"

    def generate(self, k: int) -> None:
        from .demos.generate import GenerateConfig, generate

        r = self.recipe
        start, count = r.scene_range(k)
        driver = None
        if k > 0:
            rnd = r.rounds[k - 1]
            driver = PolicyDriverSpec(str(self.checkpoint(k - 1)), rnd.beta, r.seed + k, rnd.driver_policy)
        cfg = GenerateConfig(
            split=r.split,
            planner=r.planner,
            num_scenes=count,
            start=start,
            root=self.dataset,
            repo_id=f"local/{self.dataset.name}",  # as lerobot_train_args names it
            workers=r.workers,
            dart_fraction=r.dart_fraction,  # round 0's; a driven episode has no DART
            endpoints=r.endpoints,
            labels="replan",
            label_lead=r.label_lead,
            label_reach=r.label_reach,
            grasp_choice=r.grasp_choice,
            carry_guard=r.carry_guard,
            hand_margin=r.hand_margin,
            hand_check=r.hand_check,
            goal_labels=r.goal_labels,
            act_by_label=r.act_by_label,  # one dataset, one recipe (a driven round's expert only labels)
            driver=driver,
            dagger_round=k,
        )
        marker = self.out / "data" / f"round_{k}.json"

        def work():
            report = generate(cfg)
            marker.parent.mkdir(parents=True, exist_ok=True)
            marker.write_text(json.dumps(report, indent=1))

        self._stage(f"data_round_{k}", marker, work)

    def take_round0_data(self, other: Path) -> None:
        """Round 0's demonstrations copied from another run (``other``, its ``--out``) whose recipe makes the
        same ones (``ROUND0_FIELDS``) with this code's experts and labeller: training settings compared
        at equal data without generating it twice. The stage keeps the other run's wall time."""
        from .demos import EXPERT_VERSION
        from .demos.generate import STATE_FILE as GENERATION_STATE
        from .demos.generate import ExpertVersionError, _check_version, sidecar
        from .demos.planners import LABEL_VERSION

        other = Path(other)
        stage = self.state["stages"].get("data_round_0")
        if stage is not None and stage.get("copied_from") == str(other.resolve()):
            return  # resumed: taken already
        if stage is not None or self.dataset.exists():
            raise ValueError(
                f"{self.out}: has round 0's demonstrations already; --data-from starts a new --out"
            )
        try:
            theirs = json.loads((other / STATE_FILE).read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise ValueError(
                f"--data-from {other}: no readable {STATE_FILE} (not a genh2r-dagger --out)"
            ) from exc
        if "data_round_0" not in theirs["stages"]:
            raise ValueError(f"--data-from {other}: its round 0's demonstrations are not finished")
        mine, recorded = self.recipe.to_dict(), _recorded_recipe(theirs)
        for name in ROUND0_FIELDS:
            if recorded[name] != mine[name]:
                raise ValueError(
                    f"--data-from {other}: {STATE_FILE}: recipe.{name} is {recorded[name]!r}, this recipe's "
                    f"is {mine[name]!r}: its round 0's demonstrations are not this recipe's"
                )
        source = other / "dataset"
        generation = json.loads((sidecar(source) / GENERATION_STATE).read_text())
        try:  # the check a resumed genh2r-generate makes: one dataset, one experts and labeller version
            _check_version(source, generation, "expert_version", EXPERT_VERSION, "experts")
            _check_version(source, generation, "label_version", LABEL_VERSION, "state-based labels")
        except ExpertVersionError as exc:
            raise ValueError(f"--data-from {other}: {exc}") from exc
        driven = sorted({v["dagger_round"] for v in generation["attempts"].values() if v.get("dagger_round")})
        if driven:  # the dataset is copied whole: it would bring another run's driven episodes along
            raise ValueError(
                f"--data-from {other}: its dataset holds the episodes of driven round(s) {driven} beside "
                "round 0's; take round 0 from a run that has not begun its rounds (a recipe with the same "
                "round 0 and no rounds), or generate it again: it is a function of the recipe"
            )
        log.info("round 0's demonstrations from %s", source)
        shutil.copytree(source, self.dataset)
        shutil.copytree(sidecar(source), sidecar(self.dataset))
        marker = self.out / "data" / "round_0.json"
        marker.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(other / "data" / "round_0.json", marker)
        self.state["stages"]["data_round_0"] = {
            **theirs["stages"]["data_round_0"],
            "copied_from": str(other.resolve()),
        }
        self._save()

    def train(self, k: int) -> None:
        from .reproduce.commands import baseline_args, lerobot_train_args, state_only_args

        r, t = self.recipe, self.recipe.train
        if not (self.dataset / "meta" / "info.json").exists():  # round 0 keeps the expert's successes only
            start, count = r.scene_range(0)
            raise RuntimeError(
                f"{self.dataset}: no episode to train on: the expert succeeded on none of {r.split} scenes "
                f"{start}-{start + count - 1} (round 0 keeps its successes only; "
                f"{self.out / 'data' / 'round_0.json'} has the outcomes); raise expert_scenes in the recipe"
            )
        out = self.out / "train" / f"round_{k}"
        steps = t.first_steps if k == 0 else r.rounds[k - 1].steps
        peak = t.peak_lr if k == 0 else t.round_lr
        if k > 0:
            policy = [f"--policy.path={self.checkpoint(k - 1)}"]
        elif r.policy == "genh2r":
            policy = ["--policy.type=genh2r"]
        else:  # the settings the baselines train with (the recipe's schedule below replaces their lr)
            policy = baseline_args(r.policy, steps)
        policy += t.policy_args()
        # LeRobot's own policies read no point cloud: they train on a copy without it (as genh2r-reproduce's)
        data = self.dataset if r.policy == "genh2r" else self.out / STATE_ONLY_DATASET
        args = lerobot_train_args(
            self.bin,
            data,
            policy,
            self.device,
            steps,
            t.batch_size,
            out,
            r.seed + k,
            t.num_workers,
            save_freq=t.save_every if k == 0 and t.save_every else None,
        )
        args += cosine_schedule_args(steps, peak, t.decay_lr)

        def work():
            if data != self.dataset:  # the whole dataset as it stands after this round's episodes
                if data.exists():
                    shutil.rmtree(data)
                _run(state_only_args(self.bin, self.dataset, data), self.out / "logs" / f"state_only_{k}.log")
            saved = interrupted_checkpoint(out) if self.resume_training else None
            if saved is not None:  # lerobot-train's own resume: the optimiser, schedule and data order
                log.info("train_round_%d resumes from its checkpoint at step %s", k, saved.name)
                resume = [
                    args[0],
                    f"--config_path={saved / 'pretrained_model' / 'train_config.json'}",
                    "--resume=true",
                    *(
                        a
                        for a in args
                        if a.startswith(("--dataset.root=", "--output_dir=", "--num_workers="))
                    ),
                ]
                _run(resume, self.out / "logs" / f"train_round_{k}_resumed.log")
                self.state.setdefault("resumed", {})[f"train_round_{k}"] = int(saved.name)
                return
            if out.exists():
                shutil.rmtree(out)  # an interrupted training starts again (lerobot-train refuses a full dir)
            _run(args, self.out / "logs" / f"train_round_{k}.log")

        self._stage(f"train_round_{k}", self.checkpoint(k), work)

    def evaluate(self, k: int) -> None:
        from .reproduce.commands import lerobot_eval_args

        r = self.recipe
        out = self.out / "eval" / f"round_{k}"
        args = lerobot_eval_args(
            self.bin, self.checkpoint(k), self.device, r.eval_split, r.eval_scenes, r.workers, 128, out
        )
        if r.eval_start:
            args.append(f"--env.scene_start={r.eval_start}")

        def work():
            if out.exists():
                shutil.rmtree(out)
            _run(args, self.out / "logs" / f"eval_round_{k}.log")

        self._stage(f"eval_round_{k}", out / METRICS_FILE, work)

    def run(self) -> list[dict]:
        points: list[dict] = []
        for k in range(len(self.recipe.rounds) + 1):
            self.generate(k)
            self.train(k)
            self.evaluate(k)
            points = self.write_curve()
        return points

    def write_curve(self) -> list[dict]:
        """S on the held-out scenes after each round, against the cumulative wall time of the run."""
        points, wall = [], 0.0
        for k in range(len(self.recipe.rounds) + 1):
            for stage in (f"data_round_{k}", f"train_round_{k}", f"eval_round_{k}"):
                wall += self.state["stages"].get(stage, {}).get("wall_s", 0.0)
            metrics = self.out / "eval" / f"round_{k}" / METRICS_FILE
            if not metrics.exists():
                break
            m = json.loads(metrics.read_text())
            point = {"round": k, "wall_min": wall / 60, **_metric_summary(m)}
            logged = last_train_values(self.out / "logs" / f"train_round_{k}.log")
            points.append({**point, "train": logged} if logged else point)
        (self.out / CURVE_FILE).write_text(json.dumps(points, indent=1))
        if points:
            r = self.recipe
            held_out = f"{r.eval_split} {r.eval_start}-{r.eval_start + r.eval_scenes - 1}"
            plot_curve(points, self.out / "curve.png", held_out)
        return points


def cosine_schedule_args(steps: int, peak_lr: float, decay_lr: float) -> list[str]:
    """lerobot-train flags for Adam (the policy's weight decay) on a cosine from ``peak_lr`` to ``decay_lr``:
    at batch 32 a constant 1e-3 stops fitting after a few epochs (docs: "Does more data help open loop?")."""
    return [
        "--use_policy_training_preset=false",
        "--optimizer.type=adam",
        f"--optimizer.lr={peak_lr}",
        "--optimizer.weight_decay=1e-4",
        "--scheduler.type=cosine_decay_with_warmup",
        "--scheduler.num_warmup_steps=0",
        f"--scheduler.num_decay_steps={steps}",
        f"--scheduler.peak_lr={peak_lr}",
        f"--scheduler.decay_lr={decay_lr}",
    ]


def last_train_values(log: Path) -> dict[str, float]:
    """``TRAIN_LOG_FIELDS`` from the last ``lerobot-train`` log line (``step:2K smpl:128K ...
    loss_action:0.022 turn_deg:1.652 ...``); empty when the log is missing or holds no such line."""
    if not log.exists():
        return {}
    lines = [ln for ln in log.read_text(errors="replace").replace("\r", "\n").splitlines() if "smpl:" in ln]
    if not lines:
        return {}
    values = {m["name"]: m["value"] for m in _LOG_VALUE.finditer(lines[-1])}
    return {name: float(values[name]) for name in TRAIN_LOG_FIELDS if name in values}


def _metric_summary(m: dict) -> dict:
    return {k: m.get(k) for k in CURVE_RATES}


def interrupted_checkpoint(out: Path) -> Path | None:
    """The last checkpoint an interrupted ``lerobot-train`` into ``out`` saved with its training state
    (``save_every``), or None: nothing to resume from."""
    last = out / "checkpoints" / "last"
    if (
        not (last / "training_state").is_dir()
        or not (last / "pretrained_model" / "train_config.json").exists()
    ):
        return None
    return last.resolve()


def _run(args: list[str], log_path: Path) -> None:
    log_path.parent.mkdir(parents=True, exist_ok=True)
    with log_path.open("w") as f:
        proc = subprocess.run(args, stdout=f, stderr=subprocess.STDOUT)
    if proc.returncode != 0:
        tail = log_path.read_text().splitlines()[-20:]
        raise RuntimeError(f"{args[0]} failed (exit {proc.returncode}); {log_path}:\n" + "\n".join(tail))


def plot_curve(points: list[dict], path: Path, label: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.6))
    x = [p["wall_min"] for p in points]
    ax.plot(x, [p["success_rate"] for p in points], "o-", label="S")
    ax.plot(x, [p["average_success"] for p in points], "s--", label="AS")
    for p in points:
        ax.annotate(f"round {p['round']}", (p["wall_min"], p["success_rate"]), fontsize=7)
    ax.set_xlabel("wall time of the run (min, 2 cores)")
    ax.set_ylabel(f"% on {label}")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    p = argparse.ArgumentParser(
        prog="genh2r-dagger", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--recipe", type=Path, required=True, help="a recipe: datasets/dagger_*.json")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--device", default="cpu")
    p.add_argument(
        "--seed",
        type=int,
        default=None,
        help="replaces the recipe's seed (the beta draws and lerobot-train's seed; the scenes and their DART "
        "noise are the split's, the same for every seed): one recipe, several seeds; the run records it",
    )
    p.add_argument(
        "--ship",
        type=Path,
        default=None,
        help="after the run, copy its last checkpoint here with a model card (e.g. policies/genh2r/NAME)",
    )
    p.add_argument(
        "--ship-policy",
        type=json.loads,
        default=None,
        help='with --ship: run-time policy fields set in the shipped config, e.g. \'{"still_region_z": '
        "[-0.045, 0.01]}' (the grasp rule's; the card names them)",
    )
    p.add_argument(
        "--data-from",
        type=Path,
        default=None,
        help="take round 0's demonstrations from another run's --out whose recipe makes the same ones "
        "(it differs in train, eval or seed): an A/B of training settings at equal data",
    )
    p.add_argument(
        "--resume-training",
        action="store_true",
        help="a round's training killed after one of its save_every checkpoints goes on from the last one "
        "(lerobot-train --resume: its optimiser, schedule and data order) instead of starting again. Not "
        "bit-identical to an uninterrupted training (in tests/test_dagger.py the resumed step's weights "
        "differ by up to 1e-3), so neither are the rounds after it: dagger_state.json records the step",
    )
    a = p.parse_args(argv)
    try:
        recipe = DaggerRecipe.load(a.recipe, a.seed)
        run = DaggerRun(recipe, a.out, a.device, a.resume_training)
        if a.data_from is not None:
            run.take_round0_data(a.data_from)
    except ValueError as exc:
        p.error(str(exc))
    print(json.dumps(run.run(), indent=1))
    if a.ship is not None:
        print(f"shipped {ship(a.out, a.ship, str(a.recipe), a.ship_policy)}")


if __name__ == "__main__":
    main()


# ----------------------------------------------------------------------------------------- shipping

MODEL_CARD = """---
library_name: lerobot
tags: [genh2r, handover, point-cloud, maniskill, dagger]
license: apache-2.0
---
# {name}: the genh2r policy, {made} on `{split}`

The forecast-aided 4D point-cloud policy of GenH2R (`--policy.type=genh2r`, genh2r-lerobot), trained on a
2-core CPU from nothing by `genh2r-dagger` with the recipe below: the landmark expert's demonstrations with
state-based labels{experts}{then}.

## Evaluated (scenes no training or tuning used)

| evaluation | split | scenes | S | T (s) | AS | hand contact | drop | timeout |
|---|---|---|---|---|---|---|---|---|
{report_rows}

```bash
lerobot-eval --policy.path=policies/genh2r/{name} --env.type=genh2r --env.split=simple_test \\
    --env.num_scenes=100 --eval.n_episodes=100 --eval.batch_size=2 --output_dir=outputs/eval_{name}
```

## How it was made

`genh2r-dagger --recipe {recipe_path} --seed {seed} --out DIR` (commit `{commit}`), {wall_min:.0f} min on 2
CPU cores:

```json
{recipe}
```

## After each round (tuning: `{eval_split}` scenes {first_eval}-{last_eval})

| round | wall time (min) | S | AS | hand contact | drop | timeout |
|---|---|---|---|---|---|---|
{curve_rows}

{run_time}How it compares with the project's other checkpoints: `docs/results_dagger.md`.
"""


def report_rows(run_dir: Path) -> str:
    """The card's table: each ``lerobot-eval --output_dir=RUN/eval_NAME`` of the run's last checkpoint, then,
    for a split evaluated in several parts (halves run side by side), the parts pooled episode by episode."""
    from .sim.metrics import metrics_of_records

    rows, parts = [], {}  # parts: split -> the episodes of each of its evaluations
    for path in sorted(Path(run_dir).glob(f"eval_*/{METRICS_FILE}")):
        m = json.loads(path.read_text())
        env, n = m["env"], m["num_episodes"]
        first = int(env.get("scene_start", 0))
        rows.append(_report_row(path.parent.name, env["split"], f"{first}-{first + n - 1}", m))
        parts.setdefault(env["split"], []).append(m["episodes"])
    for split, evaluations in parts.items():
        if len(evaluations) < 2:
            continue
        episodes = [e for part in evaluations for e in part]
        scenes = sorted(e["scene_index"] for e in episodes)
        contiguous = scenes == list(range(scenes[0], scenes[-1] + 1))
        pooled = metrics_of_records(episodes).to_dict()
        span = f"{scenes[0]}-{scenes[-1]}" if contiguous else f"{len(scenes)} episodes"
        rows.append(_report_row(f"**all of {split}**", split, span, pooled))
    return "\n".join(rows) or "| not evaluated yet | | | | | | | | |"


def _report_row(name: str, split: str, scenes: str, m: dict) -> str:
    t = m["mean_success_time"]
    time_s = "" if t is None or np.isnan(t) else f"{t:.2f}"  # no successes: null in the file, nan pooled
    return (
        f"| {name} | {split} | {scenes} | {m['success_rate']:.1f} | {time_s} | {m['average_success']:.1f} | "
        f"{m['hand_contact_rate']:.1f} | {m['drop_rate']:.1f} | {m['timeout_rate']:.1f} |"
    )


def _experts_version(dataset: Path) -> str:
    """ " (experts version N)" as the run's dataset records it, or "" where it records none."""
    from .demos.generate import STATE_FILE as GENERATION_STATE
    from .demos.generate import sidecar

    path = sidecar(dataset) / GENERATION_STATE
    version = json.loads(path.read_text()).get("expert_version") if path.exists() else None
    return "" if version is None else f" (experts version {version})"


def ship(run_dir: Path, dest: Path, recipe_path: str, run_time: dict | None = None) -> Path:
    """Copy a finished run's last checkpoint to ``dest`` (LeRobot's pretrained folder) with a model card.
    ``run_time``: policy fields that act only at run time (the grasp rule's, e.g. ``still_region_z``) set in
    the shipped ``config.json``, as ``lerobot-eval --policy.<name>=`` sets them; the card names them."""
    run_dir, dest = Path(run_dir), Path(dest)
    state = json.loads((run_dir / STATE_FILE).read_text())
    recipe = state["recipe"]
    if recipe.get("policy", "genh2r") != "genh2r":
        raise ValueError(f"{run_dir / STATE_FILE}: policy {recipe['policy']!r}; --ship is for genh2r runs")
    last = len(recipe["rounds"])
    source = run_dir / "train" / f"round_{last}" / "checkpoints" / "last" / "pretrained_model"
    if not (source / "model.safetensors").exists():
        raise FileNotFoundError(f"{source}: the run's last round has no checkpoint yet")
    if dest.exists():
        shutil.rmtree(dest)
    shutil.copytree(source, dest, ignore=shutil.ignore_patterns("train_config.json"))
    run_time = dict(run_time or {})
    from .policies.genh2r.configuration_genh2r import GenH2RConfig

    unknown = sorted(set(run_time) - {f.name for f in fields(GenH2RConfig)})
    if unknown:
        raise ValueError(f"--ship-policy: unknown genh2r policy field(s) {unknown}")
    config = json.loads((dest / "config.json").read_text())
    # a fine-tuned round records the checkpoint it started from, a path on the machine that ran it
    config["pretrained_path"] = None
    (dest / "config.json").write_text(json.dumps(config | run_time, indent=4))
    GenH2RConfig.from_pretrained(dest)  # the values are checked as lerobot-eval will read them
    curve = json.loads((run_dir / CURVE_FILE).read_text())
    rows = "\n".join(
        f"| {p['round']} | {p['wall_min']:.0f} | {p['success_rate']:.1f} | {p['average_success']:.1f} | "
        f"{p['hand_contact_rate']:.1f} | {p['drop_rate']:.1f} | {p['timeout_rate']:.1f} |"
        for p in curve
    )
    from .reproduce.commands import current_commit

    commit = current_commit()
    first_eval = recipe.get("eval_start", 0)  # a run recorded before eval_start existed: 0
    (dest / "README.md").write_text(
        MODEL_CARD.format(
            name=dest.name,
            made=f"after {last} DAgger rounds" if last else "trained on the expert's demonstrations",
            then=", then rounds of the policy driving and the expert labelling" if last else "",
            experts=_experts_version(run_dir / "dataset"),
            report_rows=report_rows(run_dir),
            split=recipe["split"],
            recipe_path=recipe_path,
            seed=recipe["seed"],  # the run's, which --seed may have set over the recipe file's
            commit=commit or "unknown",
            wall_min=sum(s["wall_s"] for s in state["stages"].values()) / 60,
            recipe=json.dumps(recipe, indent=1),
            eval_split=recipe["eval_split"],
            first_eval=first_eval,
            last_eval=first_eval + recipe["eval_scenes"] - 1,
            curve_rows=rows,
            run_time=(
                f"Set at shipping, for run time only (as trained): `{json.dumps(run_time)}`.\n\n"
                if run_time
                else ""
            ),
        )
    )
    return dest
