"""What a dataset's labels let a one-frame policy learn, and where the policy's grasp rule would fire.

    .venv/bin/python scripts/demo_diagnostics.py ROOT [--out outputs/demo_diagnostics.json]

Two checks on demonstrations written by ``genh2r-generate``, on the frames before the gripper closes:

1. Label noise, DART episodes against clean ones: the error of always answering the mean action, and
   the distance between consecutive labels of one episode (both the policy's point-matching loss, m).
   A label that jumps as far from one frame to the next as it lies from the mean is not a function of
   one frame that a network can fit: under DART the expert corrects the last random push it got.
2. The grasp rule on the expert's own clouds: the frame it first fires at, against the frame the expert
   closes at. Firing earlier closes on air in front of the object; never firing times out.

Prints both tables and writes JSON.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import torch

COLUMNS = ["action", "observation.pointcloud", "episode_index"]


def load(root: Path) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """(actions, network-layout clouds, episode per frame, DART flag per frame) of a LeRobot v3 dataset."""
    from genh2r_plugin.policies.genh2r.processor_genh2r import GenH2RPointCloudProcessorStep

    files = sorted(root.glob("data/*/*.parquet"))
    if not files:
        raise FileNotFoundError(f"{root}: no data/*/*.parquet (not a dataset written by genh2r-generate)")
    meta = root / "meta" / "genh2r_episodes.json"
    if not meta.exists():
        raise FileNotFoundError(f"{meta}: missing (the per-episode DART flags come from it)")
    t = pa.concat_tables([pq.read_table(f, columns=COLUMNS) for f in files])
    action = torch.tensor(np.array(t.column("action").to_pylist(), np.float32))
    episode = torch.tensor(t.column("episode_index").to_numpy())
    cloud = np.stack([np.asarray(c, np.int16) for c in t.column("observation.pointcloud").to_pylist()])
    step = GenH2RPointCloudProcessorStep()
    cloud = step.observation({step.key: torch.from_numpy(cloud)})[step.key]
    dart = {int(r["episode_index"]): bool(r.get("dart", False)) for r in json.loads(meta.read_text())}
    return action, cloud, episode, torch.tensor([dart[int(e)] for e in episode])


def label_noise(action: torch.Tensor, episode: torch.Tensor, dart: torch.Tensor) -> list[dict]:
    from genh2r_plugin.motion import delta_to_matrix
    from genh2r_plugin.policies.genh2r.modeling_genh2r import point_matching_distance

    def error(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        return point_matching_distance(delta_to_matrix(a), delta_to_matrix(b))

    open_ = action[:, 6] > 0
    pairs = (episode[1:] == episode[:-1]) & open_[1:] & open_[:-1]
    step_error = error(action[1:, :6], action[:-1, :6])
    rows = []
    for name, subset in (("DART", dart), ("clean", ~dart), ("all", torch.ones_like(dart))):
        m = open_ & subset
        if not m.any():
            continue
        y = action[m, :6]
        rows.append(
            {
                "episodes": int(torch.unique(episode[m]).numel()),
                "subset": name,
                "frames": int(m.sum()),
                "mean_action_error": float(error(y.mean(0, keepdim=True).expand(len(y), -1), y).mean()),
                "consecutive_label_distance": float(step_error[pairs & subset[1:]].mean()),
            }
        )
    return rows


def grasp_rule_offsets(action: torch.Tensor, cloud: torch.Tensor, episode: torch.Tensor, **region) -> dict:
    """Per episode that closes: first frame the rule fires minus the frame the expert closes at.
    ``region``: GenH2RConfig fields of the rule (``closing_region_z``, ...) other than the defaults."""
    from genh2r_plugin.policies.genh2r.configuration_genh2r import GenH2RConfig
    from genh2r_plugin.policies.genh2r.modeling_genh2r import closing_region_count

    cfg = GenH2RConfig(device="cpu", **region)
    fires = closing_region_count(cloud, cfg) >= cfg.grasp_min_points
    offsets = []
    for e in torch.unique(episode).tolist():
        rows = torch.nonzero(episode == e)[:, 0]
        closed = torch.nonzero(action[rows, 6] < 0)[:, 0]
        if len(closed) == 0:
            continue
        close = int(closed[0])
        hit = torch.nonzero(fires[rows[: close + 1]])[:, 0]
        offsets.append(int(hit[0]) - close if len(hit) else None)
    fired = np.array([o for o in offsets if o is not None])
    n = len(offsets)
    return {
        "episodes": n,
        "closing_region": {
            "z": list(cfg.closing_region_z),
            "half_y": cfg.closing_region_half_y,
            "half_x": cfg.closing_region_half_x,
            "min_points": cfg.grasp_min_points,
        },
        "never_fires": (n - len(fired)) / max(n, 1),
        "fires_more_than_2_frames_early": float((fired < -2).sum()) / max(n, 1),
        "fires_within_2_frames": float(((fired >= -2) & (fired <= 0)).sum()) / max(n, 1),
        "median_offset": float(np.median(fired)) if len(fired) else None,
        "offsets": offsets,
    }


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("root", type=Path, help="a LeRobotDataset root written by genh2r-generate")
    ap.add_argument("--out", type=Path, default=Path("outputs/demo_diagnostics.json"))
    ap.add_argument("--closing-region-z", type=float, nargs=2, metavar=("LO", "HI"), help="metres, TCP frame")
    ap.add_argument("--closing-region-half-y", type=float)
    a = ap.parse_args(argv)
    region = {}
    if a.closing_region_z is not None:
        region["closing_region_z"] = tuple(a.closing_region_z)
    if a.closing_region_half_y is not None:
        region["closing_region_half_y"] = a.closing_region_half_y
    action, cloud, episode, dart = load(a.root)
    noise = label_noise(action, episode, dart)
    rule = grasp_rule_offsets(action, cloud, episode, **region)
    print(f"\n{a.root}: frames before the gripper closes (point-matching error, m)")
    print(f"{'subset':>7} {'episodes':>9} {'frames':>7} {'mean action':>12} {'consecutive labels':>19}")
    for r in noise:
        print(
            f"{r['subset']:>7} {r['episodes']:>9} {r['frames']:>7} {r['mean_action_error']:>12.4f} "
            f"{r['consecutive_label_distance']:>19.4f}"
        )
    print(
        f"\ngrasp rule on the expert's clouds ({rule['episodes']} episodes that close): within 2 frames "
        f"before the expert closes {100 * rule['fires_within_2_frames']:.1f} %, earlier "
        f"{100 * rule['fires_more_than_2_frames_early']:.1f} %, never {100 * rule['never_fires']:.1f} %, "
        f"median offset {rule['median_offset']} frames"
    )
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps({"root": str(a.root), "label_noise": noise, "grasp_rule": rule}, indent=1))
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
