"""The patches to LeRobot internals (``genh2r_plugin/lerobot_compat.py``): each still finds what it
patches, the reading patch gives LeRobot's own tensors, and a LeRobot upgrade is noticed here."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from lerobot.datasets.io_utils import hf_transform_to_torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset

import genh2r_plugin.policies.genh2r  # noqa: F401  (applies the patches, as plugin discovery does)
from genh2r_plugin import lerobot_compat
from genh2r_plugin.constants import FPS
from genh2r_plugin.demos.writer import dataset_features
from genh2r_plugin.policies.genh2r.processor_genh2r import TRAINING_TARGETS


def test_the_patches_were_written_against_the_installed_lerobot():
    """A LeRobot upgrade fails here first: re-read ``lerobot_compat.py``'s patches against the new
    internals (``DatasetReader._load_hf_dataset`` / ``_query_hf_dataset``, ``converters``'
    ``_COMPLEMENTARY_KEYS``, ``dataset_writer.embed_images``, the ``cfg`` local of ``lerobot-eval``'s
    and ``lerobot-train``'s functions above ``EnvConfig.create_envs``), then move ``LEROBOT_VERSION``."""
    assert lerobot_compat.installed_lerobot_version() == lerobot_compat.LEROBOT_VERSION
    assert lerobot_compat.point_cloud_datasets_read_as_tensors()
    assert lerobot_compat.batch_keys_are_kept(TRAINING_TARGETS)


def _write(root, episodes=2, frames=9):
    rng = np.random.default_rng(0)
    features = dataset_features()
    ds = LeRobotDataset.create("local/compat", fps=FPS, features=features, root=root, use_videos=False)
    for _ in range(episodes):
        for _ in range(frames):
            frame = {"task": "handover"}
            for key, spec in features.items():
                if np.dtype(spec["dtype"]).kind == "f":
                    frame[key] = rng.normal(size=spec["shape"]).astype(spec["dtype"])
                else:
                    frame[key] = rng.integers(-900, 900, spec["shape"]).astype(spec["dtype"])
            ds.add_frame(frame)
        ds.save_episode()
    ds.finalize()
    return root


def _assert_same_item(ours: dict, stock: dict) -> None:
    assert ours.keys() == stock.keys()
    for key, value in stock.items():
        if isinstance(value, torch.Tensor):
            assert ours[key].dtype == value.dtype and ours[key].shape == value.shape, key
            assert torch.equal(ours[key], value), key
        else:
            assert ours[key] == value, key


@pytest.mark.parametrize("past_frames", [False, True])
def test_point_cloud_datasets_read_as_lerobot_reads_them(tmp_path, past_frames):
    root = _write(tmp_path / "ds")
    delta = {"observation.pointcloud": [-3 / FPS, -2 / FPS, -1 / FPS, 0.0]} if past_frames else None
    ours = LeRobotDataset("local/compat", root=root, delta_timestamps=delta)
    stock = LeRobotDataset("local/compat", root=root, delta_timestamps=delta)
    stock.reader.hf_dataset.set_transform(hf_transform_to_torch)  # LeRobot's own reading
    assert ours.reader.hf_dataset.format["type"] == lerobot_compat.TENSOR_FORMAT
    for i in (0, 1, 8, 9, 17):  # first frames (padded past), an episode's last and the next one's first
        _assert_same_item(ours[i], stock[i])
    first = ours[0]["observation.pointcloud"]
    assert first.shape == ((4, 1024, 4) if past_frames else (1024, 4)) and first.dtype == torch.int64


def test_other_datasets_keep_lerobots_reading(tmp_path):
    features = {"observation.state": {"dtype": "float32", "shape": (3,), "names": None}}
    root = tmp_path / "p"
    ds = LeRobotDataset.create("local/plain", fps=10, features=features, root=root, use_videos=False)
    for _ in range(3):
        ds.add_frame({"observation.state": np.ones(3, np.float32), "task": "t"})
    ds.save_episode()
    ds.finalize()
    back = LeRobotDataset("local/plain", root=root)
    assert back.reader.hf_dataset.format["type"] != lerobot_compat.TENSOR_FORMAT
    assert not lerobot_compat.reads_as_tensors({"observation.image": {"dtype": "image"}})


def test_image_embedding_is_skipped_only_where_there_is_no_image(monkeypatch):
    import datasets
    from lerobot.datasets import dataset_writer

    calls = []
    monkeypatch.setattr(dataset_writer, "embed_images", lambda ds: calls.append(ds) or ds)
    lerobot_compat.skip_image_embedding_without_images()
    lerobot_compat.skip_image_embedding_without_images()  # idempotent: one wrapper, not two
    plain = datasets.Dataset.from_dict({"x": [1, 2]})
    assert dataset_writer.embed_images(plain) is plain and calls == []
    images = datasets.Dataset.from_dict(
        {"im": [np.zeros((4, 4, 3), np.uint8)]}, features=datasets.Features({"im": datasets.Image()})
    )
    dataset_writer.embed_images(images)
    assert calls == [images]  # LeRobot's own embedding still runs for a dataset with images


def _read_in_a_fresh_interpreter(blob: bytes) -> tuple[str, tuple[int, ...]]:
    import pickle

    item = pickle.loads(blob)[3]
    return str(item["observation.pointcloud"].dtype), tuple(item["observation.pointcloud"].shape)


@pytest.mark.slow  # a minute or more: the full suite runs it (README), the inner loop not
def test_a_spawned_dataloader_worker_reads_as_the_main_process(tmp_path):
    """lerobot-train's DataLoader workers are spawned: they unpickle the dataset in an interpreter that
    never imported the plugin, and must read it with the same format and patches."""
    import multiprocessing as mp
    import pickle

    root = _write(tmp_path / "ds")
    delta = {"observation.pointcloud": [-1 / FPS, 0.0]}
    ds = LeRobotDataset("local/compat", root=root, delta_timestamps=delta)
    with mp.get_context("spawn").Pool(1) as pool:
        dtype, shape = pool.apply(_read_in_a_fresh_interpreter, (pickle.dumps(ds),))
    assert (dtype, shape) == ("torch.int64", (2, 1024, 4))
