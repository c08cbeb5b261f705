"""The endpoint forecaster: trained on t0 training trajectories, it finds where the motion changes."""

from __future__ import annotations

import numpy as np

from genh2r_plugin.demos.forecaster import forecast_endpoints, forecast_errors, load_forecaster
from genh2r_plugin.scenes import make_scene, t0_trajectory


def test_trajectory_only_sampling_matches_the_scene():
    for i in (0, 5, 3259):
        assert t0_trajectory("t0_test", i) == make_scene("t0_test", i).trajectory


def test_forecast_endpoints_follow_the_true_segment_ends_on_test_scenes():
    model = load_forecaster()  # trained once per machine, then cached
    assert load_forecaster() is model
    found, late, errors = 0, [], []
    for i in range(12):
        traj = t0_trajectory("t0_test", i)  # test trajectories: never seen in training
        ends = forecast_endpoints(traj, model)
        assert ends == tuple(sorted(ends)) and ends[-1] == traj.duration
        for true_end in traj.endpoint_times[:-1]:
            after = [e - true_end for e in ends if -0.2 <= e - true_end <= 0.6]
            found += bool(after)
            late += after[:1]
        e_t, _ = forecast_errors(traj, np.arange(0.5, traj.duration, 0.13), model)
        errors.append(np.median(e_t))
    n_true = sum(len(t0_trajectory("t0_test", i).endpoint_times) - 1 for i in range(12))
    assert found >= 0.9 * n_true  # nearly every change of motion is found, within 0.6 s
    assert np.median(late) < 0.4
    assert np.median(errors) < 0.02  # between changes, the 0.65 s forecast is within 2 cm
