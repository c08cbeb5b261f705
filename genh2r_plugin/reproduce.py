"""genh2r-reproduce: scenes -> demonstrations -> training -> evaluation, stage by stage, resumable.

Every stage is one of the user-facing commands (``genh2r-generate``, ``lerobot-train``,
``lerobot-eval``) run as a process, so a result here is what a user gets from the same commands. A
finished stage leaves a marker in ``<out>/stages/``; a re-run skips it. Each stage's output goes to
``<out>/logs/<stage>.log`` and the progress to ``<out>/reproduce.log``. At the end the metrics of every
evaluation are gathered into ``results.md`` and ``results.json``.

    genh2r-reproduce --scale tiny --out outputs/reproduce_tiny
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

log = logging.getLogger("genh2r.reproduce")


@dataclass(frozen=True)
class Scale:
    demo_split: str
    demo_scenes: int  # attempted expert episodes per planner (successes are kept)
    planners: tuple[str, ...]
    steps: int  # training steps per policy
    batch_size: int
    eval_split: str
    eval_episodes: int
    expert_eval_episodes: int  # expert rows of the table, on the evaluation split
    baselines: tuple[str, ...] = ("act",)


SCALES = {
    # CI-sized minutes: a smoke test of every stage
    "tiny": Scale("simple_train", 16, ("landmark",), 40, 16, "simple_test", 4, 4),
    # 2-core CPU, a few hours; the distilled policies on the simple split
    "small": Scale(
        "simple_train",
        300,
        ("destination", "dense", "landmark"),
        2000,
        64,
        "simple_test",
        144,
        144,
        ("act", "diffusion"),
    ),
    # a workstation or a Ray cluster (--ray-address); t0 as in the paper, at a tenth of its data
    "medium": Scale(
        "t0_train",
        10_000,
        ("destination", "dense", "landmark"),
        20_000,
        256,
        "t0_test",
        3260,
        1000,
        ("act", "diffusion"),
    ),
    # the paper's scale: ~1M demonstrations, 80k steps of 256
    "paper": Scale(
        "t0_train",
        1_000_000,
        ("destination", "dense", "landmark"),
        80_000,
        256,
        "t0_test",
        3260,
        3260,
        ("act", "diffusion"),
    ),
}


class Pipeline:
    def __init__(self, out: Path, workers: int, device: str, ray_address: str | None):
        self.out, self.workers, self.device, self.ray_address = out, workers, device, ray_address
        self.bin = Path(sys.executable).parent
        for sub in ("stages", "logs"):
            (out / sub).mkdir(parents=True, exist_ok=True)

    def stage(self, name: str, args: list[str]) -> None:
        marker = self.out / "stages" / f"{name}.json"
        if marker.exists():
            log.info("stage %-28s done before, skipped", name)
            return
        log.info("stage %-28s running: %s", name, " ".join(args))
        t0 = time.time()
        env = {**os.environ, "HF_HUB_OFFLINE": os.environ.get("HF_HUB_OFFLINE", "1")}
        with (self.out / "logs" / f"{name}.log").open("w") as f:
            rc = subprocess.run(args, stdout=f, stderr=subprocess.STDOUT, env=env).returncode
        if rc != 0:
            raise RuntimeError(f"stage {name} failed (exit {rc}); see {self.out / 'logs' / f'{name}.log'}")
        marker.write_text(json.dumps({"command": args, "wall_s": time.time() - t0}, indent=1))
        log.info("stage %-28s done in %.0f s", name, time.time() - t0)

    def generate(
        self, name: str, split: str, planner: str, scenes: int, root: Path, keep_failures: bool
    ) -> None:
        args = [
            str(self.bin / "genh2r-generate"),
            "--split",
            split,
            "--planner",
            planner,
            "--num-scenes",
            str(scenes),
            "--workers",
            str(self.workers),
            "--root",
            str(root),
            "--repo-id",
            f"local/{root.name}",
        ]
        if keep_failures:
            args.append("--keep-failures")
        if self.ray_address:
            args += ["--ray-address", self.ray_address]
        self.stage(name, args)

    def train(self, name: str, dataset: Path, policy_args: list[str], steps: int, batch_size: int) -> Path:
        out = self.out / "train" / name
        self.stage(
            f"train_{name}",
            [
                str(self.bin / "lerobot-train"),
                f"--dataset.repo_id=local/{dataset.name}",
                f"--dataset.root={dataset}",
                *policy_args,
                f"--policy.device={self.device}",
                "--policy.push_to_hub=false",
                f"--steps={steps}",
                f"--batch_size={batch_size}",
                f"--output_dir={out}",
                f"--save_freq={steps}",
                f"--log_freq={max(1, steps // 20)}",
                "--num_workers=2",
                "--wandb.enable=false",
                "--seed=1000",
            ],
        )
        return out / "checkpoints" / "last" / "pretrained_model"

    def evaluate(self, name: str, model: Path, split: str, episodes: int) -> Path:
        out = self.out / "eval" / name
        self.stage(
            f"eval_{name}",
            [
                str(self.bin / "lerobot-eval"),
                f"--policy.path={model}",
                f"--policy.device={self.device}",
                "--env.type=genh2r",
                f"--env.split={split}",
                f"--env.num_scenes={episodes}",
                f"--eval.n_episodes={episodes}",
                f"--eval.batch_size={min(self.workers, episodes)}",
                f"--output_dir={out}",
            ],
        )
        return out


def run(
    scale_name: str, out: Path, workers: int = 2, device: str = "cpu", ray_address: str | None = None
) -> dict:
    scale = SCALES[scale_name]
    p = Pipeline(out, workers, device, ray_address)
    started = time.time()
    rows = []
    for planner in scale.planners:  # the experts themselves, on the evaluation scenes
        root = out / "expert_eval" / f"{scale.eval_split}_{planner}"
        p.generate(f"expert_{planner}", scale.eval_split, planner, scale.expert_eval_episodes, root, True)
        report = json.loads((root.with_name(root.name + ".genh2r") / "generation_report.json").read_text())
        rows.append({"method": f"{planner} planner (expert, privileged)", **report["metrics"]})
    for planner in scale.planners:
        data = out / "data" / f"{scale.demo_split}_{planner}"
        p.generate(f"demos_{planner}", scale.demo_split, planner, scale.demo_scenes, data, False)
        policies = [("genh2r", ["--policy.type=genh2r"])]
        if planner == "landmark":  # LeRobot's own policies on the same demonstrations
            policies += [(b, _baseline_args(b)) for b in scale.baselines]
        for policy, args in policies:
            name = f"{policy}_{planner}"
            model = p.train(name, data, args, scale.steps, scale.batch_size)
            metrics = json.loads(
                (
                    p.evaluate(name, model, scale.eval_split, scale.eval_episodes) / "genh2r_metrics.json"
                ).read_text()
            )
            rows.append({"method": f"{policy} from {planner} demonstrations", **metrics})
    results = {
        "scale": scale_name,
        "config": asdict(scale),
        "commit": subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True
        ).stdout.strip(),
        "wall_s": time.time() - started,
        "rows": rows,
    }
    (out / "results.json").write_text(json.dumps(results, indent=2, default=str))
    (out / "results.md").write_text(_markdown(results))
    log.info("results: %s", out / "results.md")
    return results


def _baseline_args(name: str) -> list[str]:
    if name == "act":
        return [
            "--policy.type=act",
            "--policy.chunk_size=10",
            "--policy.n_action_steps=1",
            "--policy.temporal_ensemble_coeff=0.01",
        ]
    if name == "diffusion":
        return [
            "--policy.type=diffusion",
            "--policy.n_obs_steps=2",
            "--policy.horizon=16",
            "--policy.n_action_steps=4",
        ]
    raise ValueError(f"unknown baseline {name!r}; allowed: act, diffusion")


def _markdown(results: dict) -> str:
    s = results["config"]
    lines = [
        f"# Results at scale `{results['scale']}`",
        "",
        f"Produced by `genh2r-reproduce --scale {results['scale']}` at commit `{results['commit']}` in "
        f"{results['wall_s'] / 60:.0f} min. Demonstrations: {s['demo_scenes']} attempted scenes of "
        f"`{s['demo_split']}` per planner (successes kept); training: {s['steps']} steps of "
        f"{s['batch_size']}; "
        f"evaluation: the first {s['eval_episodes']} scenes of `{s['eval_split']}` (experts: "
        f"{s['expert_eval_episodes']}). Seed 1000. S and AS in percent, T in seconds.",
        "",
        "| method | S | T | AS | hand contact | drop | timeout | episodes |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in results["rows"]:
        t = r.get("mean_success_time")
        t = "-" if t is None or t != t else f"{t:.2f}"
        lines.append(
            f"| {r['method']} | {r['success_rate']:.1f} | {t} | {r['average_success']:.1f} | "
            f"{r['hand_contact_rate']:.1f} | {r['drop_rate']:.1f} | {r['timeout_rate']:.1f} | "
            f"{r['num_episodes']} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(
        prog="genh2r-reproduce", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--scale", choices=sorted(SCALES), default="tiny")
    ap.add_argument("--out", type=Path, default=None, help="default: outputs/reproduce_<scale>")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--ray-address", default=None)
    a = ap.parse_args(argv)
    if a.workers < 1:
        ap.error(f"--workers must be >= 1, got {a.workers}")
    out = a.out or Path("outputs") / f"reproduce_{a.scale}"
    out.mkdir(parents=True, exist_ok=True)
    logging.basicConfig(
        level=logging.INFO,
        format="%(asctime)s %(message)s",
        handlers=[logging.StreamHandler(), logging.FileHandler(out / "reproduce.log")],
    )
    print(
        (Path(out) / "results.md").read_text()
        if run(a.scale, out, a.workers, a.device, a.ray_address)
        else ""
    )


if __name__ == "__main__":
    main()
