"""Benchmark GenH2R-Sim: make_scene throughput, reset time, control steps/s per camera, time split.

    .venv/bin/python scripts/bench_sim.py [--steps 100] [--out outputs/bench_sim.json]

Prints a table and writes JSON. Everything runs on one thread (torch and Open3D), as one worker of a
generation run would. Compare ratios measured in one run: these shared machines are noisy.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np


def bench_make_scene(n: int) -> dict:
    from genh2r_plugin.scenes import make_scene
    from genh2r_plugin.scenes.hand import object_hand_grasp
    from genh2r_plugin.scenes.objects.collision import convex_parts
    from genh2r_plugin.scenes.objects.library import object_mesh, object_spec

    pool = 64  # scenes 0..63 of t0_test: their objects' grasps are solved (cold) once, then cached
    t = time.perf_counter()
    for i in range(pool):
        make_scene("t0_test", i)
    cold_per_scene = (time.perf_counter() - t) / pool
    rates = []
    for _ in range(5):  # five repeats: the median resists the other tenants of a shared machine
        t = time.perf_counter()
        for i in range(n):
            make_scene("t0_test", i % pool)
        rates.append(n / (time.perf_counter() - t))
    warm = float(np.median(rates))
    # one-time asset cost per object (mesh, hand grasp, convex decomposition), over the families
    asset = {}
    for oid in [*range(8), 10_000, 10_001]:
        fam = object_spec(oid).family
        t = time.perf_counter()
        mesh = object_mesh.__wrapped__(oid)
        t_mesh = time.perf_counter() - t
        t = time.perf_counter()
        object_hand_grasp.__wrapped__(oid, 1)
        t_hand = time.perf_counter() - t
        t = time.perf_counter()
        convex_parts(mesh, object_spec(oid).convex)  # cached on disk after the first run
        asset[fam] = {
            "mesh_ms": t_mesh * 1e3,
            "hand_grasp_ms": t_hand * 1e3,
            "collision_ms_cached": (time.perf_counter() - t) * 1e3,
        }
    return {
        "make_scene_per_s_warm": warm,
        "make_scene_per_s_repeats": rates,
        "make_scene_ms_cold": cold_per_scene * 1e3,
        "object_assets": asset,
    }


def bench_env(camera: str, steps: int, scenes: list[int]) -> dict:
    import gymnasium as gym

    import genh2r_plugin  # noqa: F401

    t = time.perf_counter()
    env = gym.make("GenH2R-Handover-v0", split="t0_test", camera=camera)
    make_s = time.perf_counter() - t
    u = env.unwrapped
    timers = {"physics": 0.0, "camera": 0.0}

    def timed(name, fn):
        def wrapper(*a, **k):
            t0 = time.perf_counter()
            out = fn(*a, **k)
            timers[name] += time.perf_counter() - t0
            return out

        return wrapper

    resets, step_times = [], []
    rng = np.random.default_rng(0)
    for idx in scenes:
        t = time.perf_counter()
        env.reset(options={"scene_index": idx})
        resets.append(time.perf_counter() - t)
        u.scene.step = timed("physics", u.scene.step)  # the scene object is new after each reconfigure
        u.point_cloud = timed("camera", type(u).point_cloud.__get__(u))
        for key in timers:
            timers[key] = 0.0
        t = time.perf_counter()
        for _ in range(steps):
            a = np.concatenate([rng.uniform(-0.01, 0.01, 6), [1.0]]).astype(np.float32)
            env.step(a)
        step_times.append((time.perf_counter() - t, dict(timers)))
    env.close()
    total = sum(s for s, _ in step_times)
    phys = sum(t["physics"] for _, t in step_times)
    cam = sum(t["camera"] for _, t in step_times)
    n = steps * len(scenes)
    return {
        "camera": camera,
        "make_s": make_s,
        "reset_s_median": float(np.median(resets)),
        "steps_per_s": n / total,
        "ms_per_step": 1e3 * total / n,
        "physics_ms": 1e3 * phys / n,
        "camera_ms": 1e3 * cam / n,
        "rest_ms": 1e3 * (total - phys - cam) / n,
    }


def bench_raycast_capture(n: int = 200) -> dict:
    """The ray cast alone: 128x128 rays over the object, the hand and both fingers."""
    from genh2r_plugin.geometry import make_pose
    from genh2r_plugin.scenes import make_scene
    from genh2r_plugin.scenes.hand import hand_mesh
    from genh2r_plugin.scenes.objects.library import object_mesh
    from genh2r_plugin.sim.assets import finger_mesh
    from genh2r_plugin.sim.camera import LABEL_HAND, LABEL_NONE, LABEL_OBJECT, CameraIntrinsics, RaycastCamera

    spec = make_scene("t0_test", 0)
    cam = RaycastCamera(CameraIntrinsics(128, 128, np.pi / 2))
    cam.set_mesh("object", object_mesh(spec.object_id), LABEL_OBJECT)
    cam.set_mesh("hand", hand_mesh(spec.hand), LABEL_HAND)
    cam.set_mesh("lf", finger_mesh(), LABEL_NONE)
    cam.set_mesh("rf", finger_mesh(), LABEL_NONE)
    obj = make_pose(translation=[0.35, 0, 0])
    poses = {
        "object": obj,
        "hand": obj @ spec.hand.T_obj_hand,
        "lf": make_pose(translation=[0.05, 0.03, -0.03]),
        "rf": make_pose(translation=[0.05, -0.03, -0.03]),
    }
    times = []
    for _ in range(n):
        t = time.perf_counter()
        pts, _ = cam.capture(np.eye(4), poses)
        times.append(time.perf_counter() - t)
    return {
        "raycast_ms_p50": 1e3 * float(np.median(times)),
        "raycast_ms_p90": 1e3 * float(np.percentile(times, 90)),
        "points": int(len(pts)),
    }


def main() -> None:
    import torch

    torch.set_num_threads(1)
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--steps", type=int, default=60, help="control steps per scene")
    parser.add_argument("--scenes", type=int, default=3, help="scenes per camera")
    parser.add_argument("--make-scene-calls", type=int, default=20000)
    parser.add_argument("--out", type=Path, default=Path("outputs/bench_sim.json"))
    args = parser.parse_args()

    from genh2r_plugin.sim.render_check import has_render_device

    result = {"machine": platform.platform(), "processor": platform.processor(), "threads": 1}
    result["scenes"] = bench_make_scene(args.make_scene_calls)
    result["raycast"] = bench_raycast_capture()
    scenes = list(range(args.scenes))
    cams = ["raycast"] + (["sapien"] if has_render_device() else [])
    result["env"] = {c: bench_env(c, args.steps, scenes) for c in cams}
    if "sapien" in result["env"]:
        result["raycast_speedup_over_sapien"] = (
            result["env"]["raycast"]["steps_per_s"] / result["env"]["sapien"]["steps_per_s"]
        )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2))

    s = result["scenes"]
    print(
        f"\nmake_scene: {s['make_scene_per_s_warm']:,.0f} scenes/s (objects' hand grasps cached), "
        f"{s['make_scene_ms_cold']:.1f} ms/scene cold"
    )
    print(
        f"ray-cast capture 128x128: p50 {result['raycast']['raycast_ms_p50']:.2f} ms, "
        f"p90 {result['raycast']['raycast_ms_p90']:.2f} ms"
    )
    print("\n| camera | make s | reset s | steps/s | ms/step | physics ms | camera ms | rest ms |")
    print("|---|---|---|---|---|---|---|---|")
    for c, r in result["env"].items():
        print(
            f"| {c} | {r['make_s']:.2f} | {r['reset_s_median']:.2f} | {r['steps_per_s']:.1f} | "
            f"{r['ms_per_step']:.1f} | "
            f"{r['physics_ms']:.1f} | {r['camera_ms']:.1f} | {r['rest_ms']:.1f} |"
        )
    if "raycast_speedup_over_sapien" in result:
        print(f"\nray-cast / SAPIEN control steps/s: {result['raycast_speedup_over_sapien']:.1f}x")
    print("\nper-object asset cost (ms): family | mesh | hand grasp | collision (cached)")
    for fam, a in s["object_assets"].items():
        print(f"  {fam:13s} {a['mesh_ms']:6.1f} {a['hand_grasp_ms']:7.1f} {a['collision_ms_cached']:7.1f}")
    print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
