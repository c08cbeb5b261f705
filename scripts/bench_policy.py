"""Benchmark the genh2r policy: inference latency per control step, training samples/s, peak memory.

    .venv/bin/python scripts/bench_policy.py [--steps 100] [--batch-size 64] [--out outputs/bench_policy.json]

Inference runs on 1 CPU thread over real wrist clouds (one simulated episode of the scripted reference
on simple_test scene 4), through the policy's own pre-processor, with the ICP flow included; the split
between ICP and the network is measured separately. Training (forward, backward, Adam step) runs on 2
CPU threads with the past frames that the flow needs. Where CUDA is present, both run there too.
Prints a table and writes JSON. Compare ratios measured in one run: these shared machines are noisy.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np
import psutil
import torch


def record_episode(split: str, index: int) -> list[dict]:
    """(pointcloud int16 (N, 4), state (16,)) per control step of the scripted reference."""
    import gymnasium as gym

    import genh2r_plugin  # noqa: F401
    from genh2r_plugin.observation import policy_observation
    from genh2r_plugin.sim.scripted import ScriptedHandover

    env = gym.make("GenH2R-Handover-v0", split=split, camera="raycast")
    obs, info = env.reset(options={"scene_index": index})
    expert = ScriptedHandover(env)
    frames = []
    for _ in range(100):
        frames.append(policy_observation(env, obs))
        obs, _, term, trunc, info = env.step(expert.act())
        if bool(term[0] or trunc[0]):
            break
    env.close()
    return frames


def make_policy(device: str, **flags):
    from lerobot.configs import FeatureType, PolicyFeature

    from genh2r_plugin.policies.genh2r import GenH2RConfig, make_genh2r_pre_post_processors
    from genh2r_plugin.policies.genh2r.modeling_genh2r import GenH2RPolicy

    features = {
        "observation.pointcloud": PolicyFeature(FeatureType.STATE, (1024, 4)),
        "observation.state": PolicyFeature(FeatureType.STATE, (16,)),
        "observation.environment_state": PolicyFeature(FeatureType.ENV, (14,)),
    }
    cfg = GenH2RConfig(
        input_features=features,
        output_features={"action": PolicyFeature(FeatureType.ACTION, (7,))},
        device=device,
        **flags,
    )
    policy = GenH2RPolicy(cfg).to(device)
    pre, _ = make_genh2r_pre_post_processors(cfg)
    return policy, pre


def bench_inference(frames: list[dict], device: str, repeats: int, **flags) -> dict:
    from genh2r_plugin.policies.genh2r import flow

    policy, pre = make_policy(device, **flags)
    policy.eval()
    batches = [
        pre(
            {
                "observation.pointcloud": torch.from_numpy(f["pointcloud"]),
                "observation.state": torch.from_numpy(f["agent_pos"]),
            }
        )
        for f in frames
    ]
    icp_time = [0.0]
    original = flow.icp

    def timed_icp(*a, **k):
        t = time.perf_counter()
        out = original(*a, **k)
        if device == "cuda":
            torch.cuda.synchronize()
        icp_time[0] += time.perf_counter() - t
        return out

    import genh2r_plugin.policies.genh2r.modeling_genh2r as modeling

    modeling.icp = timed_icp
    lat, icp = [], []
    try:
        for _ in range(repeats):
            policy.reset()
            for b in batches:
                icp_time[0] = 0.0
                t = time.perf_counter()
                policy.select_action(b)
                if device == "cuda":
                    torch.cuda.synchronize()
                lat.append(time.perf_counter() - t)
                icp.append(icp_time[0])
    finally:
        modeling.icp = original
    lat, icp = (
        np.array(lat[len(batches) :] or lat) * 1e3,
        np.array(icp[len(batches) :] or icp) * 1e3,
    )  # first pass warms up
    return {
        "p50_ms": float(np.percentile(lat, 50)),
        "p90_ms": float(np.percentile(lat, 90)),
        "mean_ms": float(lat.mean()),
        "icp_mean_ms": float(icp.mean()),
        "network_mean_ms": float((lat - icp).mean()),
        "steps": int(len(lat)),
    }


def bench_training(
    frames: list[dict], device: str, batch_size: int, steps: int, cached: bool = False
) -> dict:
    """Training steps/s. ``cached``: the flow's ICP motions of every frame were computed in an earlier epoch
    (the policy keeps them by frame index), as from the second epoch on."""
    policy, pre = make_policy(device)
    opt = policy.config.get_optimizer_preset().build(policy.parameters())
    n = len(frames)
    rng = np.random.default_rng(0)

    def batch(rows: np.ndarray) -> dict:
        """Frames ``rows`` with their 3 past frames, as LeRobot's dataloader gives them."""
        hist = np.clip(rows[:, None] + np.arange(-3, 1)[None], 0, n - 1)
        action = np.zeros((len(rows), 7), np.float32)
        action[:, 6] = 1
        future = np.tile(np.array([0, 0, 0.3, 1, 0, 0, 0], np.float32), (len(rows), 3, 1))
        index = {"index": torch.from_numpy(rows)} if cached else {}
        return pre(
            {
                **index,
                "observation.pointcloud": torch.from_numpy(
                    np.stack([[frames[j]["pointcloud"] for j in r] for r in hist])
                ),
                "observation.state": torch.from_numpy(
                    np.stack([[frames[j]["agent_pos"] for j in r] for r in hist])
                ),
                "observation.environment_state": torch.from_numpy(
                    np.stack([[frames[j]["environment_state"] for j in r] for r in hist])
                ),
                "observation.pointcloud_is_pad": torch.from_numpy(rows[:, None] + np.arange(-3, 1)[None] < 0),
                "action": torch.from_numpy(action),
                "future_object_poses": torch.from_numpy(future),
            }
        )

    policy.train()
    if cached:  # one untimed pass over every frame fills the policy's motion cache
        with torch.no_grad():
            for start in range(0, n, batch_size):
                policy.forward(batch(np.arange(start, min(start + batch_size, n))))
    if device == "cuda":
        torch.cuda.reset_peak_memory_stats()
    times, data_times = [], []
    for i in range(steps + 2):
        t = time.perf_counter()
        b = batch(rng.integers(0, n, batch_size))
        t_data = time.perf_counter() - t
        loss, _ = policy.forward(b)
        opt.zero_grad()
        loss.backward()
        opt.step()
        if device == "cuda":
            torch.cuda.synchronize()
        if i >= 2:  # two warm-up steps
            times.append(time.perf_counter() - t - t_data)
            data_times.append(t_data)
    per_step = float(np.median(times))
    out = {
        "batch_size": batch_size,
        "samples_per_s": batch_size / per_step,
        "step_ms": per_step * 1e3,
        "steps": steps,
    }
    if device == "cuda":
        out["peak_gpu_mib"] = torch.cuda.max_memory_allocated() / 2**20
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--train-steps", type=int, default=10)
    ap.add_argument("--batch-size", type=int, default=64)
    ap.add_argument("--repeats", type=int, default=3, help="passes over the recorded episode")
    ap.add_argument("--out", type=Path, default=Path("outputs/bench_policy.json"))
    args = ap.parse_args(argv)

    torch.set_num_threads(1)
    frames = record_episode("simple_test", 4)
    proc = psutil.Process()
    rss0 = proc.memory_info().rss
    results: dict = {
        "machine": platform.processor() or platform.machine(),
        "cpu_count": psutil.cpu_count(),
        "frames": len(frames),
    }
    rows = []
    for name, flags in [
        ("full", {}),
        ("w/o flow", {"use_flow": False}),
        ("frame stacking", {"use_flow": False, "frame_stacking": True}),
    ]:
        r = bench_inference(frames, "cpu", args.repeats, **flags)
        results[f"inference_cpu_1thread_{name}"] = r
        rows.append(
            (
                "inference",
                name,
                "cpu x1",
                f"p50 {r['p50_ms']:.1f} ms, p90 {r['p90_ms']:.1f} ms "
                f"(ICP {r['icp_mean_ms']:.1f}, network {r['network_mean_ms']:.1f})",
            )
        )
    results["inference_peak_rss_mib"] = proc.memory_info().rss / 2**20
    torch.set_num_threads(2)
    for cached in (False, True):
        r = bench_training(frames, "cpu", args.batch_size, args.train_steps, cached=cached)
        label = "flow cached" if cached else "first epoch"
        results[f"training_cpu_2threads_{label.replace(' ', '_')}"] = r
        rate = f"{r['samples_per_s']:.0f} samples/s (batch {r['batch_size']}, {r['step_ms']:.0f} ms/step)"
        rows.append(("training", label, "cpu x2", rate))
    results["peak_rss_mib"] = psutil.Process().memory_info().rss / 2**20
    results["rss_growth_mib"] = (proc.memory_info().rss - rss0) / 2**20
    import resource

    results["max_rss_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    if torch.cuda.is_available():
        results["gpu"] = torch.cuda.get_device_name()
        r = bench_inference(frames, "cuda", args.repeats)
        results["inference_cuda"] = r
        rows.append(("inference", "full", "cuda", f"p50 {r['p50_ms']:.1f} ms, p90 {r['p90_ms']:.1f} ms"))
        for bs in (args.batch_size, 256):
            r = bench_training(frames, "cuda", bs, args.train_steps)
            results[f"training_cuda_bs{bs}"] = r
            rows.append(
                (
                    "training",
                    "full",
                    "cuda",
                    f"{r['samples_per_s']:.0f} samples/s (batch {bs}), peak {r['peak_gpu_mib']:.0f} MiB",
                )
            )
    print(f"\n{'what':<10} {'variant':<15} {'device':<8} result")
    for row in rows:
        print(f"{row[0]:<10} {row[1]:<15} {row[2]:<8} {row[3]}")
    print(f"peak resident memory: {results['max_rss_mib']:.0f} MiB")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
