"""How predictable are a dataset's labels? A privileged-state MLP's held-out action error.

A learned policy can only be as good as the mapping from what it sees to what the expert did. This fits a
small MLP from the *privileged* state (object and hand poses in the end-effector frame, the object's next
3 poses, the joints, the time step) to the label, holding out every 5th episode, for growing shares of the
episodes, beside the error of always answering the mean action. The error is the policy's own training
loss (L1 between gripper control points moved by the two actions, frames before the gripper closes).
When the MLP cannot beat the mean on held-out episodes even from privileged state, a point-cloud policy
trained on the same episodes cannot either. ``--inputs grasp`` also gives the MLP the grasp the expert
closed on: what that choice alone costs.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from ..motion import delta_to_matrix, invert, pose_to_matrix
from ..observation import ENV_HAND_POSE, ENV_OBJECT_POSE, STATE_TCP_POSE
from ..policies.genh2r.configuration_genh2r import GenH2RConfig
from ..policies.genh2r.modeling_genh2r import point_matching_distance
from .dataset import gripper_open, read_frames

COLUMNS = [
    "action",
    "observation.state",
    "observation.environment_state",
    "future_object_poses",
    "frame_index",
]
INPUTS = ("privileged", "poses", "grasp")
EVAL_EVERY = 250  # MLP steps between held-out evaluations (the best one is reported)


def point_error(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """The policy's loss between two batches of 6D actions."""
    return point_matching_distance(delta_to_matrix(a), delta_to_matrix(b))


def mean_action_error(labels: torch.Tensor, mean_of: torch.Tensor | None = None) -> float:
    """The policy's loss on ``labels`` (6D) of always answering the mean of ``mean_of`` (default: of
    ``labels`` themselves): the score of a fit that learnt nothing of the scene."""
    mean = (labels if mean_of is None else mean_of).mean(0, keepdim=True).expand(len(labels), -1)
    return point_error(mean, labels).mean().item()


def _grasp_in_tcp(tcp, obj, action, episode) -> torch.Tensor:
    """(frames, 12) the grasp each episode's expert closed on (the TCP at its first close, held in the
    object's frame), as seen from the current TCP. Zero where it never closed."""
    out = torch.zeros(len(tcp), 12)
    for e in episode.unique():
        rows = torch.nonzero(episode == e)[:, 0]
        closes = rows[action[rows, 6] < 0]
        if len(closes):
            grasp_in_obj = invert(obj[closes[0]]) @ tcp[closes[0]]
            out[rows] = (invert(tcp[rows]) @ obj[rows] @ grasp_in_obj)[:, :3].flatten(1)
    return out


def features(frames: dict[str, np.ndarray], inputs: str = "privileged") -> tuple[torch.Tensor, ...]:
    """(inputs, 6D labels, episode) of the frames before the gripper closes."""
    if inputs not in INPUTS:
        raise ValueError(f"inputs must be one of {INPUTS}, got {inputs!r}")
    state = torch.from_numpy(frames["observation.state"]).float()
    env = torch.from_numpy(frames["observation.environment_state"]).float()
    tcp, obj_world = pose_to_matrix(state[:, STATE_TCP_POSE]), pose_to_matrix(env[:, ENV_OBJECT_POSE])
    tcp_inv = invert(tcp)
    obj = (tcp_inv @ obj_world)[:, :3].flatten(1)
    hand = (tcp_inv @ pose_to_matrix(env[:, ENV_HAND_POSE]))[:, :3].flatten(1)
    future = torch.from_numpy(frames["future_object_poses"]).float().flatten(1)
    step = torch.from_numpy(frames["frame_index"]).float()[:, None] / 50
    action, episode = torch.from_numpy(frames["action"]).float(), torch.from_numpy(frames["episode"])
    x = torch.cat([obj, hand] if inputs == "poses" else [obj, hand, future, state[:, :9], step], 1)
    if inputs == "grasp":
        x = torch.cat([x, _grasp_in_tcp(tcp, obj_world, action, episode)], 1)
    keep = torch.from_numpy(gripper_open(frames["action"]))
    return x[keep], action[keep, :6], episode[keep]


def fit(x, y, train, val, steps: int, seed: int = 0) -> dict:
    """Held-out error of the MLP at its best evaluation and of the mean action."""
    cfg = GenH2RConfig()
    scale = torch.tensor([cfg.max_delta_pos] * 3 + [cfg.max_delta_rot] * 3)
    torch.manual_seed(seed)
    mu, sd = x[train].mean(0), x[train].std(0) + 1e-6
    xn = (x - mu) / sd
    net = torch.nn.Sequential(
        torch.nn.Linear(x.shape[1], 256), torch.nn.ReLU(), torch.nn.Linear(256, 256), torch.nn.ReLU(),
        torch.nn.Linear(256, 6),
    )  # fmt: skip
    opt = torch.optim.Adam(net.parameters(), 1e-3)
    tr = torch.nonzero(train)[:, 0]
    best, best_train = float("inf"), float("nan")
    for i in range(steps + 1):
        rows = tr[torch.randint(0, len(tr), (64,))]
        loss = point_error(torch.tanh(net(xn[rows])) * scale, y[rows]).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        if i % EVAL_EVERY == 0 or i == steps:
            with torch.no_grad():
                v = point_error(torch.tanh(net(xn[val])) * scale, y[val]).mean().item()
                if v < best:
                    best = v
                    best_train = point_error(torch.tanh(net(xn[train])) * scale, y[train]).mean().item()
    return {"mlp_val": best, "mlp_train": best_train, "mean_val": mean_action_error(y[val], y[train])}


def predictability(roots: list[Path], fractions: list[float], steps: int, inputs: str) -> dict:
    for f in fractions:
        if not 0 < f <= 1:
            raise ValueError(f"--fractions: each must be in (0, 1]; got {f}")
    x, y, episode = features(read_frames(roots, COLUMNS), inputs)
    episodes = int(episode.max()) + 1
    val = episode % 5 == 0
    rows = []
    for frac in fractions:
        n_train = max(1, round(frac * episodes))
        train = ~val & (episode < n_train * 5 / 4)  # the first episodes, every 5th held out
        r = {"fraction": frac, "train_episodes": int(torch.unique(episode[train]).numel())}
        r.update(fit(x, y, train, val, steps))
        r["gain_over_mean"] = 1 - r["mlp_val"] / r["mean_val"]
        rows.append(r)
    return {
        "roots": [str(r) for r in roots],
        "inputs": inputs,
        "episodes": episodes,
        "held_out_frames": int(val.sum()),
        "rows": rows,
    }


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("roots", type=Path, nargs="+", help="LeRobotDataset roots written by genh2r-generate")
    ap.add_argument("--fractions", type=float, nargs="+", default=[0.25, 0.5, 1.0])
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--inputs", choices=INPUTS, default="privileged", help="what the MLP is given")
    ap.add_argument("--out", type=Path, default=Path("outputs/diagnose/predictability.json"))


def run(a: argparse.Namespace) -> dict:
    torch.set_num_threads(1)
    result = predictability(a.roots, a.fractions, a.steps, a.inputs)
    print(f"\n{result['episodes']} episodes, {result['held_out_frames']} held-out frames (every 5th episode)")
    print(f"{'train episodes':>15} {'MLP train':>10} {'MLP held-out':>13} {'mean action':>12} {'gain':>7}")
    for r in result["rows"]:
        print(
            f"{r['train_episodes']:>15} {r['mlp_train']:>10.4f} {r['mlp_val']:>13.4f} "
            f"{r['mean_val']:>12.4f} {100 * r['gain_over_mean']:>6.1f}%"
        )
    return result
