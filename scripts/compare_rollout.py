"""Where a checkpoint leaves its expert's path, on the scenes of its own demonstrations.

    .venv/bin/python scripts/compare_rollout.py CHECKPOINT ROOT [--episodes 6] \
        [--out outputs/compare_rollout]

A policy that fails on new scenes may not have learned its training scenes either. This plays the
checkpoint (``lerobot-train``'s ``pretrained_model``) closed-loop on the scene of each successful episode
of the dataset ROOT (written by ``genh2r-generate``), through the policy's own ``select_action`` as in
``lerobot-eval``, and sets it beside the expert's recorded episode, frame for frame:

- open loop, on the expert's own frames before its close: the policy's action error (its training loss,
  point matching, m) and how far it moves a step against the expert (translation length ratio);
- closed loop: the TCP distance between the rollout and the expert at the same frame, the first frame it
  exceeds 2 cm, the frame each closes the gripper, and the policy's outcome.

Prints a table, writes ``rollouts.json`` and ``tcp_gap.png`` (the distance against time per scene).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import torch

COLUMNS = ["episode_index", "action", "observation.pointcloud", "observation.state", "past_object_motion"]
GAP_THRESHOLD = 0.02  # metres


def expert_episodes(root: Path, limit: int) -> list[dict]:
    """The first ``limit`` successful episodes of a genh2r dataset: scene, split, and per-frame arrays."""
    meta = root / "meta" / "genh2r_episodes.json"
    files = sorted(root.glob("data/*/*.parquet"))
    if not files or not meta.exists():
        raise FileNotFoundError(f"{root}: no data/*/*.parquet or {meta}: not written by genh2r-generate")
    episodes = [e for e in json.loads(meta.read_text()) if e["outcome"] == "success"][:limit]
    table = pa.concat_tables([pq.read_table(f, columns=COLUMNS) for f in files])
    index = table.column("episode_index").to_numpy()
    out = []
    for e in episodes:
        rows = pa.array(np.flatnonzero(index == e["episode_index"]))
        part = table.take(rows)
        out.append(
            {
                **e,
                "action": np.array(part.column("action").to_pylist(), np.float32),
                "pointcloud": np.array(part.column("observation.pointcloud").to_pylist(), np.int16),
                "state": np.array(part.column("observation.state").to_pylist(), np.float32),
                "motion": np.array(part.column("past_object_motion").to_pylist(), np.float32),
            }
        )
    return out


@torch.no_grad()
def open_loop(policy, episode: dict) -> dict | None:
    """The network on the expert's frames before its close, with the stored flow it was trained on."""
    from genh2r_plugin.motion import delta_to_matrix, pose_to_matrix
    from genh2r_plugin.policies.genh2r.modeling_genh2r import point_matching_distance
    from genh2r_plugin.policies.genh2r.processor_genh2r import network_batch

    cfg = policy.config
    if cfg.frame_stacking or (cfg.use_flow and not cfg.flow_from_dataset):
        return None  # needs the past frames; the stored flow is what the default policy trains on
    label = torch.from_numpy(episode["action"])
    frames = torch.nonzero(label[:, 6] > 0).flatten()
    batch = network_batch(episode["pointcloud"][frames.numpy()], episode["state"][frames.numpy()])
    tcp = pose_to_matrix(batch["observation.state"][0, :, -7:])
    flow = pose_to_matrix(torch.from_numpy(episode["motion"][frames.numpy()])) if cfg.use_flow else None
    delta, _ = policy._network(batch["observation.pointcloud"], tcp, None, None, flow)
    expert = label[frames, :6]
    error = point_matching_distance(delta_to_matrix(delta), delta_to_matrix(expert), policy.gripper_points)
    ratio = delta[:, :3].norm(dim=-1).sum() / expert[:, :3].norm(dim=-1).sum().clamp_min(1e-9)
    return {"frames": len(frames), "action_error": float(error.mean()), "step_length_ratio": float(ratio)}


@torch.no_grad()
def closed_loop(policy, env, episode: dict) -> dict:
    from genh2r_plugin.observation import policy_observation
    from genh2r_plugin.policies.genh2r.processor_genh2r import network_batch
    from genh2r_plugin.sim.rules import Outcome

    policy.reset()
    obs, info = env.reset(options={"scene_index": episode["scene_index"]})
    expert_tcp = episode["state"][:, 9:12]
    gaps, close, t = [], None, 0
    while True:
        seen = policy_observation(env, obs)
        if t < len(expert_tcp):
            gaps.append(float(np.linalg.norm(seen["agent_pos"][9:12] - expert_tcp[t])))
        action = policy.select_action(network_batch(seen["pointcloud"], seen["agent_pos"]))[0].numpy()
        if close is None and action[6] < 0:
            close = t
        obs, _, terminated, truncated, info = env.step(action)
        t += 1
        if terminated or truncated:
            break
    over = [i for i, g in enumerate(gaps) if g > GAP_THRESHOLD]
    expert_close = np.flatnonzero(episode["action"][:, 6] < 0)
    expert_close = int(expert_close[0]) if len(expert_close) else None
    at_close = gaps[min(expert_close, len(gaps) - 1)] if expert_close is not None else None
    return {
        "outcome": Outcome(int(info["outcome"])).label,
        "close_frame": close,
        "expert_close_frame": expert_close,
        "first_frame_off_2cm": over[0] if over else None,
        "tcp_gap_at_expert_close": at_close,
        "tcp_gap": gaps,
    }


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for r in rows:
        gap = np.array(r["closed_loop"]["tcp_gap"]) * 100
        line = ax.plot(np.arange(len(gap)) * 0.13, gap, label=f"scene {r['scene_index']}")[0]
        if r["closed_loop"]["expert_close_frame"] is not None:
            ax.axvline(r["closed_loop"]["expert_close_frame"] * 0.13, color=line.get_color(), ls=":", lw=1)
    ax.axhline(GAP_THRESHOLD * 100, color="k", lw=0.8, ls="--")
    ax.set_xlabel("time (s); dotted: the expert closes")
    ax.set_ylabel("TCP distance from the expert (cm)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoint", type=Path, help="a pretrained_model folder")
    ap.add_argument("root", type=Path, help="the dataset it was trained on")
    ap.add_argument("--episodes", type=int, default=6, help="the first N successful episodes")
    ap.add_argument("--out", type=Path, default=Path("outputs/compare_rollout"))
    a = ap.parse_args(argv)
    if a.episodes < 1:
        raise SystemExit(f"--episodes must be >= 1, got {a.episodes}")
    import gymnasium as gym
    from tqdm import tqdm

    import genh2r_plugin  # noqa: F401  (registers the task)
    from genh2r_plugin.policies.genh2r.modeling_genh2r import GenH2RPolicy

    torch.set_num_threads(1)
    episodes = expert_episodes(a.root, a.episodes)
    if not episodes:
        raise SystemExit(f"{a.root}: no successful episode to compare with")
    if len({e["split"] for e in episodes}) > 1:
        raise SystemExit(f"{a.root}: episodes of several splits; compare one split at a time")
    policy = GenH2RPolicy.from_pretrained(a.checkpoint).eval()
    env = gym.make("GenH2R-Handover-v0", split=episodes[0]["split"], camera="raycast", num_points=1024)
    rows = []
    for e in tqdm(episodes, desc="rollouts", unit="scene"):
        rows.append(
            {
                "scene_index": e["scene_index"],
                "expert_time": e["time"],
                "open_loop": open_loop(policy, e),
                "closed_loop": closed_loop(policy, env, e),
            }
        )
    env.close()
    print(f"\n{a.checkpoint} on {len(rows)} {episodes[0]['split']} scenes of {a.root}")
    head = ["scene", "action err", "step ratio", "off 2 cm at", "gap at close", "close", "expert close"]
    print(" | ".join(f"{h:>12}" for h in head) + " | outcome")
    for r in rows:
        o, c = r["open_loop"] or {}, r["closed_loop"]
        gap = c["tcp_gap_at_expert_close"]
        cells = [
            r["scene_index"],
            f"{o['action_error']:.4f}" if o else "-",
            f"{o['step_length_ratio']:.2f}" if o else "-",
            c["first_frame_off_2cm"] if c["first_frame_off_2cm"] is not None else "never",
            f"{gap * 100:.1f} cm" if gap is not None else "-",
            c["close_frame"] if c["close_frame"] is not None else "never",
            c["expert_close_frame"],
        ]
        print(" | ".join(f"{x!s:>12}" for x in cells) + f" | {c['outcome']}")
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "rollouts.json").write_text(
        json.dumps({"checkpoint": str(a.checkpoint), "root": str(a.root), "rollouts": rows}, indent=1)
    )
    plot(rows, a.out / "tcp_gap.png")
    print(f"wrote {a.out / 'rollouts.json'} and {a.out / 'tcp_gap.png'}")


if __name__ == "__main__":
    main()
