"""Shared fixtures: real ManiSkill environments (CPU physics), built once per test module."""

from __future__ import annotations

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import gymnasium as gym  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402

import genh2r_plugin  # noqa: E402,F401  (registers GenH2R-Handover-v0)

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def simple_env():
    env = gym.make("GenH2R-Handover-v0", split="simple_test", camera="raycast")
    yield env
    env.close()


@pytest.fixture(scope="module")
def t0_env():
    env = gym.make("GenH2R-Handover-v0", split="t0_test", camera="raycast")
    yield env
    env.close()
