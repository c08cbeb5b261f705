"""Benchmark the genh2r policy: inference latency per control step, training samples/s, peak memory.

    .venv/bin/python scripts/bench_policy.py [--train-steps 10] [--batch-size 64] \\
        [--only inference|training|loading] [--out outputs/bench_policy.json]

Inference runs on 1 CPU thread over real wrist clouds (one simulated episode of the scripted reference
on simple_test scene 4), through the policy's own pre-processor, with the ICP flow included; the split
between ICP and the network is measured separately. Training (forward, backward, Adam step) runs on 2
CPU threads, with the flow from the demonstrations' stored motions (at batch 64 and 256) and from the
past frames. Each change is measured against what it replaced, in the same run: the encoder's packed
ball-query groups against the padded formulation (``padded groups``), the plugin's Arrow reading of a
dataset against LeRobot's own. Each rate comes with the GFLOP/s it reaches (FLOPs as torch's
FlopCounterMode counts them) beside an fp32 matmul's on the same threads: the distance to the limit.
Where CUDA is present, inference and training run there too.
Prints a table and writes JSON. Compare ratios measured in one run: these shared machines are noisy.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import platform
import resource
import time
from pathlib import Path

import numpy as np
import psutil
import torch


def record_episode(split: str, index: int) -> list[dict]:
    """The dataset frames (as ``genh2r-generate`` writes them) of the scripted reference's episode."""
    import gymnasium as gym

    import genh2r_plugin  # noqa: F401
    from genh2r_plugin.demos.scripted import ScriptedHandover
    from genh2r_plugin.demos.writer import add_object_motions, frame_from_step

    env = gym.make("GenH2R-Handover-v0", split=split, camera="raycast")
    obs, info = env.reset(options={"scene_index": index})
    expert = ScriptedHandover(env)
    frames = []
    for _ in range(100):
        action = expert.act()
        frames.append(frame_from_step(env, obs, info, action))
        obs, _, term, trunc, info = env.step(action)
        if bool(term[0] or trunc[0]):
            break
    env.close()
    return add_object_motions(frames)


def make_policy(device: str, **flags):
    from genh2r_plugin.policies.genh2r import make_genh2r_pre_post_processors
    from genh2r_plugin.policies.genh2r.configuration_genh2r import handover_config
    from genh2r_plugin.policies.genh2r.modeling_genh2r import GenH2RPolicy

    cfg = handover_config(device=device, **flags)
    policy = GenH2RPolicy(cfg).to(device)
    pre, _ = make_genh2r_pre_post_processors(cfg)
    return policy, pre


TORCH_STEPS = "torch steps"  # the one-cloud ICP and farthest-point sampling in torch, as before NumPy


@contextlib.contextmanager
def torch_steps():
    """Run the policy's one-cloud ICP and farthest-point sampling through the batched torch code (the
    previous code; its ICP now in float64, as the NumPy path's): the NumPy paths' gain alone."""
    from genh2r_plugin import motion as flow
    from genh2r_plugin.policies.genh2r import pointnet2

    saved = flow._icp_one_numpy, pointnet2._farthest_point_sample_one_numpy
    flow._icp_one_numpy = flow._icp_torch
    pointnet2._farthest_point_sample_one_numpy = pointnet2._farthest_point_sample_torch
    try:
        yield
    finally:
        flow._icp_one_numpy, pointnet2._farthest_point_sample_one_numpy = saved


def bench_inference(
    frames: list[dict], device: str, repeats: int, padded: bool = False, torch_only: bool = False, **flags
) -> dict:
    if torch_only:
        with torch_steps():
            return bench_inference(frames, device, repeats, padded, **flags)
    from genh2r_plugin import motion as flow

    policy, pre = make_policy(device, **flags)
    if padded:
        use_padded_groups(policy)
    policy.eval()
    batches = [
        pre(
            {
                "observation.pointcloud": torch.from_numpy(f["observation.pointcloud"]),
                "observation.state": torch.from_numpy(f["observation.state"]),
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

    flow.icp = timed_icp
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
        flow.icp = original
    lat, icp = (
        np.array(lat[len(batches) :] or lat) * 1e3,
        np.array(icp[len(batches) :] or icp) * 1e3,
    )  # first pass warms up
    policy.reset()
    flops = np.mean([counted_flops(lambda b=b: policy.select_action(b)) for b in batches[:10]])
    return {
        "p50_ms": float(np.percentile(lat, 50)),
        "p90_ms": float(np.percentile(lat, 90)),
        "mean_ms": float(lat.mean()),
        "icp_mean_ms": float(icp.mean()),
        "network_mean_ms": float((lat - icp).mean()),
        "steps": int(len(lat)),
        "padded_groups": padded,
        "gflop_per_step": float(flops / 1e9),
        "gflop_per_s": float(flops / 1e9 / (np.percentile(lat, 50) / 1e3)),
    }


GLIBC_ALLOCATOR = "glibc's default allocator"
GLIBC_DEFAULT = f"stored motions, {GLIBC_ALLOCATOR}"
TRAINING_MODES = {  # label: (policy flags, whether an earlier epoch saw every frame: kept per frame index)
    "stored motions": ({}, True),  # as from lerobot-train's second epoch: SA1's centres kept
    "stored motions, first epoch": ({}, False),
    "past frames, first epoch": ({"flow_from_dataset": False}, False),
    "past frames, flow cached": ({"flow_from_dataset": False}, True),
    # every large tensor from a fresh mmap, as glibc does unless told otherwise (cpu_memory.py): in a fresh
    # process, since the setting is process-wide and this process's first policy has set it
    GLIBC_DEFAULT: ({"keep_freed_memory": False}, True),
}
PADDED = "padded groups"  # the encoder's reference formulation (every padded ball-query slot computed)


def use_padded_groups(policy) -> None:
    """Run the encoder on every padded ball-query slot, as the CUDA op's formulation (and this plugin
    until the packed groups) does: the same numbers, so the ratio is the packing's gain alone."""
    import functools

    policy.encoder.forward = functools.partial(type(policy.encoder).forward, policy.encoder, padded=True)


def counted_flops(step) -> float:
    """FLOPs ``step()`` executes, as torch's FlopCounterMode counts them (matmuls and convolutions)."""
    from torch.utils.flop_counter import FlopCounterMode

    counter = FlopCounterMode(display=False)
    with counter:
        step()
    return float(counter.get_total_flops())


def matmul_peak(threads: int, shapes: dict[str, tuple[int, int, int]], repeats: int = 5) -> dict:
    """fp32 GFLOP/s of torch.mm on ``threads`` threads, per named (m, k, n) shape: the limit to compare
    the network's rate with, measured in the same run on the same threads."""
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    out = {}
    for name, (m, k, n) in shapes.items():
        a, b = torch.randn(m, k), torch.randn(k, n)
        torch.mm(a, b)
        t = time.perf_counter()
        for _ in range(repeats):
            torch.mm(a, b)
        out[name] = 2 * m * k * n * repeats / (time.perf_counter() - t) / 1e9
    torch.set_num_threads(before)
    return out


MATMUL_SHAPES = {"2048^3": (2048, 2048, 2048), "SA2 layer 2 (65536x128x128)": (65536, 128, 128)}


def _set_threads(threads: int) -> None:
    torch.set_num_threads(threads)


def needs_fresh_process(flags: dict) -> bool:
    """Whether a row's policy flags ask for glibc's allocator as it is, which only a process whose first
    policy has not yet changed it can give."""
    return not flags.get("keep_freed_memory", True)


def in_fresh_process(threads: int, fn, *args, **kwargs):
    """``fn(*args, **kwargs)`` in a spawned Python process on ``threads`` threads: for the rows that
    need the allocator as glibc leaves it, which this process's first policy changed for good."""
    import multiprocessing as mp

    with mp.get_context("spawn").Pool(1, initializer=_set_threads, initargs=(threads,)) as pool:
        return pool.apply(fn, args, kwargs)


def bench_training(
    frames: list[dict], device: str, batch_size: int, steps: int, mode: str, padded: bool = False
) -> dict:
    """Training steps/s of one of ``TRAINING_MODES``: the flow from the demonstrations' stored motions
    (the default), or from the past frames by ICP (in the first epoch, or cached by frame index as from
    the second epoch on); ``padded``: the encoder's padded reference formulation."""
    flags, cached = TRAINING_MODES[mode]
    policy, pre = make_policy(device, **flags)
    if padded:
        use_padded_groups(policy)
    opt = policy.config.get_optimizer_preset().build(policy.parameters())
    n = len(frames)
    rng = np.random.default_rng(0)
    history = policy.config.uses_history

    def stack(key: str, rows: np.ndarray) -> torch.Tensor:
        if not history:
            return torch.from_numpy(np.stack([frames[j][key] for j in rows]))
        hist = np.clip(rows[:, None] + np.arange(-3, 1)[None], 0, n - 1)
        return torch.from_numpy(np.stack([[frames[j][key] for j in r] for r in hist]))

    def batch(rows: np.ndarray) -> dict:
        """Frames ``rows`` (with their 3 past frames where the flow needs them), as LeRobot gives them."""
        out = {
            key: stack(key, rows)
            for key in ("observation.pointcloud", "observation.state", "observation.environment_state")
        }
        if history:
            out["observation.pointcloud_is_pad"] = torch.from_numpy(
                rows[:, None] + np.arange(-3, 1)[None] < 0
            )
        if cached:
            out["index"] = torch.from_numpy(rows)
        for key in ("action", "future_object_poses", "past_object_motion"):
            out[key] = torch.from_numpy(np.stack([frames[j][key] for j in rows]))
        return pre(out)

    policy.train()
    if cached:  # one untimed pass over every frame fills the policy's per-frame caches (flow, centres)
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

    def one_step():
        loss, _ = policy.forward(b)
        loss.backward()

    flops = counted_flops(one_step) if device == "cpu" else float("nan")
    out = {
        "batch_size": batch_size,
        "samples_per_s": batch_size / per_step,
        "step_ms": per_step * 1e3,
        "steps": steps,
        "padded_groups": padded,
        "gflop_per_sample": flops / batch_size / 1e9,
        "gflop_per_s": flops / per_step / 1e9,
    }
    if device == "cuda":
        out["peak_gpu_mib"] = torch.cuda.max_memory_allocated() / 2**20
    return out


def bench_loading(frames: list[dict], past_frames: bool, stock: bool, samples: int = 200) -> dict:
    """The loading cost per training sample, from a LeRobotDataset written with the recorded frames: the
    current frame alone (the flow's motions stored), or with its 3 past frames; ``stock``: LeRobot's own
    reading (Python lists, then ``torch.tensor``) instead of the plugin's reading from Arrow."""
    import tempfile

    from lerobot.datasets.io_utils import hf_transform_to_torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    import genh2r_plugin.policies.genh2r  # noqa: F401  (the Arrow reading, as plugin discovery applies it)
    from genh2r_plugin.constants import FPS
    from genh2r_plugin.demos.writer import dataset_features

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "ds"
        ds = LeRobotDataset.create("local/bench_loading", fps=FPS, features=dataset_features(), root=root)
        for f in frames:
            ds.add_frame(dict(f))
        ds.save_episode()
        ds.finalize()
        keys = ("observation.pointcloud", "observation.state", "observation.environment_state")
        delta = {k: [i / FPS for i in range(-3, 1)] for k in keys} if past_frames else None
        back = LeRobotDataset("local/bench_loading", root=root, delta_timestamps=delta)
        if stock:
            back.reader.hf_dataset.set_transform(hf_transform_to_torch)
        rows = np.random.default_rng(0).integers(0, len(back), samples)
        back[0]
        t = time.perf_counter()
        for i in rows:
            back[int(i)]
        per = (time.perf_counter() - t) / samples
    return {"ms_per_sample": per * 1e3, "samples": samples, "past_frames": past_frames, "stock": stock}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--train-steps", type=int, default=10)
    ap.add_argument("--batch-size", type=int, default=64)
    ap.add_argument("--repeats", type=int, default=3, help="passes over the recorded episode")
    ap.add_argument("--out", type=Path, default=Path("outputs/bench_policy.json"))
    ap.add_argument("--only", choices=("inference", "training", "loading"), default=None)
    args = ap.parse_args(argv)
    parts = {args.only} if args.only else {"inference", "training", "loading"}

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
    inference = [
        ("full", {}),
        (f"full, {TORCH_STEPS}", {"torch_only": True}),
        (f"full, {PADDED}", {"padded": True}),
        (f"full, {GLIBC_ALLOCATOR}", {"keep_freed_memory": False}),
        ("w/o flow", {"use_flow": False}),
        ("frame stacking", {"use_flow": False, "frame_stacking": True}),
    ]
    for name, flags in inference if "inference" in parts else []:
        if needs_fresh_process(flags):
            r = in_fresh_process(1, bench_inference, frames, "cpu", args.repeats, **flags)
        else:
            r = bench_inference(frames, "cpu", args.repeats, **flags)
        results[f"inference_cpu_1thread_{name}"] = r
        rows.append(
            (
                "inference",
                name,
                "cpu x1",
                f"p50 {r['p50_ms']:.1f} ms, p90 {r['p90_ms']:.1f} ms "
                f"(ICP {r['icp_mean_ms']:.1f}, network {r['network_mean_ms']:.1f}), "
                f"{r['gflop_per_s']:.1f} GFLOP/s",
            )
        )
    results["inference_peak_rss_mib"] = proc.memory_info().rss / 2**20
    results["matmul_gflop_per_s_1thread"] = matmul_peak(1, MATMUL_SHAPES)
    torch.set_num_threads(2)
    results["matmul_gflop_per_s_2threads"] = matmul_peak(2, MATMUL_SHAPES)
    runs = []  # (mode, batch size, padded groups): each change beside what it replaced, at 64 and 256
    for bs in (args.batch_size, 256):
        runs += [("stored motions", bs, False), ("stored motions, first epoch", bs, False)]
        runs += [("stored motions, first epoch", bs, True), (GLIBC_DEFAULT, bs, False)]
    runs.sort(key=lambda r: r[1] != args.batch_size)  # batch 256 last: its peak memory is its own
    runs[3:3] = [(mode, args.batch_size, False) for mode in TRAINING_MODES if mode.startswith("past")]
    for mode, bs, padded in runs if "training" in parts else []:
        if bs != args.batch_size and "max_rss_mib_batch_size" not in results:
            results["max_rss_mib_batch_size"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        if needs_fresh_process(TRAINING_MODES[mode][0]):
            r = in_fresh_process(2, bench_training, frames, "cpu", bs, args.train_steps, mode, padded)
        else:
            r = bench_training(frames, "cpu", bs, args.train_steps, mode, padded)
        label = f"{mode}, {PADDED}" if padded else mode
        results[f"training_cpu_2threads_{label.replace(', ', '_').replace(' ', '_')}_bs{bs}"] = r
        rate = (
            f"{r['samples_per_s']:.0f} samples/s (batch {bs}, {r['step_ms']:.0f} ms/step), "
            f"{r['gflop_per_s']:.0f} GFLOP/s ({r['gflop_per_sample']:.2f} GFLOP a sample)"
        )
        rows.append(("training", label, "cpu x2", rate))
    for past in (False, True) if "loading" in parts else ():
        for stock in (True, False):
            r = bench_loading(frames, past, stock)
            label = ("past frames" if past else "stored motions") + (", LeRobot's" if stock else ", Arrow")
            results[f"loading_{label.replace(', ', '_').replace(' ', '_')}"] = r
            rows.append(("loading", label, "cpu x1", f"{r['ms_per_sample']:.1f} ms/sample (LeRobotDataset)"))
    results["peak_rss_mib"] = psutil.Process().memory_info().rss / 2**20
    results["rss_growth_mib"] = (proc.memory_info().rss - rss0) / 2**20
    results["max_rss_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    if torch.cuda.is_available():
        results["gpu"] = torch.cuda.get_device_name()
        r = bench_inference(frames, "cuda", args.repeats)
        results["inference_cuda"] = r
        rows.append(("inference", "full", "cuda", f"p50 {r['p50_ms']:.1f} ms, p90 {r['p90_ms']:.1f} ms"))
        for bs in (args.batch_size, 256):
            r = bench_training(frames, "cuda", bs, args.train_steps, "stored motions")
            results[f"training_cuda_bs{bs}"] = r
            rows.append(
                (
                    "training",
                    "full",
                    "cuda",
                    f"{r['samples_per_s']:.0f} samples/s (batch {bs}), peak {r['peak_gpu_mib']:.0f} MiB",
                )
            )
    print(f"\n{'what':<10} {'variant':<40} {'device':<8} result")
    for row in rows:
        print(f"{row[0]:<10} {row[1]:<40} {row[2]:<8} {row[3]}")
    for threads in (1, 2):
        peaks = results[f"matmul_gflop_per_s_{threads}thread{'s' if threads > 1 else ''}"]
        shown = ", ".join(f"{k} {v:.0f} GFLOP/s" for k, v in peaks.items())
        print(f"matmul peak, {threads} thread(s): {shown}")
    before_256 = results.get("max_rss_mib_batch_size")
    print(
        f"peak resident memory: {results['max_rss_mib']:.0f} MiB"
        + (f" ({before_256:.0f} MiB before the batch-256 rows)" if before_256 else "")
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
