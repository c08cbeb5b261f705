"""End to end with the real LeRobot processes: genh2r-generate -> lerobot-train -> lerobot-eval.

A tiny dataset (the scripted reference on 7 simple scenes, its successes kept), a few training steps of
the genh2r policy and of ACT (LeRobot's own, from the privileged environment state), then 2 evaluation
episodes of each on the benchmark env, as a user would run them.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from genh2r_plugin.reproduce.commands import POINT_CLOUD_FEATURES
from genh2r_plugin.reproduce.stages import Pipeline, state_only_demos

BIN = Path(sys.executable).parent  # the console scripts of the environment running the tests

pytestmark = pytest.mark.slow  # real lerobot-train / lerobot-eval processes


DIAGNOSE = [sys.executable, "-m", "genh2r_plugin.diagnostics.cli"]  # genh2r-diagnose, in this interpreter


def _run(args: list[str], log: Path, timeout: int = 600) -> None:
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1"}
    with log.open("w") as f:
        proc = subprocess.run(args, stdout=f, stderr=subprocess.STDOUT, env=env, timeout=timeout)
    assert proc.returncode == 0, f"{args[0]} failed:\n{log.read_text()[-4000:]}"


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("e2e") / "data"
    _run(
        [
            str(BIN / "genh2r-generate"),
            "--split",
            "simple_test",
            "--planner",
            "scripted",
            "--start",
            "4",
            "--num-scenes",
            "7",
            "--workers",
            "2",
            "--root",
            str(root),
            "--repo-id",
            "local/genh2r_tiny",
        ],
        root.parent / "generate.log",
    )
    return root


def _train(dataset: Path, out: Path, policy_args: list[str], steps: int = 3) -> Path:
    _run(
        [
            str(BIN / "lerobot-train"),
            f"--dataset.repo_id=local/{dataset.name}",
            f"--dataset.root={dataset}",
            *policy_args,
            "--policy.device=cpu",
            "--policy.push_to_hub=false",
            f"--steps={steps}",
            "--batch_size=4",
            f"--output_dir={out}",
            "--save_freq=3",
            "--log_freq=1",
            "--num_workers=0",
            "--wandb.enable=false",
        ],
        out.parent / f"{out.name}_train.log",
    )
    model = out / "checkpoints" / "last" / "pretrained_model"
    assert (model / "model.safetensors").exists() and (model / "config.json").exists()
    return model


def _evaluate(model: Path, out: Path, batch_size: int) -> dict:
    _run(
        [
            str(BIN / "lerobot-eval"),
            f"--policy.path={model}",
            "--policy.device=cpu",
            "--env.type=genh2r",
            "--env.split=simple_test",
            "--env.scene_start=4",
            "--env.num_scenes=2",
            "--eval.n_episodes=2",
            f"--eval.batch_size={batch_size}",
            f"--output_dir={out}",
        ],
        out.parent / f"{out.name}_eval.log",
    )
    info = json.loads((out / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 2
    metrics = json.loads((out / "genh2r_metrics.json").read_text())
    assert metrics["num_episodes"] == 2
    assert sorted(e["scene_index"] for e in metrics["episodes"]) == [4, 5]
    assert all({"close_time", "release_time"} <= set(e) for e in metrics["episodes"])
    failures = sum(sum(phase.values()) for phase in metrics["failure_phases"].values())
    assert failures == 2 - metrics["counts"]["success"]
    assert sum(metrics["counts"].values()) == 2
    # LeRobot's success count and ours agree
    assert metrics["counts"]["success"] == round(info["overall"]["pc_success"] / 50)
    assert (out / "genh2r_success_curve.png").exists()
    assert list((out / "videos").rglob("*.mp4"))
    return metrics


def test_genh2r_policy_trains_and_evaluates_with_lerobot_commands(tiny_dataset, tmp_path, monkeypatch):
    model = _train(tiny_dataset, tmp_path / "genh2r", ["--policy.type=genh2r"])
    assert json.loads((model / "config.json").read_text())["type"] == "genh2r"
    _evaluate(model, tmp_path / "genh2r_eval", batch_size=2)  # two async envs, one policy
    _compare_with_the_expert_on_its_own_scene(model, tiny_dataset, tmp_path / "compare")
    _push_model_up_to_the_network(model, monkeypatch)


def _compare_with_the_expert_on_its_own_scene(model: Path, dataset: Path, out: Path) -> None:
    """genh2r-diagnose rollout: the rollout starts where the expert's episode starts (the same scene,
    reset the same way), and the open-loop error covers every frame before the expert's close."""
    report = out / "rollouts.json"
    _run(
        [*DIAGNOSE, "rollout", str(model), str(dataset), "--episodes", "1", "--out", str(report)],
        out.parent / "compare.log",
    )
    [row] = json.loads(report.read_text())["rollouts"]
    first = json.loads((dataset / "meta" / "genh2r_episodes.json").read_text())
    first = next(e for e in first if e["outcome"] == "success")
    assert row["scene_index"] == first["scene_index"]
    closed = row["closed_loop"]
    assert closed["tcp_gap"][0] < 1e-4  # the same start state as the recorded episode
    assert closed["outcome"] in {"success", "hand_contact", "drop", "timeout"}
    assert row["open_loop"]["frames"] == closed["expert_close_frame"]  # the expert is open until it closes
    assert row["open_loop"]["action_error"] > 0 and (out / "rollouts_tcp_gap.png").exists()
    _imitation_error_matches_the_open_loop_comparison(model, dataset, first["episode_index"], row, out)


def _imitation_error_matches_the_open_loop_comparison(model, dataset, episode, row, out) -> None:
    """genh2r-imitation-error (LeRobot's loader, the checkpoint's saved preprocessor, the policy's forward)
    gives the error compare_rollout computes on its own (the parquet rows, the network, the same distance)."""
    result = out / "imitation.json"
    _run(
        [str(BIN / "genh2r-imitation-error"), str(model), f"--dataset=one={dataset}@{episode}",
         f"--dataset=all={dataset}", "--mean-action-of=all", f"--out={result}"],
        out.parent / "imitation.log",
    )  # fmt: skip
    errors = json.loads(result.read_text())["datasets"]
    assert errors["one"]["episodes"] == 1 and errors["one"]["frames"] == row["open_loop"]["frames"]
    assert errors["one"]["action_error"] == pytest.approx(row["open_loop"]["action_error"], rel=1e-5)
    assert errors["one"]["prediction_error"] > 0
    recorded = json.loads((dataset / "meta" / "genh2r_episodes.json").read_text())
    assert errors["all"]["episodes"] == sum(e["outcome"] == "success" for e in recorded) > 1
    assert all(e["mean_action_error"] > 0 for e in errors.values())  # the reference: the mean action
    plot = out / "imitation.png"  # genh2r-viz draws results like this one against steps or data
    _run([str(BIN / "genh2r-viz"), "imitation", f"1={result}", f"2={result}", f"--out={plot}"],
         out.parent / "viz.log")  # fmt: skip
    assert plot.stat().st_size > 1000
    runs = out / "runs.png"  # one line per run (series) of one scored dataset
    _run([str(BIN / "genh2r-viz"), "imitation", f"a:1={result}", f"b:2={result}", "--reference=all",
          f"--out={runs}"], out.parent / "viz.log")  # fmt: skip
    assert runs.stat().st_size > 1000
    info = dataset / "meta" / "info.json"
    bad = subprocess.run([str(BIN / "genh2r-viz"), "imitation", f"1={info}"], capture_output=True, text=True)
    assert bad.returncode != 0 and "info.json has no 'datasets'" in bad.stderr


def test_genh2r_training_resumes_exactly_and_fine_tunes_from_a_checkpoint(tiny_dataset, tmp_path):
    """`lerobot-train --resume=true` and `--policy.path` rebuild the preprocessor from the checkpoint;
    it keeps the forecasting targets and the stored motions, so 3 steps + 3 resumed give the weights of
    6 steps in one run, and fine-tuning trains on."""
    from safetensors.torch import load_file

    straight = _train(tiny_dataset, tmp_path / "straight", ["--policy.type=genh2r"], steps=6)
    _train(tiny_dataset, tmp_path / "split", ["--policy.type=genh2r"], steps=3)
    config = tmp_path / "split" / "checkpoints" / "last" / "pretrained_model" / "train_config.json"
    log = tmp_path / "resume.log"
    _run([str(BIN / "lerobot-train"), f"--config_path={config}", "--resume=true", "--steps=6"], log)
    assert "step:6" in log.read_text()
    resumed = tmp_path / "split" / "checkpoints" / "000006" / "pretrained_model" / "model.safetensors"
    resumed = load_file(resumed)
    expected = load_file(straight / "model.safetensors")
    assert resumed.keys() == expected.keys()
    assert all(torch.equal(resumed[k], expected[k]) for k in expected)

    tuned = _train(tiny_dataset, tmp_path / "tuned", [f"--policy.path={straight}"])
    tuned = load_file(tuned / "model.safetensors")
    assert any(not torch.equal(tuned[k], expected[k]) for k in expected if k.endswith("weight"))


def _push_model_up_to_the_network(model: Path, monkeypatch) -> None:
    """The checkpoint loads back without unpickling (safetensors) and goes through LeRobot's own
    push_model_to_hub, with its model card, as far as the first network call."""
    import lerobot.policies.pretrained as pretrained
    from lerobot.configs.train import TrainPipelineConfig

    from genh2r_plugin.policies.genh2r.modeling_genh2r import GenH2RPolicy

    policy = GenH2RPolicy.from_pretrained(model)
    assert policy.config.use_flow and policy.config.use_prediction
    uploaded = {}

    class FakeApi:  # records instead of talking to the Hub
        def create_repo(self, repo_id, **_):
            return type("Repo", (), {"repo_id": repo_id})()

        def upload_folder(self, folder_path, **kwargs):
            uploaded.update(kwargs, files=sorted(p.name for p in Path(folder_path).iterdir()))
            uploaded["card"] = (Path(folder_path) / "README.md").read_text()
            return type("Commit", (), {"repo_url": type("Url", (), {"url": "hub://fake"})()})()

    monkeypatch.setattr(pretrained, "HfApi", FakeApi)
    monkeypatch.setattr(pretrained.ModelCard, "validate", lambda self, **_: None)  # a Hub call as well
    policy.config.repo_id = "me/genh2r_tiny"
    policy.push_model_to_hub(TrainPipelineConfig.from_pretrained(model))
    assert uploaded["repo_id"] == "me/genh2r_tiny" and uploaded["repo_type"] == "model"
    assert {"model.safetensors", "config.json", "train_config.json", "README.md"} <= set(uploaded["files"])
    assert "genh2r" in uploaded["card"]


def test_act_trains_on_the_same_dataset_and_evaluates_on_the_same_env(tiny_dataset, tmp_path):
    # as genh2r-reproduce trains the baselines: on a copy without the point cloud they do not read
    state_only = state_only_demos(Pipeline(tmp_path, 1, "cpu", None), tiny_dataset)
    info = json.loads((state_only / "meta" / "info.json").read_text())
    assert not set(POINT_CLOUD_FEATURES) & set(info["features"])
    assert {"observation.state", "observation.environment_state", "action"} <= set(info["features"])
    source = json.loads((tiny_dataset / "meta" / "info.json").read_text())
    for key in ("total_episodes", "total_frames"):
        assert info[key] == source[key]
    model = _train(
        state_only,
        tmp_path / "act",
        ["--policy.type=act", "--policy.chunk_size=10", "--policy.n_action_steps=10"],
    )
    _evaluate(model, tmp_path / "act_eval", batch_size=2)  # two async envs
    from genh2r_plugin.policies.genh2r.imitation_error import load_checkpoint

    with pytest.raises(ValueError, match=r"config.json: policy type 'act'; .* genh2r policy's own"):
        load_checkpoint(model)


def test_demo_diagnostics_reads_a_generated_dataset(tiny_dataset, tmp_path):
    """genh2r-diagnose labels on a real dataset: every frame before the close is counted once, and every
    episode that closes gets a grasp-rule outcome (fired, and when, or never)."""
    out = tmp_path / "diag.json"
    _run([*DIAGNOSE, "labels", str(tiny_dataset), "--out", str(out)], tmp_path / "d.log")
    report = json.loads(out.read_text())
    rows = {r["subset"]: r for r in report["label_noise"]}
    assert set(rows) == {"clean", "all"}  # generated without DART
    assert rows["clean"]["frames"] == rows["all"]["frames"] > 0
    rule = report["grasp_rule"]
    episodes = json.loads((tiny_dataset / "meta" / "info.json").read_text())["total_episodes"]
    assert rule["episodes"] == len(rule["offsets"]) == episodes  # every kept (successful) episode closes
    shares = rule["never_fires"] + rule["fires_more_than_2_frames_early"] + rule["fires_within_2_frames"]
    assert shares == pytest.approx(1.0)
    assert all(o is None or o <= 0 for o in rule["offsets"])


def test_action_predictability_given_the_grasp_reads_a_generated_dataset(tiny_dataset, tmp_path):
    """genh2r-diagnose predictability --inputs grasp: at each episode's first close the grasp it is given
    is the TCP itself (the identity), and the fit reports finite errors."""
    import numpy as np
    import torch

    from genh2r_plugin.diagnostics import predictability as script
    from genh2r_plugin.diagnostics.dataset import read_frames
    from genh2r_plugin.motion import pose_to_matrix

    d = read_frames([tiny_dataset], script.COLUMNS)
    state, env = (
        torch.from_numpy(d["observation.state"]),
        torch.from_numpy(d["observation.environment_state"]),
    )
    action, episode = torch.from_numpy(d["action"]), torch.from_numpy(d["episode"])
    grasp = script._grasp_in_tcp(pose_to_matrix(state[:, -7:]), pose_to_matrix(env[:, :7]), action, episode)
    closes = [int(torch.nonzero((episode == e) & (action[:, 6] < 0))[0, 0]) for e in episode.unique()]
    assert len(closes) == int(episode.max()) + 1  # every kept episode closes
    identity = torch.eye(4)[:3].flatten()
    assert torch.allclose(grasp[closes], identity.expand(len(closes), -1), atol=1e-4)

    out = tmp_path / "pred.json"
    _run(
        [*DIAGNOSE, "predictability", str(tiny_dataset), "--inputs", "grasp", "--fractions", "1",
         "--steps", "50", "--out", str(out)],
        tmp_path / "p.log",
    )  # fmt: skip
    report = json.loads(out.read_text())
    assert report["inputs"] == "grasp" and len(report["rows"]) == 1
    assert all(np.isfinite(report["rows"][0][k]) for k in ("mlp_val", "mlp_train", "mean_val"))
