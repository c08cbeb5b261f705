"""Scenes are pure data: deterministic, well-formed, and split correctly."""

from __future__ import annotations

import hashlib
import subprocess
import sys

import numpy as np
import pytest

from genh2r_plugin.scenes import SPLITS, make_scene, t0_trajectory
from genh2r_plugin.scenes.objects.library import object_ids, object_split
from genh2r_plugin.scenes.trajectories import (
    ACTIVE_HIGH,
    ACTIVE_LOW,
    START_HIGH,
    START_LOW,
    T0_DURATION,
    object_pose_at,
)

PROBE = [("t0_train", 0), ("t0_train", 999_999), ("t0_test", 17), ("simple_test", 3), ("unseen_test", 5)]


def _digest(split: str, index: int) -> str:
    return hashlib.sha256(make_scene(split, index).to_json().encode()).hexdigest()


def test_make_scene_is_deterministic_across_processes():
    here = {f"{s}:{i}": _digest(s, i) for s, i in PROBE}
    assert all(_digest(s, i) == here[f"{s}:{i}"] for s, i in PROBE)
    code = (
        "import hashlib, json; from genh2r_plugin.scenes import make_scene; "
        f"print(json.dumps({{f'{{s}}:{{i}}': hashlib.sha256(make_scene(s, i).to_json().encode()).hexdigest() "
        f"for s, i in {PROBE!r}}}))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        check=True,
        env={"PYTHONHASHSEED": "123", "PATH": ""},
    )
    import json

    assert json.loads(out.stdout.strip().splitlines()[-1]) == here


def test_different_indices_give_different_scenes():
    assert len({_digest("t0_train", i) for i in range(8)}) == 8


def test_split_sizes_and_errors():
    assert SPLITS["t0_train"].size == 1_000_000 and SPLITS["t0_test"].size == 3_260
    with pytest.raises(ValueError, match="unknown split 'nope'.*allowed"):
        make_scene("nope", 0)
    with pytest.raises(ValueError, match="out of range.*0..3259"):
        make_scene("t0_test", 3260)
    with pytest.raises(ValueError, match="out of range"):
        make_scene("t0_test", -1)


def test_test_objects_never_appear_in_train():
    train, test, val, unseen = (set(object_ids(s).tolist()) for s in ("train", "test", "val", "unseen"))
    assert not (train & test) and not (train & val) and not (train & unseen) and not (test & val)
    # (a sample: a new scene costs its object's grasps and hand grasps, 1-10 s, once per machine)
    used_in_test = {make_scene("t0_test", i).object_id for i in range(0, 3260, 271)}
    assert used_in_test <= test
    assert all(object_split(make_scene("unseen_test", i).object_id) == "unseen" for i in range(5))
    assert len(train | test | val | unseen) >= 10_000


def test_t0_trajectory_follows_the_spec():
    for i in range(30):
        traj = t0_trajectory("t0_train", i)  # make_scene's trajectory, without solving the hand grasp
        seg0 = traj.segments[0]
        assert np.all(np.array(seg0.p0) >= START_LOW) and np.all(np.array(seg0.p0) <= START_HIGH)
        assert traj.duration == pytest.approx(T0_DURATION)
        for seg in traj.segments:
            assert 0.5 <= seg.omega <= 1.0
            assert np.linalg.norm(seg.rot_axis) == pytest.approx(1.0)
        for seg in traj.segments[:-1]:  # full segments end inside the activity region
            assert np.all(np.array(seg.p2) >= ACTIVE_LOW) and np.all(np.array(seg.p2) <= ACTIVE_HIGH)
        # constant speed in [0.1, 0.2] m/s along each curve
        for seg in traj.segments:
            ts = np.linspace(seg.t_start, seg.t_end, 40)
            p = np.array([object_pose_at(traj, t)[:3, 3] for t in ts])
            speed = np.linalg.norm(np.diff(p, axis=0), axis=1) / np.diff(ts)
            assert np.all(speed > 0.095) and np.all(speed < 0.205)
            assert speed.std() < 0.01
        # the object holds still after the trajectory ends
        np.testing.assert_allclose(object_pose_at(traj, 8.0), object_pose_at(traj, 12.0))


def test_angular_speed_matches_omega():
    traj = t0_trajectory("t0_train", 5)
    seg = traj.segments[0]
    t0, t1 = seg.t_start + 0.1, seg.t_start + 0.3
    r0, r1 = object_pose_at(traj, t0)[:3, :3], object_pose_at(traj, t1)[:3, :3]
    angle = np.arccos(np.clip((np.trace(r1 @ r0.T) - 1) / 2, -1, 1))
    assert angle == pytest.approx(seg.omega * 0.2, rel=1e-3)


def test_simple_scenes_reach_and_hold_with_the_hand_on_the_person_side():
    for i in range(10):
        s = make_scene("simple_test", i)
        assert 2.0 < s.trajectory.duration < 4.0
        pose = object_pose_at(s.trajectory, s.trajectory.duration)
        hand_offset = (pose @ s.hand.T_obj_hand)[:3, 3] - pose[:3, 3]
        assert hand_offset[1] > 0.5 * np.linalg.norm(hand_offset)  # +y: away from the robot
