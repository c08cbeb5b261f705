"""genh2r-dagger: its recipe, the policy-driven rounds it appends, and the whole loop with real processes."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace

import numpy as np
import pytest
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from genh2r_plugin.dagger import DaggerRecipe, DaggerRound, DaggerRun, PolicyDriverSpec, TrainSettings
from genh2r_plugin.demos.generate import GenerateConfig, generate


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


def test_the_shipped_recipes_load():
    from pathlib import Path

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
    card = (tmp_path / "a" / "ds" / "README.md").read_text()
    assert "round 1: scenes 1..1" in card and "probability 0.5" in card


@pytest.mark.slow
def test_the_dagger_loop_runs_trains_evaluates_and_resumes(tmp_path):
    """Round 0 (expert), one driven round, each trained with lerobot-train and evaluated with lerobot-eval
    (real processes); run again, nothing is redone; a changed recipe is refused."""
    recipe = DaggerRecipe(
        expert_scenes=2,
        rounds=(DaggerRound(scenes=1, beta=0.5, steps=2),),
        train=TrainSettings(batch_size=4, first_steps=2, num_workers=0),
        eval_scenes=1,
        workers=1,
    )
    run = DaggerRun(recipe, tmp_path / "run")
    curve = run.run()
    assert [p["round"] for p in curve] == [0, 1]
    assert (tmp_path / "run" / "curve.png").exists()
    stages = json.loads((tmp_path / "run" / "dagger_state.json").read_text())["stages"]
    assert set(stages) == {f"{s}_round_{k}" for s in ("data", "train", "eval") for k in (0, 1)}
    again = DaggerRun(recipe, tmp_path / "run")
    again.run()
    assert again.state["stages"] == stages  # every stage was found done
    with pytest.raises(ValueError, match="recipe differs"):
        DaggerRun(replace(recipe, seed=1), tmp_path / "run")


def test_a_recorded_recipe_is_recognised_and_a_changed_one_refused(tmp_path):
    recipe = DaggerRecipe(expert_scenes=2, rounds=(DaggerRound(scenes=1, beta=0.5, steps=2),))
    DaggerRun(recipe, tmp_path / "run")._save()
    # tuples come back from JSON as lists
    assert DaggerRun(recipe, tmp_path / "run").state["recipe"] == recipe.to_dict()
    with pytest.raises(ValueError, match="recipe differs"):
        DaggerRun(replace(recipe, rounds=(DaggerRound(scenes=2, beta=0.5, steps=2),)), tmp_path / "run")
