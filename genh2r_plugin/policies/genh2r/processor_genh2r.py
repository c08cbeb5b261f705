"""Pre/post-processing of the GenH2R policy, built from LeRobot's default steps plus one of its own.

``GenH2RPointCloudProcessorStep`` turns the stored cloud (N, 4: xyz in mm + label, int from the dataset,
float from the env) into the network's layout (N, 5: xyz in metres + one-hot object/hand). Everything
else is LeRobot's: rename, batch, device, (identity) normalisation. The training batch also carries the
dataset's ``future_object_poses`` (the forecasting loss's target) and ``past_object_motion`` (the
tracker's motions, the flow's input at training): neither is an observation the env gives, so LeRobot's
batch converter is told to keep them (``lerobot_compat.keep_batch_keys``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from lerobot.configs import PipelineFeatureType, PolicyFeature
from lerobot.processor import (
    ObservationProcessorStep,
    PolicyAction,
    PolicyProcessorPipeline,
    ProcessorStepRegistry,
)
from lerobot.processor.factory import make_default_policy_processor_steps, make_policy_processor_pipelines

from ... import lerobot_compat
from ...constants import (
    EXPERT_GRASP,
    EXPERT_GRASP_NOW,
    EXPERT_GRASP_VALID,
    FUTURE_OBJECT_POSES,
    OBS_POINTCLOUD,
    PAST_OBJECT_MOTION,
)
from ...motion import network_pointcloud
from .configuration_genh2r import GenH2RConfig

# dataset columns that are not observations (the goal's only in --goal-labels datasets)
TRAINING_TARGETS = (
    FUTURE_OBJECT_POSES,
    PAST_OBJECT_MOTION,
    EXPERT_GRASP,
    EXPERT_GRASP_NOW,
    EXPERT_GRASP_VALID,
)


@ProcessorStepRegistry.register(name="genh2r_pointcloud_processor")
@dataclass
class GenH2RPointCloudProcessorStep(ObservationProcessorStep):
    """(..., N, 4) mm + label -> (..., N, 5) float32 metres + one-hot (object, hand); (N, 4) gets a batch."""

    key: str = OBS_POINTCLOUD

    def observation(self, observation: dict[str, Any]) -> dict[str, Any]:
        pc = observation.get(self.key)
        if pc is None or pc.shape[-1] == 5:
            return observation
        if pc.shape[-1] != 4:
            raise ValueError(
                f"{self.key} must have 4 channels (x, y, z in mm, label); got shape {tuple(pc.shape)}"
            )
        pc = torch.as_tensor(pc)
        if pc.ndim == 2:  # one unbatched frame: LeRobot's batch step only batches vectors and images
            pc = pc[None]
        observation[self.key] = network_pointcloud(pc)
        return observation

    def get_config(self) -> dict[str, Any]:
        return {"key": self.key}

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        obs = features.get(PipelineFeatureType.OBSERVATION, {})
        if self.key in obs:
            ft = obs[self.key]
            obs[self.key] = PolicyFeature(type=ft.type, shape=(*ft.shape[:-1], 5))
        return features


def network_batch(pointcloud, state) -> dict[str, torch.Tensor]:
    """A frame's raw arrays (``observation.policy_observation``'s or a dataset row's: the int16 cloud and
    the state) as ``GenH2RPolicy.select_action`` takes them, for scripts that drive the policy without
    LeRobot's pipeline; a stack of T frames gives clouds (T, N, 5) and states (1, T, D)."""
    step = GenH2RPointCloudProcessorStep()
    cloud = step.observation({step.key: torch.as_tensor(pointcloud)})[step.key]
    return {OBS_POINTCLOUD: cloud, "observation.state": torch.as_tensor(state)[None]}


def training_targets_are_kept() -> bool:
    """Whether LeRobot's batch converter keeps the training targets (``lerobot_compat.keep_batch_keys``)."""
    return lerobot_compat.batch_keys_are_kept(TRAINING_TARGETS)


# LeRobot's plugin discovery imports this before any dataset or pipeline is built: every preprocessor,
# ours from scratch and the one rebuilt from a checkpoint for --resume / --policy.path, keeps the targets,
# and our point-cloud datasets read straight from Arrow.
lerobot_compat.keep_batch_keys(TRAINING_TARGETS)
lerobot_compat.load_point_cloud_datasets_as_tensors()


def make_genh2r_pre_post_processors(
    config: GenH2RConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    s = make_default_policy_processor_steps(config, dataset_stats)
    pre, post = make_policy_processor_pipelines(
        input_steps=[
            s.rename_observations,
            s.add_batch_dim,
            s.to_device,
            GenH2RPointCloudProcessorStep(),
            s.normalize,
        ],
        output_steps=[s.unnormalize, s.to_cpu],
    )
    return pre, post
