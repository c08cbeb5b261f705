"""Pictures: an episode video (third-person view beside the wrist point cloud) and a montage of scenes.

genh2r-viz episode --split simple_test --index 1 --out docs/episode.mp4
genh2r-viz montage --split t0_test --num 8 --out docs/montage.png
genh2r-viz imitation 300=a.json 600=b.json --x-label "training steps" --out docs/imitation.png
genh2r-viz imitation run1:300=a.json run2:300=b.json --reference simple_test --out docs/runs.png
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

import numpy as np

from .constants import ENV_ID

log = logging.getLogger("genh2r.viz")


def pyplot():
    """matplotlib's pyplot on the Agg backend: figures go to files, on machines with no display."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def point_cloud_image(pc: np.ndarray, size: int = 512, title: str = "") -> np.ndarray:
    """The wrist point cloud (N, 5: xyz in the EE frame + one-hot) as seen along the approach axis."""
    plt = pyplot()

    fig = plt.figure(figsize=(size / 100, size / 100), dpi=100)
    ax = fig.add_axes([0.08, 0.08, 0.88, 0.84])
    visible = pc[:, 3:].sum(axis=1) > 0
    obj, hand = visible & (pc[:, 3] > 0), visible & (pc[:, 4] > 0)
    ax.scatter(pc[obj, 1], -pc[obj, 0], s=3, c=pc[obj, 2], cmap="Blues_r", vmin=0, vmax=0.8, label="object")
    ax.scatter(
        pc[hand, 1], -pc[hand, 0], s=3, c=pc[hand, 2], cmap="Oranges_r", vmin=0, vmax=0.8, label="hand"
    )
    ax.add_patch(plt.Rectangle((-0.05, -0.02), 0.1, 0.04, fill=False, ls="--", color="k"))
    ax.set_xlim(-0.4, 0.4)
    ax.set_ylim(-0.4, 0.4)
    ax.set_aspect("equal")
    ax.set_title(title or "wrist point cloud (EE frame, colour = depth)", fontsize=8)
    ax.legend(loc="upper right", fontsize=7)
    ax.tick_params(labelsize=6)
    fig.canvas.draw()
    img = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    plt.close(fig)
    return img


def _save(fig, out: Path) -> Path:
    """Lay out, write and close a matplotlib figure (the folder made if missing)."""
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    pyplot().close(fig)
    return out


def plot_success_curves(curves: dict[str, list], out: Path, title: str = "") -> Path:
    """Success(t) against t / T_max for each method (``{label: [EpisodeResult, ...]}``); AS is the area."""
    plt = pyplot()

    from .sim.metrics import compute_metrics, success_curve

    fig, ax = plt.subplots(figsize=(5, 3.6), dpi=120)
    for label, results in curves.items():
        ts, ys = success_curve(results)
        m = compute_metrics(results)
        ax.step(
            ts, 100 * ys, where="post", label=f"{label} (S {m.success_rate:.1f}, AS {m.average_success:.1f})"
        )
    ax.set_xlabel("t / T_max  (T_max = 13 s)")
    ax.set_ylabel("success within t (%)")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper left")
    ax.set_title(title or "success vs. time (area = AS)", fontsize=9)
    return _save(fig, out)


def plot_imitation_errors(
    series: dict[str, dict[float, dict]],
    out: Path,
    x_label: str,
    reference: str | None = None,
    labels: dict[str, str] | None = None,
    target_mm: float | None = None,
    log_x: bool = False,
    title: str = "",
) -> Path:
    """Action error (mm) of ``genh2r-imitation-error`` results against x (``{series: {x: result}}``).

    One unnamed series (``""``): one line per scored dataset, dashed the error of always answering the
    mean training action on ``reference`` (default: the last dataset). Named series (e.g. one per training
    run): one line each, of the ``reference`` dataset, with its own mean-action line dashed."""
    plt = pyplot()

    results = [r for points in series.values() for r in points.values()]
    keys = list(dict.fromkeys(k for r in results for k in r["datasets"]))
    reference = reference or keys[-1]
    labels = labels or {}
    by_dataset = list(series) == [""]
    lines = (  # (label, points, dataset key)
        [(labels.get(k, k), series[""], k) for k in keys]
        if by_dataset
        else [(labels.get(name, name), points, reference) for name, points in series.items()]
    )
    fig, ax = plt.subplots(figsize=(6.4, 3.6), dpi=120)

    def curve(points: dict[float, dict], key: str, field: str) -> tuple[list[float], list[float]]:
        xs = [x for x in sorted(points) if key in points[x]["datasets"]]
        return xs, [1000 * points[x]["datasets"][key][field] for x in xs]

    for label, points, key in lines:
        (line,) = ax.plot(*curve(points, key, "action_error"), "o-", label=label)
        if not by_dataset:  # each run's own reference: its training set's mean action
            ax.plot(*curve(points, key, "mean_action_error"), "--", color=line.get_color(), alpha=0.6)
    mean_label = f"{labels.get(reference, reference)}: the mean training action"
    if by_dataset:
        ax.plot(*curve(series[""], reference, "mean_action_error"), "k--", label=mean_label)
    else:
        ax.plot([], [], "k--", alpha=0.6, label=mean_label)
    if target_mm is not None:
        ax.axhline(target_mm, color="grey", ls=":", label=f"{target_mm:g} mm")
    if log_x:
        ax.set_xscale("log")
    ax.set_xlabel(x_label)
    ax.set_ylabel("action error, open loop (mm)")
    ax.set_ylim(0, None)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title(title or "imitation error (genh2r-imitation-error)", fontsize=9)
    return _save(fig, out)


def _imitation_points(specs: list[str]) -> dict[str, dict[float, dict]]:
    """``[SERIES:]X=FILE`` arguments -> ``{series: {x: the result JSON}}``; a ValueError names the bad
    argument or file."""
    import json

    series: dict[str, dict[float, dict]] = {}
    for spec in specs:
        head, sep, path = spec.partition("=")
        name, _, x = head.rpartition(":")
        try:
            value = float(x)
        except ValueError:
            value = None
        if not sep or value is None:
            raise ValueError(f"{spec!r} is not [SERIES:]X=FILE (X a number, FILE a result JSON)")
        try:
            result = json.loads(Path(path).read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise ValueError(f"cannot read {path}: {e}") from e
        if not isinstance(result, dict) or not isinstance(result.get("datasets"), dict):
            raise ValueError(f"{path} has no 'datasets' (not genh2r-imitation-error's)")
        series.setdefault(name, {})[value] = result
    if "" in series and len(series) > 1:
        raise ValueError("name every point's series (SERIES:X=FILE) or none")
    return series


def _fit(image, size: int):
    """``image`` scaled to fit a ``size`` square, centred on black (keeps a side-by-side video's aspect)."""
    from PIL import Image

    scale = size / max(image.size)
    scaled = image.resize((max(1, round(image.width * scale)), max(1, round(image.height * scale))))
    tile = Image.new("RGB", (size, size))
    tile.paste(scaled, ((size - scaled.width) // 2, (size - scaled.height) // 2))
    return tile


def episode_grid_gif(
    videos: list[tuple[Path, str]], out: Path, size: int = 192, columns: int = 3, stride: int = 2
) -> Path:
    """Tile episode videos (each with a caption) into one looping GIF; short ones hold their last frame."""
    import av
    from PIL import Image, ImageDraw

    clips = []
    for path, caption in videos:
        with av.open(str(path)) as container:
            frames = [_fit(f.to_image(), size) for f in container.decode(video=0)][::stride]
        if frames:
            clips.append((frames, caption))
    if not clips:
        raise ValueError(f"no decodable frames in {[str(v) for v, _ in videos]}")
    rows = -(-len(clips) // columns)
    caption_h = 40
    length = max(len(f) for f, _ in clips)
    canvas = []
    for t in range(length):
        img = Image.new("RGB", (columns * size, rows * (size + caption_h)), "white")
        draw = ImageDraw.Draw(img)
        for k, (frames, caption) in enumerate(clips):
            x, y = (k % columns) * size, (k // columns) * (size + caption_h)
            img.paste(frames[min(t, len(frames) - 1)], (x, y))
            words, line = caption.split(), ""
            lines = []
            for w in words:  # wrap the caption to the tile's width (about 6 px per character)
                if len(line) + len(w) + 1 > size // 6:
                    lines.append(line)
                    line = w
                else:
                    line = f"{line} {w}".strip()
            lines.append(line)
            draw.multiline_text((x + 2, y + size + 1), "\n".join(lines[:3]), fill="black", spacing=1)
        canvas.append(img.convert("P", palette=Image.Palette.ADAPTIVE, colors=128))
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    duration_ms = int(1000 * 0.13 * stride)
    canvas[0].save(out, save_all=True, append_images=canvas[1:], duration=duration_ms, loop=0, optimize=True)
    return out


def _make_env(split: str, camera: str):
    import gymnasium as gym
    import torch

    import genh2r_plugin  # noqa: F401

    torch.set_num_threads(1)
    return gym.make(ENV_ID, split=split, camera=camera, render_mode="rgb_array")


def record_episode(
    split: str, index: int, out: Path, policy: str = "scripted", camera: str = "raycast", fps: int = 8
) -> dict:
    """Run one episode and write a side-by-side video; returns the outcome."""
    import imageio.v2 as imageio
    from tqdm import tqdm

    from .demos.planners import PLANNERS, HandoverPlanner, PlannerConfig
    from .demos.scripted import ScriptedHandover
    from .sim.rules import Outcome

    env = _make_env(split, camera)
    obs, info = env.reset(options={"scene_index": index})
    if policy == "scripted":
        actor = ScriptedHandover(env)
    elif policy in PLANNERS:  # a privileged expert, as genh2r-generate runs it
        actor = HandoverPlanner(env, PlannerConfig(policy))
    else:
        actor = None  # idle: the gripper stays open and still
    frames = []
    for _ in tqdm(range(100), desc=f"{split}[{index}]", unit="step"):
        action = actor.act() if actor else np.array([0, 0, 0, 0, 0, 0, 1.0], np.float32)
        obs, _, term, trunc, info = env.step(action)
        view = env.render()[0].cpu().numpy()
        pc = point_cloud_image(
            obs["extra"]["pointcloud"][0].numpy(),
            view.shape[0],
            f"t = {float(info['elapsed_time']):.2f} s  {Outcome(int(info['outcome'])).label}",
        )
        frames.append(np.concatenate([view, pc], axis=1))
        if term or trunc:
            break
    env.close()
    out.parent.mkdir(parents=True, exist_ok=True)
    if out.suffix == ".gif":
        imageio.mimsave(out, frames, duration=1 / fps, loop=0)
    else:
        imageio.mimsave(out, frames, fps=fps)
    result = {
        "split": split,
        "index": index,
        "outcome": Outcome(int(info["outcome"])).label,
        "time": float(info["outcome_time"]),
        "frames": len(frames),
        "video": str(out),
    }
    log.info("episode %s", result)
    return result


def scene_montage(split: str, num: int, out: Path, cols: int = 4, start: int = 0, steps: int = 10) -> Path:
    """A grid of third-person views of ``num`` scenes, each after ``steps`` control steps of waiting."""
    import imageio.v2 as imageio
    from PIL import Image, ImageDraw
    from tqdm import tqdm

    env = _make_env(split, "raycast")
    tiles = []
    for index in tqdm(range(start, start + num), desc="scenes", unit="scene"):
        env.reset(options={"scene_index": index})
        for _ in range(steps):
            env.step(np.array([0, 0, 0, 0, 0, 0, 1.0], np.float32))
        img = Image.fromarray(env.render()[0].cpu().numpy()).resize((320, 320))
        spec = env.unwrapped.scene_specs[0]
        ImageDraw.Draw(img).text(
            (6, 6),
            f"{split}[{index}] {spec.object_family} {spec.object_size * 100:.0f} cm {spec.hand.side} hand",
            fill=(255, 255, 255),
        )
        tiles.append(np.asarray(img))
    env.close()
    rows = int(np.ceil(len(tiles) / cols))
    blank = np.zeros_like(tiles[0])
    tiles += [blank] * (rows * cols - len(tiles))
    grid = np.concatenate(
        [np.concatenate(tiles[r * cols : (r + 1) * cols], axis=1) for r in range(rows)], axis=0
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    imageio.imwrite(out, grid)
    return out


def main(argv: list[str] | None = None) -> None:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    parser = argparse.ArgumentParser(
        prog="genh2r-viz", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = parser.add_subparsers(dest="command", required=True)
    ep = sub.add_parser("episode", help="video of one episode beside its wrist point cloud")
    ep.add_argument("--split", default="simple_test")
    ep.add_argument("--index", type=int, default=1)
    ep.add_argument(
        "--policy", choices=["scripted", "idle", "destination", "dense", "landmark"], default="scripted"
    )
    ep.add_argument("--camera", choices=["raycast", "sapien"], default="raycast")
    ep.add_argument("--out", type=Path, default=Path("outputs/episode.mp4"))
    mo = sub.add_parser("montage", help="PNG grid of scenes")
    mo.add_argument("--split", default="t0_test")
    mo.add_argument("--num", type=int, default=8)
    mo.add_argument("--start", type=int, default=0)
    mo.add_argument("--out", type=Path, default=Path("outputs/montage.png"))
    im = sub.add_parser("imitation", help="plot genh2r-imitation-error results against steps or data")
    im.add_argument(
        "points", nargs="+", metavar="[SERIES:]X=FILE", help="an x value and its result JSON (SERIES: a run)"
    )
    im.add_argument("--x-label", default="training steps")
    im.add_argument(
        "--reference",
        help="the dataset drawn for named series, and its mean-action error (default: the last)",
    )
    im.add_argument("--label", action="append", default=[], metavar="KEY=TEXT", help="a legend for a key")
    im.add_argument("--target-mm", type=float, help="a horizontal line at this error")
    im.add_argument("--log-x", action="store_true")
    im.add_argument("--title", default="")
    im.add_argument("--out", type=Path, default=Path("outputs/imitation_error.png"))
    args = parser.parse_args(argv)
    if args.command == "imitation":
        if any("=" not in label for label in args.label):
            im.error(f"--label takes KEY=TEXT, got {args.label}")
        labels = dict(label.split("=", 1) for label in args.label)
        try:
            points = _imitation_points(args.points)
        except ValueError as e:
            im.error(str(e))
        print(
            plot_imitation_errors(
                points, args.out, args.x_label, args.reference, labels, args.target_mm, args.log_x, args.title
            )
        )
        return
    from .scenes import check_split

    check_split(args.split)
    if args.command == "episode":
        check_split(args.split, args.index)
        print(record_episode(args.split, args.index, args.out, args.policy, args.camera))
    else:
        if args.num < 1:
            parser.error(f"--num must be >= 1, got {args.num}")
        check_split(args.split, args.start + args.num - 1)
        print(scene_montage(args.split, args.num, args.out, start=args.start))


if __name__ == "__main__":
    main()
