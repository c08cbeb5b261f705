"""How predictable are a dataset's expert actions? A privileged-state MLP's held-out action error.

    .venv/bin/python scripts/action_predictability.py ROOT [ROOT ...] [--fractions 0.25 0.5 1] \
        [--steps 3000] [--inputs privileged|poses|grasp] [--out outputs/action_predictability.json]

A learned policy can only be as good as the mapping from what it sees to what the expert did. This fits a
small MLP from the *privileged* state (object and hand poses in the end-effector frame, the object's
next 3 poses, the joints, the time step) to the expert's action, on every 5th episode held out, for
growing shares of the episodes, and prints its held-out error next to the error of always answering the
mean action. The error is the policy's own training loss (L1 between gripper control points moved by
the two actions, frames before the gripper closes). When the MLP cannot beat the mean on held-out
episodes even from privileged state, a point-cloud policy trained on the same episodes cannot either:
the demonstrations are too few for the expert's choices (which grasp, which way round) to generalise.
``--inputs grasp`` also gives the MLP the grasp the expert closed on: what that choice alone costs.
Prints a table and writes JSON.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import torch

COLUMNS = [
    "action",
    "observation.state",
    "observation.environment_state",
    "future_object_poses",
    "frame_index",
]


def load(roots: list[Path]) -> dict[str, np.ndarray]:
    """Every frame of the datasets under ``roots`` (LeRobot v3 parquet), episodes numbered across them."""
    tables = [pq.read_table(f, columns=COLUMNS) for r in roots for f in sorted(r.glob("data/*/*.parquet"))]
    if not tables:
        raise FileNotFoundError(f"no data/*/*.parquet under {[str(r) for r in roots]}")
    t = pa.concat_tables(tables)
    out = {c: np.array(t.column(c).to_pylist(), dtype=np.float32) for c in COLUMNS}
    out["episode"] = np.cumsum(out["frame_index"] == 0) - 1
    return out


def _grasp_in_tcp(tcp, obj, action, episode) -> torch.Tensor:
    """(frames, 12) the grasp each episode's expert closed on (the TCP at its first close, held in the
    object's frame), as seen from the current TCP: rotation and translation rows. Zero where it never
    closed."""
    from genh2r_plugin.motion import invert

    out = torch.zeros(len(tcp), 12)
    for e in episode.unique():
        rows = torch.nonzero(episode == e)[:, 0]
        closes = rows[action[rows, 6] < 0]
        if len(closes):
            grasp_in_obj = invert(obj[closes[0]]) @ tcp[closes[0]]
            out[rows] = (invert(tcp[rows]) @ obj[rows] @ grasp_in_obj)[:, :3].flatten(1)
    return out


INPUTS = ("privileged", "poses", "grasp")


def features(d: dict[str, np.ndarray], inputs: str = "privileged") -> tuple[torch.Tensor, ...]:
    """(inputs, 6D expert actions, episode) of the frames before the gripper closes. ``privileged``: object
    and hand poses in the end-effector frame, the next 3 object poses, the joints, the time step; ``poses``:
    the two poses only; ``grasp``: the privileged inputs plus the grasp the expert ended up closing on
    (how much of the error is the expert's choice of grasp)."""
    from genh2r_plugin.motion import invert, pose_to_matrix

    if inputs not in INPUTS:
        raise ValueError(f"inputs must be one of {INPUTS}, got {inputs!r}")
    state, env = (
        torch.from_numpy(d["observation.state"]),
        torch.from_numpy(d["observation.environment_state"]),
    )
    tcp, obj_world = pose_to_matrix(state[:, -7:]), pose_to_matrix(env[:, :7])
    tcp_inv = invert(tcp)
    obj = (tcp_inv @ obj_world)[:, :3].flatten(1)
    hand = (tcp_inv @ pose_to_matrix(env[:, 7:]))[:, :3].flatten(1)
    future = torch.from_numpy(d["future_object_poses"]).flatten(1)
    step = torch.from_numpy(d["frame_index"])[:, None] / 50
    action, episode = torch.from_numpy(d["action"]), torch.from_numpy(d["episode"])
    x = torch.cat([obj, hand] if inputs == "poses" else [obj, hand, future, state[:, :9], step], 1)
    if inputs == "grasp":
        x = torch.cat([x, _grasp_in_tcp(tcp, obj_world, action, episode)], 1)
    keep = action[:, 6] > 0
    return x[keep], action[keep, :6], episode[keep]


def point_error(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """The policy's loss between two batches of 6D actions."""
    from genh2r_plugin.motion import delta_to_matrix
    from genh2r_plugin.policies.genh2r.modeling_genh2r import point_matching_distance

    return point_matching_distance(delta_to_matrix(a), delta_to_matrix(b))


def fit(x, y, train, val, steps: int, seed: int = 0) -> dict:
    """Held-out error of the MLP at its best evaluation (every 250 steps) and of the mean action."""
    from genh2r_plugin.policies.genh2r.configuration_genh2r import GenH2RConfig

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
        if i % 250 == 0:
            with torch.no_grad():
                v = point_error(torch.tanh(net(xn[val])) * scale, y[val]).mean().item()
                if v < best:
                    best = v
                    best_train = point_error(torch.tanh(net(xn[train])) * scale, y[train]).mean().item()
    mean = y[train].mean(0, keepdim=True).expand(int(val.sum()), -1)
    return {"mlp_val": best, "mlp_train": best_train, "mean_val": point_error(mean, y[val]).mean().item()}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("roots", type=Path, nargs="+", help="LeRobotDataset roots written by genh2r-generate")
    ap.add_argument("--fractions", type=float, nargs="+", default=[0.25, 0.5, 1.0])
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--inputs", choices=INPUTS, default="privileged", help="what the MLP is given")
    ap.add_argument("--out", type=Path, default=Path("outputs/action_predictability.json"))
    a = ap.parse_args(argv)
    for f in a.fractions:
        if not 0 < f <= 1:
            raise SystemExit(f"--fractions: each must be in (0, 1]; got {f}")
    torch.set_num_threads(1)
    x, y, episode = features(load(a.roots), a.inputs)
    episodes = int(episode.max()) + 1
    val = episode % 5 == 0
    rows = []
    for frac in a.fractions:
        n_train = max(1, round(frac * episodes))
        train = ~val & (episode < n_train * 5 / 4)  # the first episodes, every 5th held out
        r = {"fraction": frac, "train_episodes": int(torch.unique(episode[train]).numel())}
        r.update(fit(x, y, train, val, a.steps))
        r["gain_over_mean"] = 1 - r["mlp_val"] / r["mean_val"]
        rows.append(r)
    print(f"\n{episodes} episodes, {int(val.sum())} held-out frames (every 5th episode)")
    print(f"{'train episodes':>15} {'MLP train':>10} {'MLP held-out':>13} {'mean action':>12} {'gain':>7}")
    for r in rows:
        print(
            f"{r['train_episodes']:>15} {r['mlp_train']:>10.4f} {r['mlp_val']:>13.4f} "
            f"{r['mean_val']:>12.4f} {100 * r['gain_over_mean']:>6.1f}%"
        )
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(
        json.dumps(
            {"roots": [str(r) for r in a.roots], "inputs": a.inputs, "episodes": episodes, "rows": rows},
            indent=1,
        )
    )
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
