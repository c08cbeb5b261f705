"""Every patch this plugin makes to LeRobot internals, in one place.

LeRobot has no public hook for any of them, so each is applied once, when the plugin is imported (LeRobot's
plugin discovery imports it before any dataset or pipeline is built), and each checks that the internal
it patches still exists. ``tests/test_lerobot_compat.py`` pins the LeRobot version these were written
against, so an upgrade is noticed and the patches are re-read.

- ``keep_batch_keys``: LeRobot's ``batch_to_transition`` keeps observations, the action, padding flags
  and a fixed tuple of metadata keys and drops the rest; the policy's training targets are added to it.
- ``load_point_cloud_datasets_as_tensors``: LeRobot reads every frame as Python lists and converts them
  with ``torch.tensor`` (4 ms a frame for a 1024-point cloud, the most of a DataLoader worker's time);
  a point-cloud dataset of plain numeric columns is read straight from its Arrow buffers instead, by a
  ``datasets`` formatter registered here (``ArrowTensorFormatter``): the same tensors, dtypes and
  shapes, at a third of the cost (``scripts/bench_policy.py``'s loading rows).
- ``skip_image_embedding_without_images``: LeRobot embeds image bytes row by row into every saved
  episode; a dataset with no image feature skips that pass (0.2-0.3 s an episode, nothing changed).
- ``running_pipeline_config``: LeRobot passes only the env config to ``EnvConfig.create_envs``; the
  ``lerobot-eval`` / ``lerobot-train`` config that holds it (output folder, seed, episode count) is found
  by walking up the caller's stack.
"""

from __future__ import annotations

import inspect
from collections.abc import Iterable
from typing import Any

import datasets
import datasets.formatting
import lerobot
import numpy as np
import pyarrow as pa
import torch
from datasets.features.features import require_storage_embed
from lerobot.datasets import dataset_reader, dataset_writer
from lerobot.processor import converters

from .constants import OBS_POINTCLOUD

Tensor = torch.Tensor

LEROBOT_VERSION = "0.6.1"  # the version these patches were written against (tests/test_lerobot_compat.py)

TENSOR_FORMAT = "genh2r_arrow_tensors"
_NUMERIC_DTYPES = ("int", "uint", "float", "bool")


def keep_batch_keys(keys: Iterable[str]) -> None:
    """Add ``keys`` to the metadata keys LeRobot's ``batch_to_transition`` keeps, where it still has the
    tuple (``batch_keys_are_kept`` says whether it did)."""
    kept = getattr(converters, "_COMPLEMENTARY_KEYS", None)
    if isinstance(kept, tuple):
        converters._COMPLEMENTARY_KEYS = kept + tuple(k for k in keys if k not in kept)


def batch_keys_are_kept(keys: Iterable[str]) -> bool:
    return set(keys) <= set(getattr(converters, "_COMPLEMENTARY_KEYS", ()))


def _numeric(features: dict[str, Any]) -> bool:
    """Whether every column is a plain numeric array (no image, video, string or language column)."""
    return all(spec.get("dtype", "").startswith(_NUMERIC_DTYPES) for spec in features.values())


def reads_as_tensors(features: dict[str, Any]) -> bool:
    """The datasets ``load_point_cloud_datasets_as_tensors`` reads from Arrow: point-cloud datasets (ours)
    of numeric columns. Every other dataset is left to LeRobot's own reading."""
    return OBS_POINTCLOUD in features and _numeric(features)


def _feature_shape(feature: Any) -> tuple[int, ...]:
    """A row's shape under a numeric ``datasets`` feature: a scalar, a fixed-length list or an ArrayND."""
    if isinstance(feature, datasets.Value):
        return ()
    if hasattr(feature, "shape"):  # Array2D ... Array5D
        return tuple(feature.shape)
    length = getattr(feature, "length", -1)
    if length is None or length < 0:
        raise TypeError(f"feature {feature} has rows of different lengths")
    return (length, *_feature_shape(feature.feature))


def column_array(column: pa.ChunkedArray, shape: tuple[int, ...]) -> np.ndarray:
    """(rows, *shape) numpy array of a numeric Arrow column (scalars, fixed-length lists or datasets'
    ArrayND), from its values buffer: no Python objects per element."""
    arr = column.chunk(0) if column.num_chunks == 1 else column.combine_chunks()
    if isinstance(arr, pa.ExtensionArray):  # datasets' ArrayND: lists of lists
        arr = arr.storage
    while pa.types.is_list(arr.type) or pa.types.is_fixed_size_list(arr.type):
        arr = arr.flatten()
    return arr.to_numpy(zero_copy_only=False).reshape(len(column), *shape)


def _column_tensor(column: pa.ChunkedArray, shape: tuple[int, ...]) -> Tensor:
    """``column_array`` typed as LeRobot's reading types it (integers int64, floats float32, as
    ``torch.tensor`` makes them from Python numbers)."""
    values = column_array(column, shape)
    kind = values.dtype.kind
    dtype = np.int64 if kind in "iu" else np.float32 if kind == "f" else values.dtype
    return torch.from_numpy(values.astype(dtype, copy=True))


class ArrowTensorFormatter(datasets.formatting.Formatter):
    """Rows, columns and batches of a numeric dataset as tensors, straight from the Arrow buffers."""

    def __init__(self, features=None, token_per_repo_id=None, patches_in_workers=None, **kwargs):
        super().__init__(features=features, token_per_repo_id=token_per_repo_id)

    def _columns(self, pa_table: pa.Table) -> dict[str, Tensor]:
        return {
            name: _column_tensor(col, _feature_shape(self.features[name]))
            for name, col in zip(pa_table.column_names, pa_table.columns)
        }

    def format_row(self, pa_table: pa.Table) -> dict[str, Tensor]:
        return {name: value[0] for name, value in self._columns(pa_table).items()}

    def format_column(self, pa_table: pa.Table) -> Tensor:
        return next(iter(self._columns(pa_table).values()))

    def format_batch(self, pa_table: pa.Table) -> dict[str, Tensor]:
        return self._columns(pa_table)


datasets.formatting._register_formatter(ArrowTensorFormatter, TENSOR_FORMAT)


class _PatchesInWorkers:
    """Held in a reading dataset's format: a DataLoader worker started with ``spawn`` (lerobot-train's)
    unpickles the dataset in a fresh interpreter that never imported the plugin, and unpickling this
    applies the reading patch there before the dataset reads a frame."""

    def __reduce__(self):
        return (_patched_worker, ())


def _patched_worker() -> _PatchesInWorkers:
    load_point_cloud_datasets_as_tensors()
    return _PatchesInWorkers()


def load_point_cloud_datasets_as_tensors() -> None:
    """Wrap ``DatasetReader._load_hf_dataset`` so that a point-cloud dataset reads with the torch format,
    and ``_query_hf_dataset`` (the past and future frames of ``delta_timestamps``), which stacks the
    per-frame tensors the Python-list reading gives, so that it takes this format's stacked ones."""
    reader = getattr(dataset_reader, "DatasetReader", None)
    load = getattr(reader, "_load_hf_dataset", None)
    query = getattr(reader, "_query_hf_dataset", None)
    if load is None or query is None or getattr(load, "genh2r_patched", False):
        return

    def _load_hf_dataset(self) -> datasets.Dataset:
        hf_dataset = load(self)
        if reads_as_tensors(self._meta.features):
            hf_dataset.set_format(TENSOR_FORMAT, patches_in_workers=_PatchesInWorkers())
        return hf_dataset

    def _query_hf_dataset(self, query_indices: dict[str, list[int]]) -> dict:
        if self.hf_dataset.format.get("type") != TENSOR_FORMAT:
            return query(self, query_indices)
        to_relative = self._absolute_to_relative_idx
        return {
            key: self.hf_dataset[key][q_idx if to_relative is None else [to_relative[i] for i in q_idx]]
            for key, q_idx in query_indices.items()
            if key not in self._meta.video_keys
        }

    _load_hf_dataset.genh2r_patched = True
    reader._load_hf_dataset = _load_hf_dataset
    reader._query_hf_dataset = _query_hf_dataset


def point_cloud_datasets_read_as_tensors() -> bool:
    return getattr(getattr(dataset_reader.DatasetReader, "_load_hf_dataset", None), "genh2r_patched", False)


def installed_lerobot_version() -> str:
    return lerobot.__version__


def skip_image_embedding_without_images() -> None:
    """Make LeRobot's per-episode ``embed_images`` a no-op for datasets that have no image feature.

    LeRobot runs a row-by-row ``datasets.map`` over every saved episode to embed image bytes; without an
    image feature it changes nothing (``embed_table_storage`` returns the same arrays) but cost 0.2-0.3 s
    of a t0 landmark episode's ~3 s. Datasets with images (``--wrist-rgb``) still go through it. Idempotent.
    """
    embed = getattr(dataset_writer, "embed_images", None)
    if embed is None or getattr(embed, "genh2r_patched", False):
        return  # a LeRobot without this step, or already installed

    def embed_images(dataset):
        if any(require_storage_embed(f) for f in dataset.features.values()):
            return embed(dataset)
        return dataset

    embed_images.genh2r_patched = True
    dataset_writer.embed_images = embed_images


def running_pipeline_config(env_cfg: Any) -> Any | None:
    """The ``lerobot-eval`` / ``lerobot-train`` config that holds ``env_cfg`` (for its output_dir, seed
    and episode count): LeRobot passes only the env config to ``create_envs``, so look up the caller."""
    frame = inspect.currentframe()
    while frame is not None:
        cfg = frame.f_locals.get("cfg")
        if cfg is not None and getattr(cfg, "env", None) is env_cfg and hasattr(cfg, "output_dir"):
            return cfg
        frame = frame.f_back
    return None
