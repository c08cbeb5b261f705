"""HandoverSim metrics and the outcome rules on their own."""

from __future__ import annotations

import numpy as np
import pytest

from genh2r_plugin.sim.metrics import (
    EpisodeResult,
    compute_metrics,
    failure_phases,
    metrics_of_records,
    success_curve,
)
from genh2r_plugin.sim.rules import GOAL_CENTER, HandoverRules, Outcome, Reading


def test_spec_example():
    # SPEC section 2: 4 scenes, successes at 2.6 s and 6.5 s, one hand contact, one timeout.
    results = [
        EpisodeResult("success", 2.6),
        EpisodeResult("success", 6.5),
        EpisodeResult("hand_contact", 1.0),
        EpisodeResult("timeout", 13.0),
    ]
    m = compute_metrics(results)
    assert m.success_rate == pytest.approx(50.0)
    assert m.mean_success_time == pytest.approx(4.55)
    assert m.average_success == pytest.approx(32.5)
    assert m.hand_contact_rate == pytest.approx(25.0) and m.timeout_rate == pytest.approx(25.0)
    assert m.drop_rate == 0.0
    assert "50.00 (2/4)" in m.summary()


def test_metrics_of_records_pools_two_parts_as_one_evaluation():
    """Two halves of a split, as two metrics files list their episodes, pool to the whole's metrics."""
    first = [{"outcome": "success", "time": 2.6, "close_time": 2.0, "release_time": None}]
    second = [{"outcome": "hand_contact", "time": 1.0}, {"outcome": "success", "time": 6.5}]
    pooled = metrics_of_records(first + second)
    whole = compute_metrics(
        [EpisodeResult("success", 2.6), EpisodeResult("hand_contact", 1.0), EpisodeResult("success", 6.5)]
    )
    assert pooled.to_dict() == whole.to_dict()
    assert pooled.counts == {"success": 2, "hand_contact": 1, "drop": 0, "timeout": 0}


def test_success_curve_integrates_to_as():
    rng = np.random.default_rng(0)
    results = [
        EpisodeResult("success" if rng.random() < 0.6 else "drop", float(rng.uniform(1, 13)))
        for _ in range(50)
    ]
    ts, curve = success_curve(results, num=20001)
    assert np.all(np.diff(curve) >= 0)
    assert np.trapezoid(curve, ts) * 100 == pytest.approx(compute_metrics(results).average_success, abs=0.05)


def test_metrics_reject_bad_input():
    with pytest.raises(ValueError, match="at least one"):
        compute_metrics([])
    with pytest.raises(ValueError, match="unknown outcome 'win'"):
        compute_metrics([EpisodeResult("win", 1.0)])


def _reading(t, **kw):
    base = dict(
        robot_hand_force=0.0,
        left_finger_contact=False,
        right_finger_contact=False,
        object_table_contact=False,
        object_z=1.2,
        ee_position=np.array([0.6, 0.2, 1.2]),
    )
    base.update(kw)
    return Reading(t=t, **base)


def test_release_needs_0_1_s_of_pad_contact_then_success_needs_0_1_s_in_goal():
    rules = HandoverRules(table_height=0.92)
    assert not rules.update(_reading(1.00, left_finger_contact=True))
    assert not rules.update(_reading(1.05, left_finger_contact=True))
    assert rules.update(_reading(1.10, left_finger_contact=True))  # released now
    assert rules.released and rules.release_time == pytest.approx(1.10)
    held = dict(left_finger_contact=True, right_finger_contact=True, ee_position=GOAL_CENTER)
    rules.update(_reading(2.00, **held))
    rules.update(_reading(2.05, **held))
    assert rules.outcome == Outcome.RUNNING
    rules.update(_reading(2.10, **held))
    assert rules.outcome == Outcome.SUCCESS and rules.outcome_time == pytest.approx(2.10)


def test_interrupted_pad_contact_restarts_the_release_clock():
    rules = HandoverRules(table_height=0.92)
    rules.update(_reading(1.00, right_finger_contact=True))
    rules.update(_reading(1.05))
    rules.update(_reading(1.10, right_finger_contact=True))
    assert not rules.released


def test_hand_contact_drop_and_timeout():
    r = HandoverRules(table_height=0.92)
    r.update(_reading(0.5, robot_hand_force=1e-3))
    assert r.outcome == Outcome.HAND_CONTACT
    r = HandoverRules(table_height=0.92, released=True)
    r.update(_reading(3.0, left_finger_contact=True, object_table_contact=True))
    assert r.outcome == Outcome.DROP
    r = HandoverRules(table_height=0.92, released=True)
    r.update(_reading(3.0, left_finger_contact=True, right_finger_contact=True, object_z=0.5))
    assert r.outcome == Outcome.RUNNING  # held by both fingers: not a drop
    r = HandoverRules(table_height=0.92)
    r.update(_reading(13.0))
    assert r.outcome == Outcome.TIMEOUT
    # before release, the object cannot drop (the person holds it)
    r = HandoverRules(table_height=0.92)
    r.update(_reading(3.0, object_z=0.5))
    assert r.outcome == Outcome.RUNNING


def test_failure_phases_split_each_failure_at_the_first_close():
    nan = float("nan")
    results = [
        EpisodeResult("hand_contact", 2.0, close_time=nan),  # never closed: the approach
        EpisodeResult("hand_contact", 2.0, close_time=3.0),  # before the close
        EpisodeResult("hand_contact", 4.0, close_time=3.0),  # while closing or retreating
        EpisodeResult("drop", 5.0, close_time=4.0, release_time=3.5),  # knocked loose on the way in
        EpisodeResult("drop", 5.0, close_time=nan, release_time=3.5),
        EpisodeResult("drop", 6.0, close_time=4.0, release_time=4.2),  # closed, then lost it
        EpisodeResult("timeout", 13.0),
        EpisodeResult("timeout", 13.0, close_time=8.0),  # closed on nothing
        EpisodeResult("success", 7.0, close_time=4.0, release_time=4.2),
    ]
    # as genh2r_metrics.json stores an episode: a time that never came is null, older records lack it
    record = {"outcome": "drop", "time": 5.0, "close_time": None, "release_time": 3.5}
    assert failure_phases([EpisodeResult.from_record(record)])["drop"]["released_before_close"] == 1
    assert np.isnan(EpisodeResult.from_record({"outcome": "timeout", "time": 13.0}).close_time)
    assert failure_phases(results) == {
        "hand_contact": {"before_close": 2, "after_close": 1},
        "drop": {"released_before_close": 2, "released_after_close": 1},
        "timeout": {"never_closed": 1, "closed": 1},
    }
