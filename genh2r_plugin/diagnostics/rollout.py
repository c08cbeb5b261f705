"""Where a checkpoint leaves its expert's path, on the scenes of its own demonstrations.

A policy that fails on new scenes may not have learned its training scenes either. This plays the
checkpoint (``lerobot-train``'s ``pretrained_model``) closed loop on the scene of each successful episode of
a dataset written by ``genh2r-generate``, through the policy's own ``select_action`` as in ``lerobot-eval``,
and sets it beside the expert's recorded episode, frame for frame:

- open loop, on the expert's own frames before its close: the policy's action error (its training loss,
  point matching, m) and how far it moves a step against the expert (translation length ratio);
- closed loop: the TCP distance between the rollout and the expert at the same frame, the first frame it
  exceeds 2 cm, the frame each closes the gripper, and the policy's outcome.

Writes ``rollouts.json`` and ``tcp_gap.png`` (the distance against time per scene).
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ..constants import CONTROL_DT, ENV_ID, OBS_POINTCLOUD, PAST_OBJECT_MOTION
from ..motion import delta_to_matrix, pose_to_matrix
from ..observation import STATE_TCP_POSE, policy_observation
from ..policies.genh2r.modeling_genh2r import point_matching_distance
from ..policies.genh2r.processor_genh2r import network_batch
from ..sim.rules import Outcome
from .dataset import episode_metadata, first_close, gripper_open, read_frames

COLUMNS = ["action", OBS_POINTCLOUD, "observation.state", PAST_OBJECT_MOTION]
GAP_THRESHOLD = 0.02  # metres


def expert_episodes(root: Path, limit: int) -> list[dict]:
    """The first ``limit`` successful episodes of a genh2r dataset: their records and per-frame arrays."""
    records = [e for e in episode_metadata(root) if e["outcome"] == "success"][:limit]
    frames = read_frames(root, [*COLUMNS, "episode_index"])
    out = []
    for e in records:
        rows = np.flatnonzero(frames["episode_index"] == e["episode_index"])
        out.append({**e, **{c: frames[c][rows] for c in COLUMNS}})
    return out


@dataclass(frozen=True)
class OpenLoopFrames:
    """The network on an expert episode's frames before its close: what it answers and what it is asked."""

    frames: np.ndarray  # the episode's frame indices (gripper open)
    cloud: torch.Tensor  # (F, N, 5) network-layout clouds in the TCP frame
    delta: torch.Tensor  # (F, 6) the network's actions
    expert: torch.Tensor  # (F, 6) the expert's labels
    error: torch.Tensor  # (F,) point-matching distance between the two, metres (the training loss)


@torch.no_grad()
def open_loop_frames(policy, episode: dict) -> OpenLoopFrames | None:
    """The network on the expert's frames before its close, with the stored flow it was trained on; None
    for a policy that needs the past frames (frame stacking, or the flow computed at run time)."""
    cfg = policy.config
    if cfg.frame_stacking or (cfg.use_flow and not cfg.flow_from_dataset):
        return None  # needs the past frames; the stored flow is what the default policy trains on
    label = torch.from_numpy(episode["action"])
    frames = np.flatnonzero(gripper_open(episode["action"]))
    batch = network_batch(episode[OBS_POINTCLOUD][frames], episode["observation.state"][frames])
    state = batch["observation.state"][0]
    tcp = pose_to_matrix(state[:, STATE_TCP_POSE])
    flow = pose_to_matrix(torch.from_numpy(episode[PAST_OBJECT_MOTION][frames])) if cfg.use_flow else None
    delta = policy.network_action(batch[OBS_POINTCLOUD], tcp, motion=flow, state=state)
    expert = label[frames, :6]
    error = point_matching_distance(delta_to_matrix(delta), delta_to_matrix(expert), policy.gripper_points)
    return OpenLoopFrames(frames, batch[OBS_POINTCLOUD], delta, expert, error)


def open_loop(policy, episode: dict) -> dict | None:
    """The open-loop action error and step length of an episode (``open_loop_frames``), averaged."""
    o = open_loop_frames(policy, episode)
    if o is None:
        return None
    ratio = o.delta[:, :3].norm(dim=-1).sum() / o.expert[:, :3].norm(dim=-1).sum().clamp_min(1e-9)
    return {"frames": len(o.frames), "action_error": float(o.error.mean()), "step_length_ratio": float(ratio)}


@torch.no_grad()
def closed_loop(policy, env, episode: dict) -> dict:
    policy.reset()
    obs, info = env.reset(options={"scene_index": episode["scene_index"]})
    expert_tcp = episode["observation.state"][:, 9:12]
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
    expert_close = first_close(episode["action"])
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
    from ..viz import pyplot

    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 4))
    for r in rows:
        gap = np.array(r["closed_loop"]["tcp_gap"]) * 100
        line = ax.plot(np.arange(len(gap)) * CONTROL_DT, gap, label=f"scene {r['scene_index']}")[0]
        if r["closed_loop"]["expert_close_frame"] is not None:
            ax.axvline(
                r["closed_loop"]["expert_close_frame"] * CONTROL_DT, color=line.get_color(), ls=":", lw=1
            )
    ax.axhline(GAP_THRESHOLD * 100, color="k", lw=0.8, ls="--")
    ax.set_xlabel("time (s); dotted: the expert closes")
    ax.set_ylabel("TCP distance from the expert (cm)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def add_checkpoint_arguments(ap: argparse.ArgumentParser, root_help: str, episodes: int, out: str) -> None:
    """A checkpoint, a genh2r dataset and its first N successful episodes: what the open-loop probes read."""
    ap.add_argument("checkpoint", type=Path, help="a pretrained_model folder")
    ap.add_argument("root", type=Path, help=root_help)
    ap.add_argument("--episodes", type=int, default=episodes, help="the first N successful episodes")
    ap.add_argument("--out", type=Path, default=Path(f"outputs/diagnose/{out}"))


def add_arguments(ap: argparse.ArgumentParser) -> None:
    add_checkpoint_arguments(ap, "the dataset it was trained on", 6, "rollout.json")


def run(a: argparse.Namespace) -> dict:
    if a.episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {a.episodes}")
    import gymnasium as gym
    from tqdm import tqdm

    from ..policies.genh2r.modeling_genh2r import GenH2RPolicy

    torch.set_num_threads(1)
    episodes = expert_episodes(a.root, a.episodes)
    if not episodes:
        raise ValueError(f"{a.root}: no successful episode to compare with")
    if len({e["split"] for e in episodes}) > 1:
        raise ValueError(f"{a.root}: episodes of several splits; compare one split at a time")
    policy = GenH2RPolicy.from_pretrained(a.checkpoint).eval()
    env = gym.make(ENV_ID, split=episodes[0]["split"], camera="raycast", num_points=policy.config.num_points)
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
    a.out.parent.mkdir(parents=True, exist_ok=True)
    plot(rows, a.out.with_name(a.out.stem + "_tcp_gap.png"))
    print(f"wrote {a.out.with_name(a.out.stem + '_tcp_gap.png')}")
    return {"checkpoint": str(a.checkpoint), "root": str(a.root), "rollouts": rows}
