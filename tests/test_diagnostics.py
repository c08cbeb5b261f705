"""genh2r-diagnose: the probes run on a real replan dataset (and, in the slow tier, real rollouts), with
one dataset reader and the policy's public hooks."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from genh2r_plugin.constants import OBS_POINTCLOUD
from genh2r_plugin.diagnostics.cli import main
from genh2r_plugin.diagnostics.dataset import first_close, gripper_open, read_frames


@pytest.fixture(scope="module")
def replan_dataset(tmp_path_factory):
    """Three landmark episodes of simple_train (DART on half, failures kept), state-based labels."""
    from genh2r_plugin.demos.generate import GenerateConfig, generate

    root = tmp_path_factory.mktemp("diagnose") / "ds"
    cfg = GenerateConfig(
        "simple_train",
        "landmark",
        3,
        root,
        "local/diagnose",
        labels="replan",
        dart_fraction=0.5,
        keep_failures=True,
    )
    generate(cfg)
    return root


def test_the_reader_gives_every_frame_numbered_across_datasets(replan_dataset):
    one = read_frames(replan_dataset, ["action", OBS_POINTCLOUD, "episode_index"])
    assert one[OBS_POINTCLOUD].shape[1:] == (1024, 4) and one[OBS_POINTCLOUD].dtype == np.int16
    assert one["action"].shape[1:] == (7,) and len(np.unique(one["episode"])) == 3
    two = read_frames([replan_dataset, replan_dataset], ["action"])
    assert len(two["action"]) == 2 * len(one["action"]) and two["episode"].max() == 5
    with pytest.raises(KeyError, match="no column"):
        read_frames(replan_dataset, ["observation.images.wrist"])
    closes = [first_close(one["action"][one["episode"] == e]) for e in range(3)]
    assert all(
        c is None or not gripper_open(one["action"][one["episode"] == e])[c] for e, c in enumerate(closes)
    )


def test_labels_and_predictability_probes(replan_dataset, tmp_path):
    main(["labels", str(replan_dataset), "--out", str(tmp_path / "labels.json")])
    labels = json.loads((tmp_path / "labels.json").read_text())
    assert {r["subset"] for r in labels["label_noise"]} >= {"all"}
    assert all(np.isfinite(r["mean_action_error"]) for r in labels["label_noise"])
    steps = labels["step_lengths"]  # a replan dataset stores what was executed beside each label
    assert steps["frames"] > 0 and steps["executed"] > 0 and 0 < steps["moved_per_command"] < 2
    main(
        [
            "predictability",
            str(replan_dataset),
            "--fractions",
            "1",
            "--steps",
            "20",
            "--out",
            str(tmp_path / "p.json"),
        ]
    )
    (row,) = json.loads((tmp_path / "p.json").read_text())["rows"]
    assert row["train_episodes"] >= 1 and np.isfinite(row["mlp_val"]) and row["mean_val"] > 0


def test_the_fit_probe_scores_each_rate_and_repeats_itself(replan_dataset, tmp_path):
    args = [
        "fit",
        str(replan_dataset),
        "--episodes",
        "2",
        "--steps",
        "2",
        "--every",
        "1",
        "--batch-size",
        "4",
    ]
    runs = []
    for k in range(2):
        main([*args, "--lr", "1e-3", "1e-4", "--out", str(tmp_path / f"fit{k}.json")])
        runs.append(json.loads((tmp_path / f"fit{k}.json").read_text()))
    result = runs[0]
    assert set(result["curves"]) == {"0.001", "0.0001"} and result["mean_action_error"] > 0
    assert [p["step"] for p in result["curves"]["0.001"]] == [1, 2]
    assert all(np.isfinite(p["fit"]) and p["fit"] > 0 for c in result["curves"].values() for p in c)

    def fits(r):
        return {lr: [p["fit"] for p in c] for lr, c in r["curves"].items()}

    assert fits(runs[0]) == fits(runs[1])  # the seed fixes the weights and the batches
    assert fits(runs[0])["0.001"] != fits(runs[0])["0.0001"]
    with pytest.raises(SystemExit, match="must be >= 1"):
        main(["fit", str(replan_dataset), "--episodes", "0"])


def test_the_fit_probe_takes_one_kind_of_episode_and_config_overrides(replan_dataset, tmp_path):
    from genh2r_plugin.diagnostics.dataset import episode_metadata
    from genh2r_plugin.diagnostics.fit import chosen_episodes, policy_overrides

    dart = [bool(m["dart"]) for m in episode_metadata(replan_dataset)]
    kind = "dart" if sum(dart) >= 1 else "clean"
    assert all(dart[e] == (kind == "dart") for e in chosen_episodes(replan_dataset, 1, kind))
    assert policy_overrides(["sa1=[16,0.02,32,[8,8,16]]", "prediction_weight=0"]) == {
        "sa1": (16, 0.02, 32, (8, 8, 16)),
        "prediction_weight": 0,
    }
    args = ["fit", str(replan_dataset), "--episodes", "1", "--kind", kind, "--steps", "1"]
    args += ["--batch-size", "4", "--lr", "1e-4"]
    out, plain = tmp_path / "fit.json", tmp_path / "plain.json"
    main([*args, "--set", "sa1=[16,0.02,32,[8,8,16]]", "--out", str(out)])
    main([*args, "--out", str(plain)])
    result = json.loads(out.read_text())
    assert result["kind"] == kind and result["overrides"] == ["sa1=[16,0.02,32,[8,8,16]]"]
    assert np.isfinite(result["curves"]["0.0001"][-1]["fit"])
    # the override reaches the network that is trained: another SA1, another fit from the same seed
    plain_fit = json.loads(plain.read_text())["curves"]["0.0001"][-1]["fit"]
    assert result["curves"]["0.0001"][-1]["fit"] != plain_fit
    with pytest.raises(SystemExit, match="only .* episodes of kind"):
        main(["fit", str(replan_dataset), "--episodes", "4", "--kind", kind])
    with pytest.raises(SystemExit, match="FIELD a genh2r config field"):
        main(["fit", str(replan_dataset), "--set", "no_such_field=1"])
    with pytest.raises(SystemExit, match="not JSON"):
        main(["fit", str(replan_dataset), "--set", "sa1=(1,2)"])


def test_grasp_switches_count_changes_of_target_between_consecutive_reach_steps():
    from genh2r_plugin.diagnostics.memoryless import GraspSwitches, switch_summary
    from genh2r_plugin.geometry import axis_angle_to_matrix, make_pose

    a = make_pose(translation=[0.0, 0.0, 0.0])
    b = make_pose(axis_angle_to_matrix(np.array([0.0, 0.0, np.pi / 2])), [0.0, 0.01, 0.0])
    switches = GraspSwitches(standoff=0.1)
    for phase, grasp in [("reach", a), ("reach", a), ("reach", b), ("insert", b), ("reach", a), ("reach", a)]:
        switches.see(phase, grasp)
    record = switches.summary()  # a -> a, a -> b, (insert breaks the run), a -> a: one switch in 3 pairs
    assert (record["reach_steps"], record["consecutive_pairs"], record["switches"]) == (5, 3, 1)
    assert record["turns_deg"] == [pytest.approx(90.0)]  # a turn about the approach axis: the stand-off
    assert record["standoff_jumps_m"] == [pytest.approx(0.01)]  # stays on it, so only the shift shows
    summary = switch_summary([{"grasp_switches": record}])
    assert summary["switch_share"] == pytest.approx(1 / 3)
    assert summary["median_turn_deg"] == pytest.approx(90.0)
    assert summary["mean_label_step_change_mm"] == 0.0  # no actions seen: nothing to compare


def test_grasp_switches_measure_how_far_consecutive_reach_labels_differ():
    from genh2r_plugin.diagnostics.memoryless import GraspSwitches, switch_summary

    grasp, switches = np.eye(4), GraspSwitches(standoff=0.1)
    turn = np.radians(10.0)
    actions = [[0.03, 0, 0, 0, 0, 0, 1], [0.03, 0.004, 0, 0, 0, turn, 1], [0, 0, 0, 0, 0, 0, 1]]
    for phase, action in zip(("reach", "reach", "insert"), actions):
        switches.see(phase, grasp, np.array(action))
    record = switches.summary()  # one reach pair: 4 mm and 10 deg apart; the insert is not compared
    assert record["label_step_changes_mm"] == [pytest.approx(4.0)]
    assert record["label_turn_changes_deg"] == [pytest.approx(10.0)]
    summary = switch_summary([{"grasp_switches": record}])
    assert summary["mean_label_step_change_mm"] == pytest.approx(4.0)
    assert summary["mean_label_turn_change_deg"] == pytest.approx(10.0)
    # each reach label's own turn: 0 and 10 degrees (the insert is not a reach step)
    assert record["label_turns_deg"] == [pytest.approx(0.0), pytest.approx(10.0)]
    assert summary["mean_label_turn_deg"] == pytest.approx(5.0)
    assert summary["mean_first_label_turn_deg"] == pytest.approx(5.0)
    assert summary["mean_episode_turn_deg"] == pytest.approx(10.0)


def test_grasp_switches_ask_why_at_each_switch_and_count_the_causes():
    from genh2r_plugin.demos.planners import SWITCH_CAUSES
    from genh2r_plugin.diagnostics.memoryless import GraspSwitches, switch_summary
    from genh2r_plugin.geometry import make_pose

    a, b = np.eye(4), make_pose(translation=[0.0, 0.02, 0.0])
    asked, switches = [], GraspSwitches(standoff=0.1)

    def why(previous, stage, now_stage):
        asked.append((previous.copy(), stage, now_stage))
        return "off_side"

    for grasp, stage in [(a, "ahead"), (a, "ahead"), (b, "now"), (b, "now")]:
        switches.see("reach", grasp, None, stage, why)
    record = switches.summary()  # one switch (a -> b): asked once, about a and the stage that found it
    assert record["switch_causes"] == ["off_side"] and len(asked) == 1
    np.testing.assert_array_equal(asked[0][0], a)
    assert asked[0][1:] == ("ahead", "now")
    counts = switch_summary([{"grasp_switches": record}])["switch_causes"]
    assert counts == {c: int(c == "off_side") for c in SWITCH_CAUSES}


def test_the_memoryless_probe_counts_its_failures_by_the_phase_they_ended_in():
    from genh2r_plugin.diagnostics.memoryless import failures_by_phase
    from genh2r_plugin.post_grasp import PostGrasp

    episodes = [
        {"outcome": "success", "final_phase": "post_grasp", "post_grasp_stage": "carry"},
        {"outcome": "hand_contact", "final_phase": "insert"},
        {"outcome": "hand_contact", "final_phase": "insert"},
        {"outcome": "hand_contact", "final_phase": "reach"},
        {"outcome": "drop", "final_phase": "post_grasp", "post_grasp_stage": "retreat"},
        {"outcome": "timeout"},  # a record made before final_phase existed
    ]
    assert failures_by_phase(episodes) == {
        "drop/post_grasp:retreat": 1,
        "hand_contact/insert": 2,
        "hand_contact/reach": 1,
        "timeout/?": 1,
    }
    script = PostGrasp(close_steps=4, retreat_steps=3)
    assert [script.stage(k) for k in (0, 3, 4, 6, 7, 40)] == [
        "close",
        "close",
        "retreat",
        "retreat",
        "carry",
        "carry",
    ]


def test_the_memoryless_probe_refuses_a_negative_guard_clearance():
    with pytest.raises(SystemExit, match=r"--step-clearance must be >= 0 metres .* got -0\.01"):
        main(["memoryless", "--scenes", "0", "1", "--step-clearance", "-0.01"])


def test_the_memoryless_probes_grasp_rule_is_the_named_choice_with_each_given_flag_replaced():
    import argparse

    from genh2r_plugin.demos.planners import GRASP_CHOICES
    from genh2r_plugin.diagnostics import memoryless

    ap = argparse.ArgumentParser()
    memoryless.add_arguments(ap)
    assert memoryless.grasp_rule(ap.parse_args([])) == GRASP_CHOICES["steady"]  # the experts' (version 7)
    nearest = memoryless.grasp_rule(ap.parse_args(["--grasp-choice", "nearest", "--side-weight", "0.3"]))
    assert nearest == {**GRASP_CHOICES["nearest"], "side_weight": 0.3}
    # the carry guard: on as in the experts (since version 8), off by its flag; the experts' hand check
    assert memoryless.planner_config(ap.parse_args([])).carry_guard
    assert not memoryless.planner_config(ap.parse_args(["--no-carry-guard"])).carry_guard
    assert memoryless.planner_config(ap.parse_args([])).hand_check == "prefer"
    assert memoryless.planner_config(ap.parse_args(["--hand-margin", "0.012"])).hand_margin == 0.012
    # the wide fallbacks: on as in the experts (since version 9), version 8's by their flag
    assert memoryless.planner_config(ap.parse_args([])).wide_fallbacks
    assert not memoryless.planner_config(ap.parse_args(["--no-wide-fallbacks"])).wide_fallbacks


def test_the_label_twin_holds_the_plan_labels(replan_dataset, tmp_path):
    twin = tmp_path / "twin"
    main(["label-twin", str(replan_dataset), str(twin)])
    ours = read_frames(twin, ["action", "executed_action", "episode_index"])
    replan = read_frames(replan_dataset, ["action"])
    meta = json.loads((replan_dataset / "meta" / "genh2r_episodes.json").read_text())
    clean = {r["episode_index"] for r in meta if not r.get("dart", False)}
    rows = np.isin(ours["episode_index"], list(clean))
    np.testing.assert_array_equal(ours["action"][rows], ours["executed_action"][rows])  # no DART: as executed
    assert not np.array_equal(ours["action"], replan["action"])  # the state-based labels are gone
    with pytest.raises(SystemExit, match="exists"):
        main(["label-twin", str(replan_dataset), str(twin)])
    with pytest.raises(SystemExit, match="not a --labels replan"):
        from genh2r_plugin.demos.generate import sidecar

        state = sidecar(twin) / "generation_state.json"
        recorded = json.loads(state.read_text())
        recorded["config"]["labels"] = "plan"
        state.write_text(json.dumps(recorded))
        main(["label-twin", str(twin), str(tmp_path / "twin2")])


def test_an_expert_driven_policy_acts_through_the_policys_own_select_action():
    """grasp-rule's hook: ``network_action`` replaced, the rest (grasp rule, post-grasp) is the policy's."""
    from genh2r_plugin.diagnostics.grasp_rule import ExpertDrivenPolicy
    from genh2r_plugin.policies.genh2r.configuration_genh2r import handover_config

    policy = ExpertDrivenPolicy(handover_config(num_points=64)).eval()
    policy.motion = torch.tensor([[0.01, -0.02, 0.03, 0.0, 0.1, 0.0]])
    pc = torch.zeros(1, 64, 5)
    pc[..., 2] = 0.5  # object points far ahead of the gripper: the rule does not fire
    pc[..., 3] = 1
    state = torch.zeros(1, 16)
    state[:, 12] = 1
    action = policy.select_action({OBS_POINTCLOUD: pc, "observation.state": state})
    torch.testing.assert_close(action[0, :6], policy.motion[0])
    assert action[0, 6] == 1 and not policy.grasp_started(0)


def test_error_map_bins_each_frame_by_the_nearest_object_and_hand_point(replan_dataset, tmp_path):
    """The bins partition the frames, their weighted errors give the whole, and a frame's bin is the
    distance from the TCP to its nearest point of that label (object 7 cm away, hand unseen), or its
    place among its episode's frames."""
    from genh2r_plugin.diagnostics.error_map import bin_names, step_bin_names
    from genh2r_plugin.diagnostics.rollout import expert_episodes, open_loop
    from genh2r_plugin.policies.genh2r.configuration_genh2r import handover_config
    from genh2r_plugin.policies.genh2r.modeling_genh2r import (
        HAND_CHANNEL,
        OBJECT_CHANNEL,
        GenH2RPolicy,
        nearest_point_distance,
    )

    cloud = torch.zeros(1, 3, 5)
    cloud[0, :, :3] = torch.tensor([[0.0, 0.0, 0.07], [0.0, 0.0, 0.3], [0.02, 0.0, 0.0]])
    cloud[0, :2, OBJECT_CHANNEL] = 1  # the third point is neither object nor hand: not counted
    assert float(nearest_point_distance(cloud, OBJECT_CHANNEL)[0]) == pytest.approx(0.07)
    assert float(nearest_point_distance(cloud, HAND_CHANNEL)[0]) == float("inf")

    torch.manual_seed(0)
    policy = GenH2RPolicy(handover_config())
    policy.save_pretrained(tmp_path / "ckpt")
    main(["error-map", str(tmp_path / "ckpt"), str(replan_dataset), "--out", str(tmp_path / "e.json")])
    result = json.loads((tmp_path / "e.json").read_text())
    names = {"by_object_distance": bin_names(), "by_hand_distance": bin_names(), "by_step": step_bin_names()}
    assert [r["frames"] for r in result["by_step"]][0] == result["episodes"]  # each episode's first frame
    for key, expected in names.items():
        rows = result[key]
        assert [r["bin"] for r in rows] == expected
        assert sum(r["frames"] for r in rows) == result["frames"] > 0
        assert sum(r["share"] for r in rows) == pytest.approx(1.0)
        whole = sum(r["policy_mm"] * r["frames"] for r in rows if r["frames"]) / result["frames"]
        assert whole == pytest.approx(result["overall"]["policy_mm"], rel=1e-5)
    episodes = expert_episodes(replan_dataset, result["episodes"])
    per_episode = [open_loop(policy.eval(), e) for e in episodes]
    frames = sum(o["frames"] for o in per_episode)
    mean_mm = 1000 * sum(o["action_error"] * o["frames"] for o in per_episode) / frames
    assert frames == result["frames"] and mean_mm == pytest.approx(result["overall"]["policy_mm"], rel=1e-4)
    # the picture of its parts reads the map; a map without them is refused with the reason
    script = Path(__file__).parents[1] / "scripts" / "error_parts.py"
    picture = tmp_path / "parts.png"
    subprocess.run(
        [sys.executable, str(script), "--map", f"a={tmp_path / 'e.json'}", "--out", str(picture)], check=True
    )
    assert picture.stat().st_size > 0
    by_step = tmp_path / "steps.png"
    args = ["--map", f"a={tmp_path / 'e.json'}", "--by", "step", "--out", str(by_step)]
    subprocess.run([sys.executable, str(script), *args], check=True)
    assert by_step.stat().st_size > 0
    old = json.loads((tmp_path / "e.json").read_text())
    for row in old["by_object_distance"]:
        del row["with_label_translation_mm"]
    (tmp_path / "old.json").write_text(json.dumps(old))
    refused = subprocess.run(
        [sys.executable, str(script), "--map", f"a={tmp_path / 'old.json'}"], capture_output=True, text=True
    )
    assert refused.returncode != 0 and "no part errors" in refused.stderr


def test_the_error_maps_parts_say_which_part_of_the_action_is_wrong():
    """With the label's translation put in, an action wrong only in translation scores 0; with the label's
    rotation put in, it keeps its whole error; the rotation columns are the actions' angles."""
    from genh2r_plugin.diagnostics.error_map import part_errors
    from genh2r_plugin.policies.genh2r.modeling_genh2r import GRIPPER_POINTS

    points = torch.tensor(GRIPPER_POINTS)
    expert = torch.tensor([[0.02, 0.0, 0.01, 0.0, 0.0, float(np.deg2rad(10.0))]])
    off_in_translation = expert + torch.tensor([[0.0, 0.01, 0.0, 0.0, 0.0, 0.0]])
    parts = part_errors(off_in_translation, expert, points)
    assert parts["with_label_translation_mm"][0] == pytest.approx(0.0, abs=1e-4)
    assert parts["with_label_rotation_mm"][0] == pytest.approx(10.0, rel=1e-4)  # 1 cm along y, L1
    assert parts["policy_rotation_deg"][0] == pytest.approx(10.0, rel=1e-4)
    still = torch.zeros(1, 6)
    parts = part_errors(still, expert, points)
    assert parts["policy_rotation_deg"][0] == pytest.approx(0.0, abs=1e-3)
    assert parts["label_rotation_deg"][0] == pytest.approx(10.0, rel=1e-4)
    assert parts["with_label_rotation_mm"][0] == pytest.approx(30.0, rel=1e-4)  # the label's 2 + 1 cm, L1


def test_near_centre_count_is_how_many_sa1_centres_lie_near_the_tcp():
    """The error map's "near SA1" column: the checkpoint's own SA1 sampling, counted within its
    sa1_near_radius of the TCP; the near field's 16 centres show there."""
    from genh2r_plugin.diagnostics.error_map import near_centre_count
    from genh2r_plugin.policies.genh2r.configuration_genh2r import handover_config
    from genh2r_plugin.policies.genh2r.modeling_genh2r import OBJECT_CHANNEL, GenH2RPolicy

    g = torch.Generator().manual_seed(0)
    direction = torch.nn.functional.normalize(torch.randn(3, 1024, 3, generator=g), dim=-1)
    near_point = torch.arange(1024)[None, :, None] < 200  # 200 points within 8 cm, the rest 15-40 cm away
    u = torch.rand(3, 1024, 1, generator=g)
    cloud = torch.zeros(3, 1024, 5)
    cloud[..., :3] = direction * torch.where(near_point, 0.08 * u, 0.15 + 0.25 * u)
    cloud[..., OBJECT_CHANNEL] = 1
    plain = near_centre_count(GenH2RPolicy(handover_config()), cloud)
    near = near_centre_count(GenH2RPolicy(handover_config(sa1_near_centres=16)), cloud)
    inside = cloud[..., :3].norm(dim=-1) <= 0.1
    assert (plain < 16).all() and (near >= 16).all() and (near <= 32).all()
    assert (plain <= inside.sum(-1)).all()


@pytest.mark.slow
def test_rollout_grasp_rule_and_memoryless_probes(replan_dataset, tmp_path):
    """The closed-loop probes on real episodes: an untrained checkpoint against its expert, the grasp rule
    on the expert's approach, the memoryless expert."""
    from genh2r_plugin.policies.genh2r.configuration_genh2r import handover_config
    from genh2r_plugin.policies.genh2r.modeling_genh2r import GenH2RPolicy

    GenH2RPolicy(handover_config()).save_pretrained(tmp_path / "ckpt")
    main(
        [
            "rollout",
            str(tmp_path / "ckpt"),
            str(replan_dataset),
            "--episodes",
            "1",
            "--out",
            str(tmp_path / "r.json"),
        ]
    )
    (rollout,) = json.loads((tmp_path / "r.json").read_text())["rollouts"]
    assert np.isfinite(rollout["open_loop"]["action_error"]) and rollout["closed_loop"]["tcp_gap"]
    assert (tmp_path / "r_tcp_gap.png").exists()
    rule = ["--start", "2", "--grasp-min-points", "40"]
    main(["grasp-rule", "--split", "simple_train", "--scenes", "1", *rule, "--out", str(tmp_path / "g.json")])
    grasp = json.loads((tmp_path / "g.json").read_text())
    assert set(grasp["summary"]) == {"expert alone", "expert + policy's grasp rule"}
    assert grasp["closing_region"]["min_points"] == 40
    assert [e["scene_index"] for e in grasp["episodes"]["expert alone"]] == [2]
    main(["memoryless", "--split", "simple_train", "--scenes", "0", "1", "--out", str(tmp_path / "m.json")])
    memoryless = json.loads((tmp_path / "m.json").read_text())
    assert memoryless["metrics"]["num_episodes"] == 1
    switches = memoryless["grasp_switches"]
    assert 0 <= switches["switches"] <= switches["reach_steps"] and 0 <= switches["switch_share"] <= 1


def test_the_rounds_probe_gives_each_rounds_outcomes_and_how_the_driver_moved(replan_dataset, tmp_path):
    """An expert dataset is one round, 0; its DART episodes executed a noisy action in their first steps,
    the others their labels, so the share of executed labels is that of the frames without noise."""
    main(["rounds", str(replan_dataset), "--out", str(tmp_path / "rounds.json")])
    (row,) = json.loads((tmp_path / "rounds.json").read_text())["rounds"]
    frames = read_frames(replan_dataset, ["action", "executed_action"])
    meta = json.loads((replan_dataset / "meta" / "genh2r_episodes.json").read_text())
    assert row["round"] == 0 and row["episodes"] == 3 and sum(row["outcomes"].values()) == 3
    assert row["frames_per_episode"] == len(frames["action"]) / 3
    moving = gripper_open(frames["action"]) & (np.linalg.norm(frames["action"][:, :3], axis=1) > 1e-6)
    same = np.abs(frames["action"][:, :3] - frames["executed_action"][:, :3]).max(1) < 1e-6
    assert row["label_executed_share"] == pytest.approx(same[moving].mean())
    assert (row["label_executed_share"] < 1) == any(e["dart"] for e in meta)
