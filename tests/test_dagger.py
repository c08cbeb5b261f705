"""genh2r-dagger: its recipe, the policy-driven rounds it appends, and the whole loop with real processes."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from genh2r_plugin.constants import METRICS_FILE
from genh2r_plugin.dagger import (
    DaggerRecipe,
    DaggerRound,
    DaggerRun,
    PolicyDriverSpec,
    TrainSettings,
    last_train_values,
    report_rows,
    ship,
)
from genh2r_plugin.demos.generate import GenerateConfig, generate
from genh2r_plugin.diagnostics.rounds import round_rows
from genh2r_plugin.policies.genh2r.modeling_genh2r import GenH2RPolicy


def _write(tmp_path, **fields) -> object:
    path = tmp_path / "recipe.json"
    path.write_text(json.dumps(fields))
    return path


def test_a_bad_recipe_names_the_file_and_the_field(tmp_path):
    with pytest.raises(ValueError, match=r"recipe\.json: unknown field\(s\) \['round'\]"):
        DaggerRecipe.load(_write(tmp_path, round=[]))
    with pytest.raises(ValueError, match=r"recipe\.json: rounds\[0\] needs .*beta in \[0, 1\]"):
        DaggerRecipe.load(_write(tmp_path, rounds=[{"scenes": 4, "beta": 2.0, "steps": 10}]))
    with pytest.raises(ValueError, match=r"recipe\.json: split: .*"):
        DaggerRecipe.load(_write(tmp_path, split="t1_train"))
    recipe = DaggerRecipe.load(
        _write(tmp_path, expert_scenes=10, rounds=[{"scenes": 4, "beta": 0.5, "steps": 3}])
    )
    assert recipe.scene_range(0) == (0, 10) and recipe.scene_range(1) == (10, 4)
    # the curve's scenes on the training split must be ones no round trains on
    rounds = [{"scenes": 4, "beta": 0.5, "steps": 3}]
    with pytest.raises(ValueError, match=r"eval_start: .*scenes 0-13, .*start at 14 or later, got 12"):
        DaggerRecipe.load(
            _write(tmp_path, expert_scenes=10, rounds=rounds, eval_split="simple_train", eval_start=12)
        )
    held_out = DaggerRecipe.load(
        _write(tmp_path, expert_scenes=10, rounds=rounds, eval_split="simple_train", eval_start=14)
    )
    assert held_out.eval_start == 14
    with pytest.raises(
        ValueError, match=r"train\.policy: unknown genh2r policy field\(s\) \['near_weight'\]"
    ):
        DaggerRecipe.load(_write(tmp_path, train={"policy": {"near_weight": 4.0}}))
    weighted = DaggerRecipe.load(_write(tmp_path, train={"policy": {"near_object_weight": 4.0}}))
    assert weighted.train.policy_args() == ["--policy.near_object_weight=4.0"]
    with pytest.raises(ValueError, match=r"recipe\.json: act_by_label must be true or false, got 'yes'"):
        DaggerRecipe.load(_write(tmp_path, act_by_label="yes"))
    assert DaggerRecipe.load(_write(tmp_path, act_by_label=True, label_reach="clear")).act_by_label
    with pytest.raises(
        ValueError,
        match=r"recipe\.json: grasp_choice must be one of \['nearest', 'steady', 'steady_wide', 'away'\]",
    ):
        DaggerRecipe.load(_write(tmp_path, grasp_choice="sticky"))
    assert DaggerRecipe.load(_write(tmp_path, grasp_choice="steady")).grasp_choice == "steady"
    with pytest.raises(ValueError, match=r"recipe\.json: carry_guard must be true or false, got 1"):
        DaggerRecipe.load(_write(tmp_path, carry_guard=1))
    assert DaggerRecipe.load(_write(tmp_path, carry_guard=True)).carry_guard
    with pytest.raises(ValueError, match=r"recipe\.json: hand_margin must be in \[0, 0.05\] metres"):
        DaggerRecipe.load(_write(tmp_path, hand_margin=0.2))
    assert DaggerRecipe.load(_write(tmp_path, hand_margin=0.012)).hand_margin == 0.012
    with pytest.raises(ValueError, match=r"recipe\.json: hand_check must be one of \['points', 'collision'"):
        DaggerRecipe.load(_write(tmp_path, hand_check="mesh"))
    assert DaggerRecipe.load(_write(tmp_path, hand_check="collision")).hand_check == "collision"
    with pytest.raises(
        ValueError, match=r"recipe\.json: policy must be one of \['genh2r', 'act'\], got 'pi0'"
    ):
        DaggerRecipe.load(_write(tmp_path, policy="pi0"))
    with pytest.raises(ValueError, match=r"train\.policy: unknown act policy field\(s\) \['use_flow'\]"):
        DaggerRecipe.load(_write(tmp_path, policy="act", train={"policy": {"use_flow": True}}))
    act = DaggerRecipe.load(_write(tmp_path, policy="act", train={"policy": {"kl_weight": 5.0}}))
    assert act.train.policy_args() == ["--policy.kl_weight=5.0"]
    with pytest.raises(ValueError, match=r"train\.save_every must be in \[0, train\.first_steps = 100\]"):
        DaggerRecipe.load(_write(tmp_path, train={"first_steps": 100, "save_every": 200}))


def test_policy_fields_reach_a_fine_tuning_round_as_lerobot_train_parses_them(tmp_path):
    """A later round fine-tunes with ``--policy.path`` and the recipe's policy fields as overrides, which
    draccus reads as YAML 1.2: a bool must be ``true``, not Python's ``True`` (a round-1 training failed on
    ``--policy.normalize_xyz=True``)."""
    from lerobot.configs import parser
    from lerobot.configs.policies import PreTrainedConfig

    from genh2r_plugin.dagger import TrainSettings
    from genh2r_plugin.policies.genh2r.configuration_genh2r import GenH2RConfig

    fields = {"normalize_xyz": True, "closing_region_z": [-0.045, -0.005], "near_object_weight": 2.0}
    args = TrainSettings(policy=fields).policy_args()
    assert args[0] == "--policy.normalize_xyz=true"
    GenH2RConfig().save_pretrained(tmp_path)
    overrides = parser.get_cli_overrides("policy", args)
    cfg = PreTrainedConfig.from_pretrained(tmp_path, cli_overrides=overrides)
    assert cfg.normalize_xyz is True and cfg.near_object_weight == 2.0
    assert list(cfg.closing_region_z) == [-0.045, -0.005]


def test_save_every_keeps_checkpoints_along_the_schedule():
    from genh2r_plugin.reproduce.commands import lerobot_train_args

    def save_freq(**kw) -> list[str]:
        args = lerobot_train_args(Path("bin"), Path("data"), [], "cpu", 600, 64, Path("out"), 0, **kw)
        return [a for a in args if a.startswith("--save_freq")]

    assert save_freq() == ["--save_freq=600"]  # the last checkpoint only, as every recorded stage has it
    assert save_freq(save_freq=200) == ["--save_freq=200"]


def test_the_curve_keeps_the_training_logs_last_values(tmp_path):
    log = tmp_path / "train_round_0.log"
    assert last_train_values(log) == {}  # no log yet (a round still training)
    log.write_text(
        "INFO 2026-12-22 10:00:00 ot_train.py:600 Creating optimizer\n"
        "INFO 2026-12-22 10:30:00 ot_train.py:645 step:2K smpl:128K ep:2K epch:2.40 loss:0.031 grdn:0.412 "
        "lr:5.0e-05 updt_s:0.912 data_s:0.004 loss_action:0.025 turn_deg:1.201\n"
        "INFO 2026-12-22 11:00:00 ot_train.py:645 step:4K smpl:256K ep:4K epch:4.80 loss:0.027 grdn:0.388 "
        "lr:1.0e-06 updt_s:0.904 data_s:0.003 loss_action:0.022 turn_deg:1.652 label_turn_deg:6.279 "
        "turn_error_deg:5.957\n"
    )
    assert last_train_values(log) == {
        "loss": 0.027,
        "loss_action": 0.022,
        "turn_deg": 1.652,
        "label_turn_deg": 6.279,
        "turn_error_deg": 5.957,
        "updt_s": 0.904,
        "data_s": 0.003,
    }


def _eval_folder(run, name: str, split: str, start: int, outcomes: list[str]) -> None:
    """A ``lerobot-eval --output_dir=RUN/eval_NAME`` metrics file as the genh2r env writes it."""
    from genh2r_plugin.sim.metrics import metrics_of_records

    episodes = [{"scene_index": start + i, "outcome": o, "time": 4.0} for i, o in enumerate(outcomes)]
    metrics = metrics_of_records(episodes).to_dict()
    env = {"split": split, "scene_start": start, "num_scenes": len(outcomes)}
    (run / name).mkdir(parents=True)
    (run / name / METRICS_FILE).write_text(json.dumps(metrics | {"env": env, "episodes": episodes}))


def test_the_cards_table_pools_a_split_evaluated_in_parts(tmp_path):
    _eval_folder(tmp_path, "eval_simple_test_0", "simple_test", 0, ["success", "drop"])
    _eval_folder(tmp_path, "eval_simple_test_2", "simple_test", 2, ["success", "hand_contact"])
    _eval_folder(tmp_path, "eval_t0_test_0", "t0_test", 0, ["timeout"])
    rows = report_rows(tmp_path).splitlines()
    assert rows[:3] == [
        "| eval_simple_test_0 | simple_test | 0-1 | 50.0 | 4.00 | 34.6 | 0.0 | 50.0 | 0.0 |",
        "| eval_simple_test_2 | simple_test | 2-3 | 50.0 | 4.00 | 34.6 | 50.0 | 0.0 | 0.0 |",
        "| eval_t0_test_0 | t0_test | 0-0 | 0.0 |  | 0.0 | 0.0 | 0.0 | 100.0 |",
    ]
    # the halves pooled episode by episode; a split evaluated once gets no pooled row
    pooled = "| **all of simple_test** | simple_test | 0-3 | 50.0 | 4.00 | 34.6 | 25.0 | 25.0 | 0.0 |"
    assert rows[3:] == [pooled]


def test_the_shipped_recipes_load():
    recipes = sorted((Path(__file__).parents[1] / "datasets").glob("dagger_*.json"))
    assert recipes
    for path in recipes:
        DaggerRecipe.load(path)


def _random_checkpoint(path) -> str:
    import torch

    from genh2r_plugin.policies.genh2r.configuration_genh2r import handover_config
    from genh2r_plugin.policies.genh2r.modeling_genh2r import GenH2RPolicy

    torch.manual_seed(0)
    GenH2RPolicy(handover_config()).save_pretrained(path)
    return str(path)


def _act_checkpoint(path, gripper_mean: float) -> str:
    """An untrained small ACT with its processors, saved as lerobot-train saves a pretrained folder; its
    gripper output unnormalises to about ``gripper_mean``."""
    import torch
    from lerobot.configs.types import FeatureType, PolicyFeature
    from lerobot.policies.act.configuration_act import ACTConfig
    from lerobot.policies.act.modeling_act import ACTPolicy
    from lerobot.policies.factory import make_pre_post_processors
    from lerobot.utils.constants import ACTION, OBS_ENV_STATE, OBS_STATE

    from genh2r_plugin.geometry import ACTION_DIM
    from genh2r_plugin.observation import ENV_STATE_DIM, STATE_DIM

    torch.manual_seed(0)
    dims = {OBS_STATE: STATE_DIM, OBS_ENV_STATE: ENV_STATE_DIM, ACTION: ACTION_DIM}
    cfg = ACTConfig(
        input_features={
            OBS_STATE: PolicyFeature(FeatureType.STATE, (STATE_DIM,)),
            OBS_ENV_STATE: PolicyFeature(FeatureType.ENV, (ENV_STATE_DIM,)),
        },
        output_features={ACTION: PolicyFeature(FeatureType.ACTION, (ACTION_DIM,))},
        chunk_size=4,
        n_action_steps=1,
        dim_model=32,
        dim_feedforward=64,
        n_heads=2,
        n_encoder_layers=1,
        n_decoder_layers=1,
        use_vae=False,
        device="cpu",
    )
    stats = {k: {"mean": torch.zeros(d), "std": torch.ones(d)} for k, d in dims.items()}
    stats[ACTION]["mean"][6], stats[ACTION]["std"][6] = gripper_mean, 1e-3
    pre, post = make_pre_post_processors(cfg, dataset_stats=stats)
    for part in (ACTPolicy(cfg), pre, post):
        part.save_pretrained(path)
    return str(path)


def test_an_act_checkpoint_drives_from_privileged_state(tmp_path):
    """LeRobot's ACT drives a round as genh2r does, from the robot state and the object and hand poses
    through its own processors; beta mixes in the expert's label; its first close command it executes
    is the close (the env's rule), after which a round labels no more."""
    import gymnasium as gym

    from genh2r_plugin.constants import ENV_ID

    env = gym.make(ENV_ID, split="simple_train", camera="raycast")
    obs, _ = env.reset(options={"scene_index": 0})
    label = np.array([0.01, 0, 0, 0, 0, 0, 1], np.float32)
    open_act = PolicyDriverSpec(_act_checkpoint(tmp_path / "open", 1.0), beta=0.0, seed=0).make(env)
    open_act.start(0)
    action = open_act.act(obs, label, "reach")
    assert action.shape == (7,) and np.isfinite(action).all() and not np.allclose(action, label)
    assert abs(action[6] - 1.0) < 0.05 and not open_act.closed
    closing = _act_checkpoint(tmp_path / "closing", -1.0)
    expert = PolicyDriverSpec(closing, beta=1.0, seed=0).make(env)
    expert.start(0)
    np.testing.assert_array_equal(expert.act(obs, label, "reach"), label)
    assert not expert.closed  # its close command was not executed: the expert's label was
    own = PolicyDriverSpec(closing, beta=0.0, seed=0).make(env)
    own.start(0)
    assert own.act(obs, label, "reach")[6] < 0 and own.closed
    own.start(1)
    assert not own.closed  # a new episode
    env.close()


def test_a_round_drives_with_its_own_policy_fields_and_a_run_recorded_before_them_goes_on(tmp_path):
    """``driver_policy``: the fields a round's checkpoint drives with (as ``lerobot-eval`` would set
    them, e.g. the hand shield), checked as the config checks them; the card names them; a run recorded
    before the field existed resumes, and a round with them appended goes on from it."""
    from genh2r_plugin.demos.card import card_kwargs

    rounds = [{"scenes": 1, "beta": 0.5, "steps": 2, "driver_policy": {"hand_shield_clearance": 0.5}}]
    with pytest.raises(
        ValueError, match=r"recipe\.json: rounds\[0\]\.driver_policy: .*hand_shield_clearance"
    ):
        DaggerRecipe.load(_write(tmp_path, expert_scenes=2, rounds=rounds))
    rounds[0]["driver_policy"] = {"shield": 0.015}
    with pytest.raises(ValueError, match=r"rounds\[0\]\.driver_policy: unknown genh2r policy field\(s\)"):
        DaggerRecipe.load(_write(tmp_path, expert_scenes=2, rounds=rounds))
    shield = {"hand_shield_clearance": 0.015, "still_region_z": [-0.045, 0.01]}
    rounds[0]["driver_policy"] = shield
    recipe = DaggerRecipe.load(_write(tmp_path, expert_scenes=2, rounds=rounds))
    assert recipe.rounds[0].driver_policy == shield

    checkpoint = _random_checkpoint(tmp_path / "policy")
    plain = PolicyDriverSpec(checkpoint, beta=0.0, seed=0).make(None).policy.config
    shielded = PolicyDriverSpec(checkpoint, beta=0.0, seed=0, policy=shield).make(None).policy.config
    assert plain.hand_shield_clearance == 0.0 and plain.still_region_z is None
    assert shielded.hand_shield_clearance == 0.015 and tuple(shielded.still_region_z) == (-0.045, 0.01)

    card_config = {"split": "simple_train", "planner": "landmark", "num_scenes": 1, "start": 2, "workers": 1}
    card_config |= {"repo_id": "local/d", "labels": "replan"}
    driven = {"scenes": "2..2", "checkpoint": "ckpt", "beta": 0.5, "policy": shield}
    text = card_kwargs({**card_config, "dagger_rounds": {"1": driven}}, {})["dataset_description"]
    assert '`ckpt` with `{"hand_shield_clearance": 0.015' in text

    # a run recorded before driver_policy existed: its rounds have none
    first = DaggerRound(scenes=1, beta=0.5, steps=2)
    old = DaggerRecipe(expert_scenes=2, rounds=(first,))
    run = DaggerRun(old, tmp_path / "run")
    for r in run.state["recipe"]["rounds"]:
        del r["driver_policy"]
    run._save()
    DaggerRun(old, tmp_path / "run")  # resumed as it was
    longer = replace(old, rounds=(first, DaggerRound(scenes=1, beta=0.5, steps=2, driver_policy=shield)))
    assert DaggerRun(longer, tmp_path / "run").state["extended"][0]["rounds_before"] == 1


@pytest.mark.slow  # a minute or more: the full suite runs it (README), the inner loop not
def test_a_driven_round_labels_every_frame_with_the_expert_and_is_deterministic(tmp_path):
    """A DAgger round appends the checkpoint's episodes (all kept, whatever their outcome) with their
    round, the expert's state-based label in ``action`` and the executed mix in ``executed_action``;
    the same recipe gives the same frames."""
    checkpoint = _random_checkpoint(tmp_path / "policy")
    base = GenerateConfig(
        "simple_train",
        "landmark",
        1,
        tmp_path / "a" / "ds",
        "local/dagger",
        labels="replan",
        keep_failures=True,
    )
    generate(base)
    shutil.copytree(tmp_path / "a", tmp_path / "b")
    driver = PolicyDriverSpec(checkpoint, beta=0.5, seed=7)
    for copy in ("a", "b"):
        cfg = replace(base, root=tmp_path / copy / "ds", start=1, driver=driver, dagger_round=1)
        generate(cfg)
    cols = ["action", "executed_action", "dagger_round", "episode_index", "observation.state"]
    a, b = (
        LeRobotDataset("local/dagger", root=tmp_path / c / "ds")
        .hf_dataset.select_columns(cols)
        .with_format("numpy")[:]
        for c in ("a", "b")
    )
    for k in cols:
        np.testing.assert_array_equal(a[k], b[k])
    driven = a["dagger_round"].reshape(-1) == 1
    assert driven.any() and set(np.unique(a["episode_index"][driven])) == {1}
    # the mix: some steps executed the expert's label, others the policy's own action
    same = np.all(np.isclose(a["action"][driven], a["executed_action"][driven], atol=1e-6), axis=1)
    assert same.any() and not same.all()
    meta = json.loads((tmp_path / "a" / "ds" / "meta" / "genh2r_episodes.json").read_text())
    assert [e["dagger_round"] for e in meta] == [0, 1]
    # genh2r-diagnose rounds: the expert's round executes its labels, the driven one only beta's share
    expert_round, driven_round = round_rows(tmp_path / "a" / "ds")
    assert (expert_round.round, driven_round.round, driven_round.episodes) == (0, 1, 1)
    assert expert_round.label_executed_share == 1.0 and np.isnan(expert_round.step_ratio)  # nothing else
    assert 0 < driven_round.label_executed_share < 1
    assert sum(driven_round.outcomes.values()) == 1 and driven_round.outcomes[meta[1]["outcome"]] == 1
    card = (tmp_path / "a" / "ds" / "README.md").read_text()
    assert "round 1: scenes 1..1" in card and "probability 0.5" in card


@pytest.mark.slow
def test_the_dagger_loop_runs_trains_evaluates_and_resumes(tmp_path, monkeypatch):
    """Round 0 (expert), one driven round, each trained with lerobot-train and evaluated with lerobot-eval
    (real processes); run again, nothing is redone; a changed recipe is refused."""
    from genh2r_plugin.demos.planners import HandoverPlanner

    # an expert whose fallbacks never find a reachable grasp hands nothing over (one worker: in this process,
    # where the patch holds); which real scenes an expert fails moves with every expert version
    too_few = DaggerRecipe(
        expert_scenes=2, workers=1, train=TrainSettings(batch_size=4, first_steps=2, num_workers=0)
    )
    with (
        monkeypatch.context() as patched,
        pytest.raises(
            RuntimeError, match=r"no episode to train on: .* simple_train scenes 0-1 .* expert_scenes"
        ),
    ):
        patched.setattr(HandoverPlanner, "_fallback_choice", lambda self, q_now, tcp: None)
        DaggerRun(too_few, tmp_path / "few").run()
    recipe = DaggerRecipe(
        expert_scenes=3,
        rounds=(DaggerRound(scenes=1, beta=0.5, steps=2),),
        train=TrainSettings(batch_size=4, first_steps=2, num_workers=0, save_every=1),
        eval_scenes=1,
        workers=1,
    )
    run = DaggerRun(recipe, tmp_path / "run")
    curve = run.run()
    assert [p["round"] for p in curve] == [0, 1]
    assert {"loss", "loss_action", "turn_deg", "updt_s"} <= set(curve[0]["train"])  # from the real log
    # save_every: round 0 keeps a checkpoint at each step, the rounds after it their last only
    assert {p.name for p in (tmp_path / "run" / "train" / "round_0" / "checkpoints").iterdir()} == {
        "000001",
        "000002",
        "last",
    }
    assert "000001" not in {
        p.name for p in (tmp_path / "run" / "train" / "round_1" / "checkpoints").iterdir()
    }
    # the steps curve reads the real lerobot-train log and lerobot-eval folder
    steps = tmp_path / "steps"
    script = Path(__file__).parents[1] / "scripts" / "steps_curve.py"
    log = tmp_path / "run" / "logs" / "train_round_0.log"
    subprocess.run(
        [sys.executable, str(script), "--train-log", str(log), "--batch-size", "4"]
        + ["--eval", f"2={tmp_path / 'run' / 'eval' / 'round_0'}", "--out", str(steps)],
        check=True,
    )
    assert f"| 2 | 1 | {curve[0]['success_rate']:.1f} |" in steps.with_suffix(".md").read_text()
    assert [p["step"] for p in json.loads(steps.with_suffix(".json").read_text())["losses"]] == [1, 2]
    assert (tmp_path / "run" / "curve.png").exists()
    stages = json.loads((tmp_path / "run" / "dagger_state.json").read_text())["stages"]
    assert set(stages) == {f"{s}_round_{k}" for s in ("data", "train", "eval") for k in (0, 1)}
    again = DaggerRun(recipe, tmp_path / "run")
    again.run()
    assert again.state["stages"] == stages  # every stage was found done
    # the comparison table reads the finished run: its frames, the driven round's share, the steps
    table = tmp_path / "table"
    script = Path(__file__).parents[1] / "scripts" / "dagger_table.py"
    parts = ["eval/round_0", "eval/round_1"]  # two evaluations of one split, pooled as its parts
    subprocess.run(
        [sys.executable, str(script), "--run", f"DAgger={tmp_path / 'run'}", "--out", str(table)]
        + [arg for part in parts for arg in ("--report", part)],
        check=True,
    )
    (row,) = json.loads(table.with_suffix(".json").read_text())
    episodes = [
        e
        for part in parts
        for e in json.loads((tmp_path / "run" / part / METRICS_FILE).read_text())["episodes"]
    ]
    assert row["report"]["episodes"] == len(episodes) == 2
    assert row["report"]["success_rate"] == pytest.approx(
        100 * sum(e["outcome"] == "success" for e in episodes) / 2
    )
    frames = json.loads((tmp_path / "run" / "dataset" / "meta" / "info.json").read_text())["total_frames"]
    assert (row["labelled_frames"], row["train_steps"]) == (frames, 4)
    assert 0 < row["driven_frames"] < frames and row["tuning"]["success_rate"] == curve[-1]["success_rate"]
    assert table.with_suffix(".png").exists() and "| DAgger | 1000 |" in table.with_suffix(".md").read_text()
    with pytest.raises(ValueError, match="recipe differs"):
        DaggerRun(replace(recipe, seed=1), tmp_path / "run")
    # shipped: LeRobot's pretrained folder of the last round, with a card holding the run's evaluations
    shutil.copytree(tmp_path / "run" / "eval" / "round_1", tmp_path / "run" / "eval_simple_test")
    with pytest.raises(ValueError, match=r"unknown genh2r policy field\(s\) \['no_such_field'\]"):
        ship(tmp_path / "run", tmp_path / "policies" / "tiny", "a_recipe.json", {"no_such_field": 1})
    still = {"still_region_z": [-0.045, 0.01]}
    shipped = ship(tmp_path / "run", tmp_path / "policies" / "tiny", "a_recipe.json", still)
    assert {"config.json", "model.safetensors", "README.md"} <= {f.name for f in shipped.iterdir()}
    assert not (shipped / "train_config.json").exists()
    assert json.loads((shipped / "config.json").read_text())["pretrained_path"] is None  # round 1's: round 0
    card = (shipped / "README.md").read_text()
    assert "after 1 DAgger rounds" in card
    assert f"`genh2r-dagger --recipe a_recipe.json --seed {recipe.seed} --out DIR`" in card
    from genh2r_plugin.demos import EXPERT_VERSION

    assert f"state-based labels (experts version {EXPERT_VERSION})" in card
    assert f"| eval_simple_test | simple_test | 0-0 | {curve[-1]['success_rate']:.1f} |" in card
    assert json.dumps(still) in card
    assert GenH2RPolicy.from_pretrained(shipped).config.still_region_z == (-0.045, 0.01)
    # round 0's training killed after its step-1 checkpoint: --resume-training goes on from it
    saved = tmp_path / "run" / "train" / "round_0" / "checkpoints"
    shutil.rmtree(saved / "000002")
    (saved / "last").unlink()
    (saved / "last").symlink_to("000001")
    resumed = DaggerRun(recipe, tmp_path / "run", resume_training=True)
    del resumed.state["stages"]["train_round_0"]
    resumed.train(0)
    assert "Resuming data order" in (tmp_path / "run" / "logs" / "train_round_0_resumed.log").read_text()
    assert (saved / "last").resolve().name == "000002" and resumed.state["resumed"] == {"train_round_0": 1}


@pytest.mark.slow
def test_an_act_dagger_run_trains_on_the_state_only_copy_and_drives_its_round(tmp_path):
    """LeRobot's ACT as the learner of the same loop (real lerobot-edit-dataset and lerobot-train
    processes): each round trains on the whole dataset without its point cloud, and the
    driven round's episodes are ACT's, labelled by the expert."""
    recipe = DaggerRecipe(
        expert_scenes=3,
        policy="act",
        rounds=(DaggerRound(scenes=1, beta=0.0, steps=1),),
        train=TrainSettings(
            batch_size=4, first_steps=1, num_workers=0, policy={"dim_model": 32, "dim_feedforward": 64}
        ),
        eval_scenes=1,
        workers=1,
    )
    run = DaggerRun(recipe, tmp_path / "run")
    for k in (0, 1):  # lerobot-eval of an ACT checkpoint: tests/test_lerobot_e2e.py
        run.generate(k)
        run.train(k)
    full = json.loads((tmp_path / "run" / "dataset" / "meta" / "info.json").read_text())
    state_only = json.loads((tmp_path / "run" / "dataset_state" / "meta" / "info.json").read_text())
    assert state_only["total_frames"] == full["total_frames"]  # remade after round 1's episodes
    assert (
        "observation.pointcloud" in full["features"]
        and "observation.pointcloud" not in state_only["features"]
    )
    config = json.loads((run.checkpoint(1) / "config.json").read_text())
    assert (config["type"], config["dim_model"]) == ("act", 32)
    meta = json.loads((tmp_path / "run" / "dataset" / "meta" / "genh2r_episodes.json").read_text())
    assert [e["dagger_round"] for e in meta][-1] == 1


def test_a_seed_replaces_the_recipes_and_the_run_records_it(tmp_path):
    path = tmp_path / "recipe.json"
    path.write_text(json.dumps({"expert_scenes": 2, "seed": 7}))
    assert DaggerRecipe.load(path).seed == 7
    seeded = DaggerRecipe.load(path, seed=1001)
    assert seeded == replace(DaggerRecipe.load(path), seed=1001)
    DaggerRun(seeded, tmp_path / "run")._save()
    assert json.loads((tmp_path / "run" / "dagger_state.json").read_text())["recipe"]["seed"] == 1001
    with pytest.raises(ValueError, match="recipe differs"):
        DaggerRun(DaggerRecipe.load(path), tmp_path / "run")  # resuming needs the same seed


def test_a_recorded_recipe_is_recognised_and_a_changed_one_refused(tmp_path):
    recipe = DaggerRecipe(expert_scenes=2, rounds=(DaggerRound(scenes=1, beta=0.5, steps=2),))
    DaggerRun(recipe, tmp_path / "run")._save()
    # tuples come back from JSON as lists
    assert DaggerRun(recipe, tmp_path / "run").state["recipe"] == recipe.to_dict()
    with pytest.raises(ValueError, match="recipe differs"):
        DaggerRun(replace(recipe, rounds=(DaggerRound(scenes=2, beta=0.5, steps=2),)), tmp_path / "run")


def test_a_recipe_that_appends_rounds_goes_on_from_the_finished_run(tmp_path):
    """More DAgger rounds on a finished run: its stages are kept and the longer recipe is recorded; a
    recipe that changes a recorded round or any other field is still refused."""
    first = DaggerRound(scenes=1, beta=0.5, steps=2)
    recipe = DaggerRecipe(expert_scenes=2, rounds=(first,))
    run = DaggerRun(recipe, tmp_path / "run")
    run.state["stages"]["train_round_0"] = {"wall_s": 60.0, "finished": 0.0}
    run._save()
    longer = replace(recipe, rounds=(first, DaggerRound(scenes=3, beta=0.0, steps=4)))
    extended = DaggerRun(longer, tmp_path / "run")
    assert extended.state["stages"]["train_round_0"]["wall_s"] == 60.0
    assert extended.state["recipe"] == longer.to_dict()
    assert extended.state["extended"][0]["rounds_before"] == 1
    assert extended.recipe.scene_range(2) == (3, 3)  # the new round takes new scenes
    extended._save()
    DaggerRun(longer, tmp_path / "run")  # resumed as the longer recipe
    with pytest.raises(ValueError, match="recipe differs"):
        DaggerRun(recipe, tmp_path / "run")  # fewer rounds than recorded
    with pytest.raises(ValueError, match="recipe differs"):
        DaggerRun(replace(longer, rounds=(*longer.rounds, first), seed=5), tmp_path / "run")


def _finished_round0(
    run_dir: Path, recipe: DaggerRecipe, expert_version: int | None = None, driven: bool = False
) -> None:
    """A run's folder as genh2r-dagger leaves it after round 0's demonstrations (its files, no episodes);
    ``driven``: with a driven round's episode recorded beside them."""
    from genh2r_plugin.demos import EXPERT_VERSION
    from genh2r_plugin.demos.planners import LABEL_VERSION

    run = DaggerRun(recipe, run_dir)
    (run.dataset / "meta").mkdir(parents=True)
    (run.dataset / "meta" / "info.json").write_text("{}")
    version = EXPERT_VERSION if expert_version is None else expert_version
    attempts = {
        "0": {"outcome": "success"},
        **({"5": {"outcome": "drop", "dagger_round": 1}} if driven else {}),
    }
    generation = {"attempts": attempts, "expert_version": version, "label_version": LABEL_VERSION}
    (run_dir / "dataset.genh2r").mkdir()
    (run_dir / "dataset.genh2r" / "generation_state.json").write_text(json.dumps(generation))
    (run_dir / "data").mkdir()
    (run_dir / "data" / "round_0.json").write_text('{"successes": 1}')
    run.state["stages"]["data_round_0"] = {"wall_s": 1800.0, "finished": 0.0}
    run._save()


def test_data_from_takes_round_0_from_a_run_that_makes_the_same_and_refuses_one_that_does_not(tmp_path):
    """An A/B of training settings at equal data: round 0's demonstrations, their generation state and
    wall time are copied from a run whose recipe makes the same ones; a resumed run does not copy again; a
    recipe that makes other demonstrations, unfinished data or older experts are refused by name."""
    base = DaggerRecipe(expert_scenes=2)
    _finished_round0(tmp_path / "base", base)
    arm = replace(base, train=TrainSettings(policy={"sa1_near_centres": 16}), seed=7)
    run = DaggerRun(arm, tmp_path / "arm")
    run.take_round0_data(tmp_path / "base")
    assert (tmp_path / "arm" / "dataset" / "meta" / "info.json").exists()
    assert (tmp_path / "arm" / "dataset.genh2r" / "generation_state.json").exists()
    assert json.loads((tmp_path / "arm" / "data" / "round_0.json").read_text()) == {"successes": 1}
    stage = json.loads((tmp_path / "arm" / "dagger_state.json").read_text())["stages"]["data_round_0"]
    assert stage["wall_s"] == 1800.0 and stage["copied_from"] == str((tmp_path / "base").resolve())
    DaggerRun(arm, tmp_path / "arm").take_round0_data(tmp_path / "base")  # resumed: nothing to do
    with pytest.raises(ValueError, match="has round 0's demonstrations already"):
        DaggerRun(arm, tmp_path / "arm").take_round0_data(tmp_path / "elsewhere")

    with pytest.raises(ValueError, match=r"recipe.dart_fraction is 0.5, this recipe's is 0.0"):
        DaggerRun(replace(base, dart_fraction=0.0), tmp_path / "nodart").take_round0_data(tmp_path / "base")
    DaggerRun(base, tmp_path / "half")._save()
    with pytest.raises(ValueError, match="not finished"):
        DaggerRun(base, tmp_path / "c").take_round0_data(tmp_path / "half")
    from genh2r_plugin.demos import EXPERT_VERSION

    _finished_round0(tmp_path / "old", base, expert_version=EXPERT_VERSION - 1)
    with pytest.raises(
        ValueError,
        match=f"expert_version is {EXPERT_VERSION - 1}, but this code's experts are version {EXPERT_VERSION}",
    ):
        DaggerRun(base, tmp_path / "d").take_round0_data(tmp_path / "old")
    with pytest.raises(ValueError, match="not a genh2r-dagger --out"):
        DaggerRun(base, tmp_path / "e").take_round0_data(tmp_path / "nowhere")
    _finished_round0(tmp_path / "rounds", base, driven=True)  # the dataset is copied whole
    with pytest.raises(ValueError, match=r"holds the episodes of driven round\(s\) \[1\]"):
        DaggerRun(base, tmp_path / "f").take_round0_data(tmp_path / "rounds")


def test_a_dagger_recipe_with_a_goal_head_needs_goal_labels(tmp_path):
    from genh2r_plugin.dagger import DaggerRecipe

    path = tmp_path / "recipe.json"
    path.write_text(json.dumps({"train": {"policy": {"goal_head": True}}}))
    with pytest.raises(ValueError, match="set goal_labels"):
        DaggerRecipe.load(path)
    path.write_text(json.dumps({"goal_labels": True, "train": {"policy": {"goal_head": True}}}))
    assert DaggerRecipe.load(path).goal_labels
