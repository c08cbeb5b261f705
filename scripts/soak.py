"""Long runs: many episode resets in one process (memory and file descriptors must stay flat), and a
long ``lerobot-eval`` with asynchronous envs.

    .venv/bin/python scripts/soak.py [--resets 1000] [--cameras raycast sapien] [--eval-episodes 50]
                                     [--policy-path PATH] [--out outputs/soak.json]

Resets cycle through t0_test scenes (by default a new object and hand almost every time; the scene is
rebuilt at every reset), with 3 control steps each. The per-object caches (meshes, hand grasps,
candidate grasps; bounded LRUs) fill up over the first few hundred distinct objects, so ``--scenes 50``
separates a leak from the caches filling. Resident memory and open file descriptors are sampled every 50
resets; the growth is measured from the sample after the first 100 resets (allocator and cache warm-up)
to the end.
The eval part trains nothing: it needs a checkpoint (``--policy-path``), e.g. one from genh2r-reproduce.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import psutil


def soak_resets(camera: str, resets: int, scenes: int = 3260) -> dict:
    import gymnasium as gym

    import genh2r_plugin  # noqa: F401

    proc = psutil.Process()
    env = gym.make("GenH2R-Handover-v0", split="t0_test", camera=camera)
    samples, t0 = [], time.time()
    for k in range(resets):
        env.reset(options={"scene_index": k % scenes})
        for _ in range(3):
            env.step(np.array([0, 0, 0.01, 0, 0, 0, 1.0], np.float32))
        if k % 50 == 0 or k == resets - 1:
            samples.append({"reset": k, "rss_mib": proc.memory_info().rss / 2**20, "fds": proc.num_fds()})
            print(
                f"{camera}: reset {k:5d}  rss {samples[-1]['rss_mib']:.0f} MiB  fds {samples[-1]['fds']}",
                flush=True,
            )
    env.close()
    base = next((s for s in samples if s["reset"] >= 100), samples[0])
    end = samples[-1]
    return {
        "camera": camera,
        "resets": resets,
        "wall_s": time.time() - t0,
        "rss_growth_pct": 100 * (end["rss_mib"] - base["rss_mib"]) / base["rss_mib"],
        "fd_growth_pct": 100 * (end["fds"] - base["fds"]) / max(base["fds"], 1),
        "samples": samples,
    }


def soak_eval(policy_path: str, episodes: int, out: Path) -> dict:
    cmd = [
        str(Path(sys.executable).parent / "lerobot-eval"),
        f"--policy.path={policy_path}",
        "--policy.device=cpu",
        "--env.type=genh2r",
        "--env.split=simple_test",
        f"--eval.n_episodes={episodes}",
        "--eval.batch_size=2",
        "--eval.use_async_envs=true",
        f"--output_dir={out}",
    ]
    t0 = time.time()
    rc = subprocess.run(cmd, env={**os.environ, "HF_HUB_OFFLINE": "1"}, capture_output=True, text=True)
    metrics = json.loads((out / "genh2r_metrics.json").read_text()) if rc.returncode == 0 else None
    return {
        "returncode": rc.returncode,
        "wall_s": time.time() - t0,
        "episodes": episodes,
        "summary": metrics["summary"] if metrics else rc.stderr[-2000:],
    }


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--resets", type=int, default=1000)
    ap.add_argument("--cameras", nargs="+", default=["raycast", "sapien"])
    ap.add_argument(
        "--scenes",
        type=int,
        default=3260,
        help="cycle over this many t0_test scenes (fewer: caches saturate)",
    )
    ap.add_argument("--eval-episodes", type=int, default=50)
    ap.add_argument("--policy-path", default=None)
    ap.add_argument("--out", type=Path, default=Path("outputs/soak.json"))
    a = ap.parse_args(argv)
    results = {"resets": [soak_resets(c, a.resets, a.scenes) for c in a.cameras]}
    if a.policy_path:
        results["eval"] = soak_eval(a.policy_path, a.eval_episodes, a.out.with_suffix("") / "eval")
    print(f"\n{'camera':<8} {'resets':>6} {'wall s':>7} {'RSS growth %':>13} {'fd growth %':>12}")
    for r in results["resets"]:
        growth = f"{r['rss_growth_pct']:>13.1f} {r['fd_growth_pct']:>12.1f}"
        print(f"{r['camera']:<8} {r['resets']:>6} {r['wall_s']:>7.0f} {growth}")
    if "eval" in results:
        e = results["eval"]
        head = f"lerobot-eval, 2 async envs, {e['episodes']} episodes: exit {e['returncode']}"
        print(f"{head} in {e['wall_s']:.0f} s: {e['summary']}")
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
