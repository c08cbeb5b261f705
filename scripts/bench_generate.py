"""Benchmark demonstration generation: successful demos per core-hour per planner, the time split
(physics, camera, IK, optimisation, collision shapes, dataset writing), bytes per frame on disk, and
1 -> 2 worker scaling.

    .venv/bin/python scripts/bench_generate.py [--split simple_test] [--scenes 16] [--planners landmark]
        [--scaling-scenes 24] [--no-act-by-label --label-reach path]   # the last two: version 4's experts
        [--object-cache fresh] [--label-reach straight --grasp-choice nearest]   # the version-6 experts
        [--planners --scaling-baseline ../old]   # only the scaling, against another checkout's

A scene's object gets its collision shapes (CoACD's convex parts), its robot grasps and the hand's grasp
the first time a machine loads it, and from the on-disk cache after (``$GENH2R_CACHE``).
``--object-cache warm`` (the default) times scenes whose objects are cached, as a rerun does; ``fresh``
starts with no per-object entry (``GENH2R_CACHE`` in a temporary folder: no collision shapes, grasps or
exported meshes; the machine's once-only entries, the forecaster's fit and the robot files, linked in),
as a run over new scenes does: nearly every scene brings an object of its own, so that is a long run's
steady state on scenes this machine has not generated.

Prints a table and writes JSON. Numbers from one run on a shared machine: compare ratios.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
import time
from pathlib import Path

TIME_KEYS = ("reset", "collision shapes", "physics", "camera", "ik", "optimisation", "writing", "rest")


class Timers:
    def __init__(self):
        self.t = {}

    def wrap(self, name, fn):
        def inner(*a, **k):
            t0 = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                self.t[name] = self.t.get(name, 0.0) + time.perf_counter() - t0

        return inner


def time_split(split: str, planner: str, scenes: list[int], options: dict | None = None) -> dict:
    """Run the expert in-process with timers around each stage, writing a real dataset."""
    import gymnasium as gym
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    import genh2r_plugin  # noqa: F401
    from genh2r_plugin.constants import FPS
    from genh2r_plugin.demos import ik as ik_mod
    from genh2r_plugin.demos import planners as planners_mod
    from genh2r_plugin.demos.scripted import ScriptedHandover
    from genh2r_plugin.demos.writer import (
        add_object_motions,
        dataset_features,
        frame_from_step,
    )
    from genh2r_plugin.lerobot_compat import skip_image_embedding_without_images
    from genh2r_plugin.sim import assets

    torch.set_num_threads(1)
    skip_image_embedding_without_images()  # as genh2r-generate does
    timers = Timers()
    ik_mod.ArmIK.solve = timers.wrap("ik", ik_mod.ArmIK.solve)
    planners_mod.optimize_path = timers.wrap("optimisation", planners_mod.optimize_path)
    assets.convex_parts = timers.wrap("collision shapes", assets.convex_parts)  # inside the reset
    assets.mesh_files.cache_clear()  # this process's memo of the shapes: the on-disk cache decides
    env = gym.make("GenH2R-Handover-v0", split=split)
    u = env.unwrapped
    root = Path(tempfile.mkdtemp()) / "ds"
    ds = LeRobotDataset.create(
        "local/bench", fps=FPS, features=dataset_features(), root=root, use_videos=False
    )
    fields = {k: v for k, v in (options or {}).items() if k != "grasp_choice"}
    if options and "grasp_choice" in options:  # a named rule: the PlannerConfig fields it sets
        fields.update(planners_mod.grasp_choice_fields(options["grasp_choice"]))
    frames_kept, successes, t_start = 0, 0, time.perf_counter()
    for idx in scenes:
        t0 = time.perf_counter()
        env.reset(options={"scene_index": idx})  # builds the scene's PhysX world afresh
        timers.t["reset"] = timers.t.get("reset", 0.0) + time.perf_counter() - t0
        u.scene.step = timers.wrap("physics", u.scene.step)
        u.point_cloud = timers.wrap("camera", type(u).point_cloud.__get__(u))
        expert = (
            ScriptedHandover(env)
            if planner == "scripted"
            else planners_mod.HandoverPlanner(env, planners_mod.PlannerConfig(planner, **fields))
        )
        obs, info = u.get_obs(), u.get_info()
        frames = []
        while True:
            action = expert.act()
            frames.append(frame_from_step(env, obs, info, action))
            obs, _, term, trunc, info = env.step(action)
            if term or trunc:
                break
        if bool(info["success"]):
            t0 = time.perf_counter()
            for f in add_object_motions(frames):  # the tracker's motions count as writing
                ds.add_frame(f)
            ds.save_episode()
            timers.t["writing"] = timers.t.get("writing", 0.0) + time.perf_counter() - t0
            successes += 1
            frames_kept += len(frames)
    t0 = time.perf_counter()
    ds.finalize()
    timers.t["writing"] = timers.t.get("writing", 0.0) + time.perf_counter() - t0
    wall = time.perf_counter() - t_start
    env.close()
    data_bytes = sum(f.stat().st_size for f in (root / "data").rglob("*.parquet")) if successes else 0
    shutil.rmtree(root.parent, ignore_errors=True)
    split_s = {k: v for k, v in timers.t.items()}
    split_s["reset"] -= split_s.get("collision shapes", 0.0)  # counted on its own
    split_s["rest"] = wall - sum(split_s.values())
    return {
        "planner": planner,
        "scenes": len(scenes),
        "successes": successes,
        "wall_s": wall,
        "demos_per_core_hour": successes / wall * 3600,
        "bytes_per_frame": data_bytes / max(frames_kept, 1),
        "time_split_s": split_s,
    }


def scaling(
    split: str, planner: str, scenes: int, options: dict | None = None, checkout: Path | None = None
) -> dict:
    """Wall time of the ``genh2r-generate`` command with 1 and with 2 worker processes, each on the first
    ``scenes // 3`` and on the first ``scenes`` scenes.

    Each run is a fresh process, as a user runs it, so every run pays the imports and the workers'
    start-up. ``speedup`` is the ratio of the walls on ``scenes``; ``marginal_speedup`` the ratio of the
    extra wall the last two thirds of the scenes cost, i.e. the speed-up of a long run once the start-up
    is paid. ``busy_share`` = the workers' own time in episodes / (workers x wall). ``checkout``: run
    another checkout's ``genh2r_plugin`` (its folder first on ``PYTHONPATH``), e.g. a ``git worktree`` of an
    earlier commit, to compare a change to the start-up within one run.
    """
    import subprocess
    import sys

    from genh2r_plugin.demos.generate import STATE_FILE, sidecar

    options = options or {}

    def run(workers: int, count: int) -> dict:
        root = Path(tempfile.mkdtemp()) / "ds"
        cmd = [sys.executable, "-m", "genh2r_plugin.demos.generate", "--split", split, "--planner", planner]
        cmd += ["--num-scenes", str(count), "--workers", str(workers), "--root", str(root)]
        cmd += ["--repo-id", "local/bench", "--checkpoint-every", "1000"]
        if "act_by_label" in options:
            cmd += ["--act-by-label" if options["act_by_label"] else "--no-act-by-label"]
        if "label_reach" in options:
            cmd += ["--label-reach", options["label_reach"]]
        if "grasp_choice" in options:
            cmd += ["--grasp-choice", options["grasp_choice"]]
        env = dict(os.environ, PYTHONPATH=str(checkout)) if checkout is not None else None
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, env=env)
        wall = time.perf_counter() - t0
        attempts = json.loads((sidecar(root) / STATE_FILE).read_text())["attempts"].values()
        episode_s = sum(a["wall_s"] for a in attempts)
        shutil.rmtree(root.parent, ignore_errors=True)
        return {"wall_s": wall, "episode_s": episode_s, "busy_share": episode_s / (workers * wall)}

    short = max(scenes // 3, 1)
    out = {w: {"short": run(w, short), "long": run(w, scenes)} for w in (1, 2)}
    extra = {w: out[w]["long"]["wall_s"] - out[w]["short"]["wall_s"] for w in (1, 2)}
    return {
        "checkout": str(checkout) if checkout is not None else None,
        "scenes": scenes,
        "short_scenes": short,
        "wall_s_1_worker": out[1]["long"]["wall_s"],
        "wall_s_2_workers": out[2]["long"]["wall_s"],
        "speedup": out[1]["long"]["wall_s"] / out[2]["long"]["wall_s"],
        "marginal_speedup": extra[1] / extra[2],
        "runs": out,
    }


def fresh_object_cache() -> Path:
    """A cache folder with none of the per-object entries (collision shapes, robot and hand grasps,
    exported meshes) and this machine's once-per-machine ones (the forecaster's fit, the light robot
    files) linked in: what a run over scenes this machine has never loaded starts from."""
    from genh2r_plugin.scenes.objects.collision import PER_OBJECT_CACHE_DIRS, cache_dir

    real, fresh = cache_dir(), Path(tempfile.mkdtemp(prefix="genh2r_cache_"))
    for entry in real.iterdir():
        if entry.name not in PER_OBJECT_CACHE_DIRS:
            (fresh / entry.name).symlink_to(entry)
    return fresh


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--split", default="simple_test")
    p.add_argument("--scenes", type=int, default=16)
    p.add_argument(
        "--planners", nargs="*", default=["destination", "landmark", "dense"], help="none: only the scaling"
    )
    p.add_argument("--scaling-scenes", type=int, default=24, help="0 skips the 1 -> 2 worker run")
    p.add_argument(
        "--scaling-baseline",
        type=Path,
        default=None,
        help="another checkout (e.g. a git worktree of an earlier commit): its 1 -> 2 worker runs first, "
        "then this one's, in the same run",
    )
    p.add_argument(
        "--act-by-label",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="the experts execute their labels (the default since version 5); --no-act-by-label: version 4's "
        "planning experts (with --label-reach path)",
    )
    p.add_argument("--label-reach", default=None, help="along (default) | straight | clear | path")
    p.add_argument(
        "--grasp-choice",
        default=None,
        help="steady (default) | nearest | steady_wide | away (genh2r-generate's)",
    )
    p.add_argument(
        "--object-cache",
        choices=("warm", "fresh"),
        default="warm",
        help="warm: the objects' collision shapes and grasps as this machine has cached them; fresh: none",
    )
    p.add_argument("--out", type=Path, default=Path("outputs/bench_generate.json"))
    a = p.parse_args()
    if a.grasp_choice is not None:  # refused before any run starts, not at the first planner's
        from genh2r_plugin.demos.planners import grasp_choice_fields

        try:
            grasp_choice_fields(a.grasp_choice)
        except ValueError as exc:
            p.error(f"--grasp-choice: {exc}")
    if a.object_cache == "fresh":  # read at each lookup, here and in the scaling runs' processes
        os.environ["GENH2R_CACHE"] = str(fresh_object_cache())
    options = {
        k: v
        for k, v in (
            ("act_by_label", a.act_by_label),
            ("label_reach", a.label_reach),
            ("grasp_choice", a.grasp_choice),
        )
        if v is not None
    }
    results = {
        "split": a.split,
        "object_cache": a.object_cache,
        "expert_options": options,
        "planners": [time_split(a.split, pl, list(range(a.scenes)), options) for pl in a.planners],
    }
    if a.scaling_scenes and a.scaling_baseline is not None:
        if not (a.scaling_baseline / "genh2r_plugin" / "__init__.py").exists():
            p.error(f"--scaling-baseline {a.scaling_baseline}: no genh2r_plugin/__init__.py there")
        results["scaling_landmark_baseline"] = scaling(
            a.split, "landmark", a.scaling_scenes, options, a.scaling_baseline
        )
    if a.scaling_scenes:
        results["scaling_landmark"] = scaling(a.split, "landmark", a.scaling_scenes, options)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(results, indent=2))
    print(f"\n{a.split}, {a.scenes} scenes per planner, 1 thread, {a.object_cache} object cache")
    print(
        "| planner | successes | wall s | demos/core-hour | bytes/frame "
        "| reset | collision shapes | physics | camera | IK | optimisation | "
        "writing | rest |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in results["planners"]:
        t = r["time_split_s"]
        print(
            f"| {r['planner']} | {r['successes']}/{r['scenes']} | {r['wall_s']:.1f} | "
            f"{r['demos_per_core_hour']:.0f} | "
            f"{r['bytes_per_frame']:.0f} | " + " | ".join(f"{t.get(k, 0.0):.1f}" for k in TIME_KEYS) + " |"
        )
    for key in ("scaling_landmark_baseline", "scaling_landmark"):
        if key not in results:
            continue
        s = results[key]
        print(
            f"\nlandmark, {a.scaling_scenes} scenes ({s['checkout'] or 'this checkout'}): 1 worker "
            f"{s['wall_s_1_worker']:.1f} s, 2 workers "
            f"{s['wall_s_2_workers']:.1f} s, speed-up {s['speedup']:.2f}x; share of the cores in episodes: "
            f"{s['runs'][1]['long']['busy_share']:.0%} (1 worker), "
            f"{s['runs'][2]['long']['busy_share']:.0%} (2 workers); the last "
            f"{a.scaling_scenes - s['short_scenes']} scenes alone: {s['marginal_speedup']:.2f}x"
        )
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
