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

Deterministic: the scenes, DART and the beta draws flow from the recipe's seed, and training is
``lerobot-train --seed``. Resumable after a kill at any point: generation resumes as ``genh2r-generate``
does (crash-safe checkpoints), a training or evaluation without its final file is run again from its
start, and ``dagger_state.json`` refuses a changed recipe.
"""

from __future__ import annotations

import argparse
import json
import logging
import shutil
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np

log = logging.getLogger("genh2r.dagger")

STATE_FILE = "dagger_state.json"
CURVE_FILE = "curve.json"


@dataclass(frozen=True)
class DaggerRound:
    """One round after the first: ``scenes`` new training scenes rolled out, then ``steps`` of training."""

    scenes: int
    beta: float
    steps: int


@dataclass(frozen=True)
class TrainSettings:
    batch_size: int = 32
    first_steps: int = 1500  # round 0, from scratch
    peak_lr: float = 1e-3  # round 0's; decayed on a cosine to decay_lr
    round_lr: float = 3e-4  # every later round's peak (fine-tuning the previous checkpoint)
    decay_lr: float = 1e-5
    num_workers: int = 2


@dataclass(frozen=True)
class DaggerRecipe:
    """What a DAgger run holds (a JSON file; ``datasets/dagger_*.json``)."""

    split: str = "simple_train"
    planner: str = "landmark"
    endpoints: str = "forecast"
    expert_scenes: int = 160  # round 0
    dart_fraction: float = 0.5  # round 0's share of DART episodes
    rounds: tuple[DaggerRound, ...] = ()
    train: TrainSettings = field(default_factory=TrainSettings)
    eval_split: str = "simple_test"
    eval_scenes: int = 24  # evaluated after every round
    seed: int = 1000
    workers: int = 2

    @classmethod
    def load(cls, path: Path) -> DaggerRecipe:
        """Read and check a recipe file; an error names the file, the field and what is allowed."""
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
        if self.eval_scenes < 1 or self.workers < 1 or self.train.first_steps < 1:
            raise ValueError(f"{path}: eval_scenes, workers and train.first_steps must be >= 1")

    def scene_range(self, round_index: int) -> tuple[int, int]:
        """(start, count) of the training scenes of a round: each round takes new ones."""
        start = self.expert_scenes + sum(r.scenes for r in self.rounds[: max(0, round_index - 1)])
        return (0, self.expert_scenes) if round_index == 0 else (start, self.rounds[round_index - 1].scenes)

    def to_dict(self) -> dict:
        return asdict(self)


# ----------------------------------------------------------------------------------------- the driver


@dataclass(frozen=True)
class PolicyDriverSpec:
    """A genh2r checkpoint driving DAgger episodes, mixed with the expert at rate ``beta`` (picklable: it
    goes to ``genh2r-generate``'s workers, which build the driver with ``make``)."""

    checkpoint: str
    beta: float
    seed: int

    def make(self, env) -> PolicyDriver:
        return PolicyDriver(self, env)


_POLICIES: dict[str, object] = {}  # per worker process: checkpoint -> loaded policy


class PolicyDriver:
    """The policy's action each step (through ``select_action``, as ``lerobot-eval`` runs it), or the
    expert's label with probability ``beta``; the close is always left to the policy's grasp rule."""

    def __init__(self, spec: PolicyDriverSpec, env):
        from .policies.genh2r.modeling_genh2r import GenH2RPolicy

        if spec.checkpoint not in _POLICIES:
            _POLICIES.clear()
            _POLICIES[spec.checkpoint] = GenH2RPolicy.from_pretrained(spec.checkpoint).eval()
        self.spec, self.env, self.policy = spec, env, _POLICIES[spec.checkpoint]
        self.rng = np.random.default_rng(spec.seed)

    def start(self, scene_index: int) -> None:
        self.policy.reset()
        self.rng = np.random.default_rng([self.spec.seed, scene_index])

    def act(self, obs: dict, label: np.ndarray | None, phase: str) -> np.ndarray:
        from .observation import policy_observation
        from .policies.genh2r.processor_genh2r import network_batch

        seen = policy_observation(self.env, obs)
        action = self.policy.select_action(network_batch(seen["pointcloud"], seen["agent_pos"]))[0].numpy()
        take_expert = self.rng.random() < self.spec.beta  # drawn every step: the draws do not shift
        if label is None or self.closed or phase == "close" or not take_expert:
            return action
        return np.asarray(label, np.float32)

    @property
    def closed(self) -> bool:
        return self.policy.grasp_started(0)


# ----------------------------------------------------------------------------------------- the run


class DaggerRun:
    def __init__(self, recipe: DaggerRecipe, out: Path, device: str = "cpu"):
        self.recipe, self.out, self.device = recipe, Path(out), device
        self.bin = Path(sys.executable).parent
        self.dataset = self.out / "dataset"
        self.out.mkdir(parents=True, exist_ok=True)
        self.state = self._load_state()

    # -- state
    def _load_state(self) -> dict:
        path = self.out / STATE_FILE
        if path.exists():
            state = json.loads(path.read_text())
            if state["recipe"] != self.recipe.to_dict():
                raise ValueError(
                    f"{path}: recipe differs from the one this run was started with; use a new --out, "
                    "or the recipe it records"
                )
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
            driver = PolicyDriverSpec(str(self.checkpoint(k - 1)), r.rounds[k - 1].beta, r.seed + k)
        cfg = GenerateConfig(
            split=r.split,
            planner=r.planner,
            num_scenes=count,
            start=start,
            root=self.dataset,
            repo_id="local/dagger",
            workers=r.workers,
            dart_fraction=r.dart_fraction,  # round 0's; a driven episode has no DART
            endpoints=r.endpoints,
            labels="replan",
            driver=driver,
            dagger_round=k,
        )
        marker = self.out / "data" / f"round_{k}.json"

        def work():
            report = generate(cfg)
            marker.parent.mkdir(parents=True, exist_ok=True)
            marker.write_text(json.dumps(report, indent=1))

        self._stage(f"data_round_{k}", marker, work)

    def train(self, k: int) -> None:
        r, t = self.recipe, self.recipe.train
        out = self.out / "train" / f"round_{k}"
        steps = t.first_steps if k == 0 else r.rounds[k - 1].steps
        peak = t.peak_lr if k == 0 else t.round_lr
        policy = ["--policy.type=genh2r"] if k == 0 else [f"--policy.path={self.checkpoint(k - 1)}"]
        args = [
            str(self.bin / "lerobot-train"),
            "--dataset.repo_id=local/dagger",
            f"--dataset.root={self.dataset}",
            *policy,
            f"--policy.device={self.device}",
            "--policy.push_to_hub=false",
            f"--steps={steps}",
            f"--batch_size={t.batch_size}",
            f"--output_dir={out}",
            f"--save_freq={steps}",
            f"--log_freq={max(1, steps // 20)}",
            f"--num_workers={t.num_workers}",
            "--wandb.enable=false",
            f"--seed={r.seed + k}",
            *cosine_schedule_args(steps, peak, t.decay_lr),
        ]

        def work():
            if out.exists():
                shutil.rmtree(out)  # an interrupted training starts again (lerobot-train refuses a full dir)
            _run(args, self.out / "logs" / f"train_round_{k}.log")

        self._stage(f"train_round_{k}", self.checkpoint(k), work)

    def evaluate(self, k: int) -> None:
        r = self.recipe
        out = self.out / "eval" / f"round_{k}"
        args = [
            str(self.bin / "lerobot-eval"),
            f"--policy.path={self.checkpoint(k)}",
            f"--policy.device={self.device}",
            "--env.type=genh2r",
            f"--env.split={r.eval_split}",
            f"--env.num_scenes={r.eval_scenes}",
            "--env.video_size=128",
            f"--eval.n_episodes={r.eval_scenes}",
            f"--eval.batch_size={min(r.workers, r.eval_scenes)}",
            f"--output_dir={out}",
        ]

        def work():
            if out.exists():
                shutil.rmtree(out)
            _run(args, self.out / "logs" / f"eval_round_{k}.log")

        self._stage(f"eval_round_{k}", out / "genh2r_metrics.json", work)

    def run(self) -> list[dict]:
        for k in range(len(self.recipe.rounds) + 1):
            self.generate(k)
            self.train(k)
            self.evaluate(k)
            self.write_curve()
        return self.write_curve()

    def write_curve(self) -> list[dict]:
        """S on the held-out scenes after each round, against the cumulative wall time of the run."""
        points, wall = [], 0.0
        for k in range(len(self.recipe.rounds) + 1):
            for stage in (f"data_round_{k}", f"train_round_{k}", f"eval_round_{k}"):
                wall += self.state["stages"].get(stage, {}).get("wall_s", 0.0)
            metrics = self.out / "eval" / f"round_{k}" / "genh2r_metrics.json"
            if not metrics.exists():
                break
            m = json.loads(metrics.read_text())
            m = m.get("metrics", m)
            points.append({"round": k, "wall_min": wall / 60, **_metric_summary(m)})
        (self.out / CURVE_FILE).write_text(json.dumps(points, indent=1))
        if points:
            held_out = f"{self.recipe.eval_split} 0-{self.recipe.eval_scenes - 1}"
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


def _metric_summary(m: dict) -> dict:
    keys = ("success_rate", "average_success", "hand_contact_rate", "drop_rate", "timeout_rate")
    return {k: m.get(k) for k in keys}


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
    a = p.parse_args(argv)
    try:
        recipe = DaggerRecipe.load(a.recipe)
        run = DaggerRun(recipe, a.out, a.device)
    except ValueError as exc:
        p.error(str(exc))
    print(json.dumps(run.run(), indent=1))


if __name__ == "__main__":
    main()
