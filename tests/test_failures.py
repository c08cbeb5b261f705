"""Why an expert episode failed, by phase: the trace's causes, and the expert table on a user's meshes."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

from genh2r_plugin.demos.failures import (
    FAILURE_CAUSES,
    NO_GRASP,
    WAITING_MOTION,
    ExpertTrace,
    TraceRecorder,
    failure_cause,
)

REPO = Path(__file__).parents[1]


@pytest.mark.parametrize(
    ("outcome", "trace", "cause"),
    [
        ("success", ExpertTrace("post_grasp", True, 0.2), None),
        ("timeout", ExpertTrace("reach", False, 0.0), NO_GRASP),
        ("hand_contact", ExpertTrace("reach", False, 0.3), NO_GRASP),  # never held a grasp: that first
        ("hand_contact", ExpertTrace("reach", True, 0.3), "hand contact while reaching"),
        ("hand_contact", ExpertTrace("insert", True, 0.1), "hand contact while inserting"),
        ("hand_contact", ExpertTrace("post_grasp", True, 0.1), "hand contact after the close"),
        ("drop", ExpertTrace("post_grasp", True, 0.1), "drop at the close"),
        ("drop", ExpertTrace("reach", True, 0.1), "drop before the close"),
        ("timeout", ExpertTrace("reach", True, WAITING_MOTION / 2), "timeout while waiting"),
        ("timeout", ExpertTrace("insert", True, 5 * WAITING_MOTION), "timeout while moving"),
        ("timeout", ExpertTrace("post_grasp", True, 0.0), "timeout after the close"),
    ],
)
def test_every_failure_has_one_cause_by_phase(outcome, trace, cause):
    assert failure_cause(outcome, trace) == cause
    assert failure_cause(outcome, trace.to_dict()) == cause  # as the generation state stores it
    assert cause is None or cause in FAILURE_CAUSES


def test_an_unknown_outcome_is_an_error_naming_the_allowed_ones():
    with pytest.raises(ValueError, match="allowed: success, hand_contact, drop, timeout"):
        failure_cause("exploded", ExpertTrace("reach", True, 0.0))


def test_the_recorder_measures_the_last_second_of_motion_only():
    class Planner:
        phase, grasp_in_object = "reach", None

    planner, recorder = Planner(), TraceRecorder()
    for k in range(40):  # 4 m of motion long ago, then standing still for more than a second
        planner.grasp_in_object = np.eye(4) if k == 3 else None
        recorder.observe(planner, [0.1 * min(k, 30), 0.0, 0.0])
    trace = recorder.trace(planner)
    assert trace.grasp_found and trace.phase == "reach" and trace.last_motion == 0.0


@pytest.mark.slow  # a planner episode and a dataset: about a minute
def test_the_expert_table_runs_on_a_users_meshes_and_tallies_failures_by_phase(tmp_path):
    meshes = tmp_path / "my_meshes"
    meshes.mkdir()
    trimesh.creation.box(extents=[0.06, 0.05, 0.12]).export(meshes / "a_box.obj")
    trimesh.creation.cylinder(radius=0.03, height=0.1).export(meshes / "b_can.stl")
    (meshes / "c_broken.obj").write_bytes(b"")
    root, out = tmp_path / "table", tmp_path / "table.md"
    cmd = [sys.executable, str(REPO / "scripts" / "expert_table.py"), "--object-source", str(meshes),
           "--planners", "landmark", "--t0", "0", "--simple", "2", "--unseen", "0",
           "--root", str(root), "--out", str(out)]  # fmt: skip
    subprocess.run(cmd, check=True, cwd=tmp_path, env={**os.environ, "HF_HUB_OFFLINE": "1"})
    text = out.read_text()
    assert f"Objects: the user's meshes in `{meshes}`" in text and "## When the experts fail" in text
    assert "| simple_test | landmark | 2 of 2 |" in text
    state = json.loads(
        (tmp_path / "table" / "simple_test_landmark.genh2r" / "generation_state.json").read_text()
    )
    assert state["config"]["object_source"] == str(meshes)
    assert state["object_source"]["meshes"] == 2
    assert state["object_source"]["skipped"] == [
        {"path": str(meshes / "c_broken.obj"), "reason": "empty file"}
    ]
    for attempt in state["attempts"].values():
        assert set(attempt["trace"]) == {"phase", "grasp_found", "last_motion"}
        failure_cause(attempt["outcome"], attempt["trace"])
    card = (root / "simple_test_landmark" / "README.md").read_text()
    assert f"--object-source {meshes}" in card and "c_broken.obj` (empty file)" in card
    record = json.loads(out.with_suffix(".json").read_text())
    (row,) = record["rows"]
    assert row["traced"] == 2 and sum(row["failure_causes"].values()) == 2 - round(row["success_rate"] / 50)


def test_failures_are_counted_per_cause_and_untraced_attempts_are_left_out():
    from genh2r_plugin.demos.failures import failure_counts

    attempts = [
        {"outcome": "success", "trace": ExpertTrace("post_grasp", True, 0.2).to_dict()},
        {"outcome": "timeout", "trace": ExpertTrace("reach", True, 0.0).to_dict()},
        {"outcome": "timeout"},  # recorded before the traces
    ]
    traced, causes = failure_counts(attempts)
    assert traced == 2 and list(causes) == list(FAILURE_CAUSES)
    assert causes["timeout while waiting"] == 1 and sum(causes.values()) == 1
