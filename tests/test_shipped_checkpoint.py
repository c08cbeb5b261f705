"""The checkpoint the repository ships (``policies/genh2r/dagger_simple_cpu``): LeRobot's pretrained folder,
at most 15 MB, with a model card naming the recipe that made it, and ``lerobot-eval`` runs it."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from genh2r_plugin.constants import METRICS_FILE
from genh2r_plugin.reproduce.commands import lerobot_eval_args
from genh2r_plugin.reproduce.report import SHIPPED_CHECKPOINT

REPO = Path(__file__).resolve().parents[1]
MAX_BYTES = 15 * 2**20  # the project's limit for a shipped pretrained folder


def test_the_shipped_checkpoint_is_a_small_pretrained_folder_with_its_card():
    from genh2r_plugin.policies.genh2r.modeling_genh2r import GenH2RPolicy

    files = {f.name: f for f in SHIPPED_CHECKPOINT.iterdir()}
    assert {"config.json", "model.safetensors", "README.md", "policy_preprocessor.json"} <= set(files)
    assert sum(f.stat().st_size for f in files.values()) <= MAX_BYTES
    policy = GenH2RPolicy.from_pretrained(SHIPPED_CHECKPOINT)
    assert policy.config.type == "genh2r"
    card = files["README.md"].read_text()
    recipe = card.split("genh2r-dagger --recipe ", 1)[1].split()[0]
    assert (REPO / recipe).exists(), f"the card's recipe {recipe} is not in the repository"
    # a run-time layer the config turns on (not learnt) is named in the card, with how to turn it off
    from genh2r_plugin.policies.genh2r.configuration_genh2r import GenH2RConfig

    default = GenH2RConfig()
    run_time_layers = (
        "hand_shield_clearance",
        "hand_shield_roll",
        "centre_object_gain",
        "centre_hand_clearance",
        "near_object_step",
    )
    for name in run_time_layers:
        if getattr(policy.config, name) != getattr(default, name):
            assert f"--policy.{name}=0" in card, f"the card does not say how to turn {name} off"


@pytest.mark.slow
def test_lerobot_eval_runs_the_shipped_checkpoint(tmp_path):
    """What the README's main job and the model card run, on one scene."""
    out = tmp_path / "eval"
    bin_dir = Path(sys.executable).parent
    cmd = lerobot_eval_args(bin_dir, SHIPPED_CHECKPOINT, "cpu", "simple_test", 1, 1, 64, out)
    proc = subprocess.run(cmd, capture_output=True, text=True, env=os.environ | {"HF_HUB_OFFLINE": "1"})
    assert proc.returncode == 0, proc.stderr[-3000:]
    metrics = json.loads((out / METRICS_FILE).read_text())
    assert len(metrics["episodes"]) == 1 and metrics["env"]["split"] == "simple_test"
