"""One reader for the probes: a genh2r dataset's columns as numpy arrays, straight from its parquet files,
with the episode metadata ``genh2r-generate`` writes beside it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from ..lerobot_compat import column_array

EPISODES_FILE = "meta/genh2r_episodes.json"


def _data_files(root: Path) -> list[Path]:
    files = sorted(Path(root).glob("data/*/*.parquet"))
    if not files:
        raise FileNotFoundError(f"{root}: no data/*/*.parquet (not a dataset written by genh2r-generate)")
    return files


def _shapes(root: Path) -> dict[str, tuple[int, ...]]:
    info = Path(root) / "meta" / "info.json"
    if not info.exists():
        raise FileNotFoundError(f"{info}: missing (not a LeRobotDataset)")
    features = json.loads(info.read_text())["features"]
    return {k: tuple(v["shape"]) if tuple(v["shape"]) != (1,) else () for k, v in features.items()}


def read_frames(roots: Path | list[Path], columns: list[str]) -> dict[str, np.ndarray]:
    """Every frame's ``columns`` of the datasets under ``roots``, in file order, plus ``episode``: the
    episode of each frame numbered across the datasets (0, 1, ... in order)."""
    roots = [roots] if isinstance(roots, (str, Path)) else list(roots)
    out: dict[str, list[np.ndarray]] = {c: [] for c in columns}
    episodes, offset = [], 0
    for root in roots:
        shapes = _shapes(root)
        missing = [c for c in columns if c not in shapes]
        if missing:
            raise KeyError(f"{root}: no column {missing}; it has {sorted(shapes)}")
        wanted = sorted(set(columns) | {"episode_index"})
        table = pa.concat_tables([pq.read_table(f, columns=wanted) for f in _data_files(root)])
        for c in columns:
            out[c].append(column_array(table.column(c), shapes[c]))
        index = column_array(table.column("episode_index"), ())
        _, dense = np.unique(index, return_inverse=True)
        episodes.append(dense + offset)
        offset += int(dense.max()) + 1 if len(dense) else 0
    frames = {c: np.concatenate(v) for c, v in out.items()}
    frames["episode"] = np.concatenate(episodes)
    return frames


def episode_metadata(root: Path) -> list[dict]:
    """The per-episode records ``genh2r-generate`` writes (scene, split, outcome, time, DART, ...)."""
    path = Path(root) / EPISODES_FILE
    if not path.exists():
        raise FileNotFoundError(f"{path}: missing (the per-episode records of genh2r-generate)")
    return json.loads(path.read_text())


def episode_records(root: Path, episode_index: np.ndarray) -> dict[int, dict]:
    """``episode_metadata`` by episode index, refusing a dataset whose frames (their ``episode_index``
    column) hold episodes the metadata does not record: an interrupted ``genh2r-generate``."""
    records = {int(r["episode_index"]): r for r in episode_metadata(root)}
    missing = sorted(set(np.unique(episode_index).tolist()) - set(records))
    if missing:
        raise ValueError(
            f"{root}/{EPISODES_FILE} records {len(records)} episodes, but the dataset's frames "
            f"also hold episodes {missing[0]}..{missing[-1]}: episodes written after the metadata (an "
            "interrupted genh2r-generate; run it again on this --root to recover the dataset)"
        )
    return records


def gripper_open(action: np.ndarray) -> np.ndarray:
    """The frames whose label keeps the gripper open: before the close, what the network is trained on."""
    return np.asarray(action)[:, 6] > 0


def first_close(action: np.ndarray) -> int | None:
    """The first frame of one episode whose label closes the gripper, or None if it never closes."""
    closes = np.flatnonzero(np.asarray(action)[:, 6] < 0)
    return int(closes[0]) if len(closes) else None
