"""genh2r-generate: parallel workers, one writer, resumable, clear errors on bad options."""

from __future__ import annotations

import contextlib
import json
import os
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from genh2r_plugin.demos import EXPERT_VERSION
from genh2r_plugin.demos.card import EPISODES_FILE, push_dataset, scene_ranges
from genh2r_plugin.demos.generate import (
    Dart,
    ExpertVersionError,
    GenerateConfig,
    RecipeMismatchError,
    dart_for_scene,
    generate,
    run_episode,
    sidecar,
)
from genh2r_plugin.demos.writer import WRIST_IMAGE_KEY, episode_and_scene_indices
from genh2r_plugin.lerobot_env import GenH2RGymEnv
from genh2r_plugin.sim.render_check import has_render_device


def _scenes(root) -> list[int]:
    ds = LeRobotDataset(root.name, root=root)
    return sorted(int(x) for x in np.unique(episode_and_scene_indices(ds)[1]))


@pytest.mark.slow
def test_generate_two_workers_then_resume_without_duplicates(tmp_path):
    root = tmp_path / "scripted"
    first = generate(
        GenerateConfig(
            "simple_test",
            "scripted",
            num_scenes=4,
            start=3,
            workers=2,
            root=root,
            repo_id="local/scripted",
            checkpoint_every=1,
        )
    )
    assert first["scenes"] == 4
    kept_first = _scenes(root)
    assert kept_first == [4]  # simple_test 3..6: the scripted reference succeeds on scene 4 only
    # a second run over a larger range runs only the new scenes, through a local Ray cluster
    second = generate(
        GenerateConfig(
            "simple_test",
            "scripted",
            num_scenes=8,
            start=3,
            workers=1,
            root=root,
            repo_id="local/scripted",
            ray_address="local",
        )
    )
    state = json.loads((sidecar(root) / "generation_state.json").read_text())
    assert sorted(int(k) for k in state["attempts"]) == list(range(3, 11))
    kept = _scenes(root)
    assert kept == sorted(set(kept)) and set(kept_first) <= set(kept) and 10 in kept
    ds = LeRobotDataset("local/scripted", root=root)
    assert ds.num_episodes == len(kept) == second["kept_episodes"]
    assert second["metrics"]["counts"]["success"] == len(kept)
    assert "scenes\n  3..10, objects: procedural" in (root / "README.md").read_text()  # both runs
    # a resume with another recipe would mix two kinds of episode: a clear error, nothing lost
    other = GenerateConfig("simple_test", "scripted", 9, root=root, repo_id="local/scripted", num_points=512)
    with pytest.raises(RecipeMismatchError, match=r"generation_state.json: config.num_points is '1024'"):
        generate(other)
    assert LeRobotDataset("local/scripted", root=root).num_episodes == len(kept)
    # episodes of other experts are never added to it: a clear error, and nothing written is lost
    assert state["expert_version"] == second["expert_version"] == EXPERT_VERSION
    state["expert_version"] = EXPERT_VERSION - 1
    (sidecar(root) / "generation_state.json").write_text(json.dumps(state))
    cfg = GenerateConfig(
        "simple_test", "scripted", num_scenes=9, start=3, root=root, repo_id="local/scripted"
    )
    with pytest.raises(
        ExpertVersionError,
        match=rf"generation_state.json: expert_version is {EXPERT_VERSION - 1}, .* new --root",
    ):
        generate(cfg)
    assert LeRobotDataset("local/scripted", root=root).num_episodes == len(kept)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--split", "nope"], "unknown split 'nope'"),
        (["--planner", "magic"], "unknown planner 'magic'"),
        (["--num-scenes", "-3"], "--num-scenes must be >= 1"),
        (["--start", "200"], "out of range"),
        (["--workers", "0"], "--workers must be >= 1"),
        (["--camera", "lidar"], "unknown camera 'lidar'"),
        (["--dart-fraction", "1.5"], "--dart-fraction must be in [0, 1]"),
        (["--wrist-rgb", "64"], "--wrist-rgb needs --camera sapien (got 'raycast')"),
        (["--wrist-rgb", "8", "--camera", "sapien"], "--wrist-rgb must be 0 (no images) or 16..1024"),
        (["--label-lead", "2"], "--label-lead 2 needs --labels replan"),
        (["--label-lead", "0", "--labels", "replan", "--planner", "landmark"], "--label-lead must be >= 1"),
        (["--label-reach", "straight"], "--label-reach straight needs --labels replan"),
        (["--label-reach", "curved"], "unknown --label-reach 'curved'"),
        (["--grasp-choice", "sticky"], "unknown --grasp-choice 'sticky'"),
        (["--no-carry-guard", None], "--no-carry-guard needs a planner"),  # None: a flag without a value
        (["--hand-margin", "0.01"], "--hand-margin needs a planner"),
        (["--planner", "landmark", "--hand-margin", "-0.01"], "--hand-margin must be in [0, 0.05]"),
        (["--planner", "landmark", "--hand-check", "mesh"], "unknown --hand-check 'mesh'"),
        (["--hand-check", "collision"], "--hand-check needs a planner"),
        (["--object-source", "no_such_folder"], "object_source='no_such_folder' is not a folder"),
    ],
)
def test_bad_options_fail_before_any_work(tmp_path, capsys, args, message):
    base = {
        "--split": "simple_test",
        "--planner": "scripted",
        "--num-scenes": "2",
        "--root": str(tmp_path / "d"),
        "--repo-id": "local/d",
    }
    for flag, value in zip(args[::2], args[1::2]):
        base[flag] = value
    argv = [x for kv in base.items() for x in kv if x is not None]
    from genh2r_plugin.demos.generate import main

    with pytest.raises(SystemExit) as exit_:
        main(argv)
    assert exit_.value.code == 2 and message in capsys.readouterr().err
    assert not (tmp_path / "d").exists()


def test_the_card_gives_the_label_lead_and_the_users_mesh_folder():
    from genh2r_plugin.demos.card import card_kwargs

    config = {"split": "simple_train", "planner": "landmark", "num_scenes": 4, "start": 0, "workers": 2,
              "repo_id": "local/x", "labels": "replan", "label_lead": "2",
              "object_source": "None"}  # fmt: skip
    text = card_kwargs(config, {})["dataset_description"]
    assert "--labels replan --label-lead 2" in text and "waypoint 2" in text
    straight = card_kwargs({**config, "label_reach": "straight"}, {})["dataset_description"]
    assert "--label-reach straight" in straight and "straight toward the grasp's stand-off" in straight
    clear = card_kwargs({**config, "label_reach": "clear"}, {})["dataset_description"]
    assert "--label-reach clear" in clear and "deflected smoothly around the person's hand" in clear
    along = card_kwargs({**config, "label_reach": "along"}, {})["dataset_description"]
    assert "--label-reach along" in along and "turning in proportion to the step" in along
    assert "--object-source" not in text and "procedural objects" in text
    # the grasp rule is always named (the default changed in experts version 7); a dataset made before the
    # field had the nearest rule
    assert "--grasp-choice nearest" in text
    steady = card_kwargs({**config, "grasp_choice": "steady"}, {})["dataset_description"]
    assert "--grasp-choice steady" in steady and "rarely changes between neighbouring states" in steady
    # the carry guard and the hand check are always named (their defaults changed in experts version 8); a
    # dataset made before either field had neither
    assert "--grasp-choice nearest --no-carry-guard" in text and "backs away" not in text
    guarded = card_kwargs({**config, "carry_guard": "True"}, {})["dataset_description"]
    assert "--grasp-choice nearest --carry-guard" in guarded and "backs away, gripper closed" in guarded
    margin = card_kwargs({**config, "hand_margin": "0.012"}, {})["dataset_description"]
    assert (
        "--grasp-choice nearest --no-carry-guard --hand-margin 0.012" in margin
        and "keeps 12 mm from the person's hand" in margin
    )
    assert "--hand-margin" not in card_kwargs({**config, "hand_margin": "0.0"}, {})["dataset_description"]
    checked = card_kwargs({**config, "hand_check": "collision"}, {})["dataset_description"]
    assert "--hand-check collision" in checked and "the gripper's collision shapes too" in checked
    assert "--hand-check points" in text and "collision shapes" not in text  # made before the field
    prefer = card_kwargs({**config, "hand_check": "prefer"}, {})["dataset_description"]
    assert "--hand-check prefer" in prefer and "where one is reachable" in prefer
    record = {"folder": "my", "meshes": 3, "skipped": [{"path": "my/x.obj", "reason": "empty file"}]}
    text = card_kwargs({**config, "object_source": "my", "object_source_record": record}, {})
    assert "--object-source my" in text["dataset_description"]
    assert "3 usable; 1 skipped: `my/x.obj` (empty file)" in text["dataset_description"]


def test_every_option_of_a_run_reaches_the_episode_workers():
    """A worker is sent ``run_episode``'s keyword arguments, all of them, from the run's config: an option
    added to GenerateConfig and run_episode but not passed would silently run the default expert."""
    import inspect

    from genh2r_plugin.demos.generate import GenerateConfig, _episode_kwargs, run_episode

    cfg = GenerateConfig(
        "simple_train",
        "landmark",
        2,
        Path("r"),
        "local/r",
        carry_guard=True,
        hand_margin=0.012,
        hand_check="collision",
        label_lead=2,
    )
    kwargs = _episode_kwargs(cfg, 7)
    assert list(kwargs) == list(inspect.signature(run_episode).parameters)
    assert (kwargs["index"], kwargs["carry_guard"], kwargs["label_lead"]) == (7, True, 2)
    assert kwargs["hand_margin"] == 0.012 and kwargs["hand_check"] == "collision"
    assert kwargs["grasp_choice"] == cfg.grasp_choice and kwargs["label_reach"] == "along"


def test_scene_ranges_name_every_attempted_scene_once():
    assert scene_ranges([8, 0, 1, 2, 7, 2]) == "0..2, 7..8"
    assert scene_ranges([5]) == "5..5"


def test_dart_noise_perturbs_the_executed_actions_and_records_the_expert_labels():
    cfg = GenerateConfig("simple_test", "scripted", 144, root=None, repo_id="x", dart_fraction=0.5)
    picks = [dart_for_scene(cfg, i) for i in range(144)]
    assert picks == [dart_for_scene(cfg, i) for i in range(144)]  # a pure function of (split, index)
    assert 0.35 < sum(p is not None for p in picks) / 144 < 0.65
    assert dart_for_scene(GenerateConfig("simple_test", "scripted", 1, root=None, repo_id="x"), 0) is None
    dart = Dart(steps=30, translation=0.04, rotation=0.2, seed=7)
    clean = run_episode("simple_test", 4, "scripted", "raycast", 1024)
    noisy = run_episode("simple_test", 4, "scripted", "raycast", 1024, dart)
    again = run_episode("simple_test", 4, "scripted", "raycast", 1024, dart)
    assert noisy.dart and not clean.dart
    labels = [np.asarray(f["action"]) for f in noisy.frames]
    assert all(np.array_equal(a, np.asarray(b["action"])) for a, b in zip(labels, again.frames, strict=True))
    assert np.array_equal(labels[0], np.asarray(clean.frames[0]["action"]))  # same state, same expert label
    # the noise moved the robot: later observations differ from the clean run
    states = lambda rec: np.stack([f["observation.state"] for f in rec.frames[:10]])  # noqa: E731
    assert np.abs(states(noisy) - states(clean)).max() > 1e-3
    assert all(np.abs(a[:6]).max() <= 0.6 for a in labels)  # labels are the expert's bounded actions


def test_dataset_card_episode_metadata_and_push_to_hub_up_to_the_network(tmp_path, monkeypatch):
    import huggingface_hub
    import lerobot.datasets.lerobot_dataset as lerobot_dataset

    root = tmp_path / "card"
    report = generate(
        GenerateConfig("simple_test", "scripted", 1, start=4, root=root, repo_id="me/genh2r_card")
    )
    card = (root / "README.md").read_text()
    assert "genh2r-generate --split simple_test --planner scripted --num-scenes 1 --start 4" in card
    assert report["summary"] in card and "observation.pointcloud" in card
    episodes = json.loads((root / "meta" / EPISODES_FILE).read_text())
    assert episodes == [
        {
            "episode_index": 0,
            "split": "simple_test",
            "scene_index": 4,
            "planner": "scripted",
            "outcome": "success",
            "time": episodes[0]["time"],
            "dart": False,
        }
    ]
    calls = []

    class FakeApi:  # stands in for the Hub: every call is recorded, nothing leaves the machine
        def __getattr__(self, name):
            return lambda *a, **k: calls.append((name, a, k))

    monkeypatch.setattr(lerobot_dataset, "HfApi", FakeApi)
    monkeypatch.setattr(
        huggingface_hub.DatasetCard, "push_to_hub", lambda self, **k: calls.append(("card", self, k))
    )
    push_dataset(
        root,
        "me/genh2r_card",
        json.loads((sidecar(root) / "generation_state.json").read_text())["config"],
        report,
    )
    names = [c[0] for c in calls]
    assert names[:2] == ["create_repo", "upload_folder"]
    upload = calls[1][2]
    assert upload["repo_id"] == "me/genh2r_card" and upload["repo_type"] == "dataset"
    assert upload["folder_path"] == root
    pushed_card = next(c[1] for c in calls if c[0] == "card")
    assert "planner scripted" in str(pushed_card) and "genh2r" in pushed_card.data.tags
    assert LeRobotDataset("me/genh2r_card", root=root).num_episodes == 1


@pytest.mark.slow  # a minute or more: the full suite runs it (README), the inner loop not
def test_generating_the_same_scenes_twice_gives_identical_frames(tmp_path):
    """Whatever ran before in the process (here: other scenes first in one run), the dataset is the same."""
    a = tmp_path / "a"
    b = tmp_path / "b"
    generate(
        GenerateConfig("simple_test", "scripted", 2, start=4, root=a, repo_id="local/a", keep_failures=True)
    )
    generate(
        GenerateConfig("simple_test", "scripted", 4, start=2, root=b, repo_id="local/b", keep_failures=True)
    )
    da, db = LeRobotDataset("local/a", root=a), LeRobotDataset("local/b", root=b)
    sa = episode_and_scene_indices(da)[1]
    sb = episode_and_scene_indices(db)[1]
    for key in ("action", "observation.state", "observation.pointcloud", "future_object_poses"):
        xa = np.stack([np.asarray(x) for x in da.hf_dataset[key]])
        xb = np.stack([np.asarray(x) for x in db.hf_dataset[key]])
        for scene in (4, 5):
            assert np.array_equal(xa[sa == scene], xb[sb == scene]), (key, scene)


def test_the_sapien_camera_is_refused_before_any_work_where_it_cannot_render(tmp_path, monkeypatch):
    import genh2r_plugin.sim.render_check as render_check

    monkeypatch.setattr(render_check, "has_render_device", lambda: False)
    cfg = GenerateConfig(
        "simple_test", "scripted", 1, root=tmp_path / "d", repo_id="local/d", camera="sapien"
    )
    with pytest.raises(ValueError, match="camera 'sapien' needs a Vulkan render device"):
        generate(cfg)
    assert not (tmp_path / "d").exists()


@pytest.mark.skipif(
    not has_render_device(), reason="SAPIEN finds no Vulkan render device (run scripts/setup.sh)"
)
@pytest.mark.slow  # a minute or more: the full suite runs it (README), the inner loop not
def test_wrist_images_are_stored_as_the_eval_env_gives_them(tmp_path):
    """``--wrist-rgb``: each frame holds the wrist camera's image, the one ``lerobot-eval
    --env.wrist_pixels=true`` gives a policy at the same state, under the same key."""
    root = tmp_path / "rgb"
    cfg = GenerateConfig(
        "simple_test", "scripted", 1, start=4, root=root, repo_id="local/rgb", camera="sapien", wrist_rgb=32
    )
    generate(cfg)
    ds = LeRobotDataset("local/rgb", root=root)
    assert ds.meta.features[WRIST_IMAGE_KEY]["dtype"] == "image"
    first, last = ds[0][WRIST_IMAGE_KEY], ds[ds.num_frames - 1][WRIST_IMAGE_KEY]
    assert first.shape == (3, 32, 32) and float(first.std()) > 0.05  # a rendered view, not a blank frame
    assert float((first - last).abs().mean()) > 0.02  # the camera moved with the hand

    env = GenH2RGymEnv("simple_test", [4], wrist_pixels=True, wrist_size=32)
    obs, _ = env.reset(seed=1000)
    pixels = torch.from_numpy(obs["pixels"]["wrist"]).permute(2, 0, 1).float() / 255
    env.close()
    assert float((pixels - first).abs().max()) < 1e-6
    assert "--wrist-rgb 32" in (root / "README.md").read_text()


def test_the_experts_execute_their_along_labels_by_default_and_the_card_says_so():
    """Since experts version 5: a planner executes its state-based labels (version 7: along) unless told
    ``--no-act-by-label`` (version 4's planning expert); the scripted reference has no label. The resolved
    options are what is recorded, and the card names them, so its command reproduces the dataset whatever
    the defaults become; a run recorded before the options existed read as version 4's."""
    from genh2r_plugin.demos.card import card_kwargs
    from genh2r_plugin.demos.generate import RECORDED_BEFORE_FIELD, GenerateConfig

    def cfg(planner: str = "landmark", **kw) -> GenerateConfig:
        return GenerateConfig("simple_train", planner, 1, Path("r"), "local/r", **kw)

    assert (cfg().act_by_label, cfg().label_reach, cfg().grasp_choice) == (True, "along", "steady")
    assert (cfg("scripted").act_by_label, cfg("scripted").label_reach) == (False, "path")
    assert (cfg(act_by_label=False).act_by_label, cfg(act_by_label=False).label_reach) == (False, "path")
    assert cfg(act_by_label=False, labels="replan").label_reach == "along"
    config = {"split": "simple_train", "planner": "landmark", "num_scenes": 4, "start": 0, "workers": 1,
              "repo_id": "local/x", "act_by_label": "True", "label_reach": "straight"}  # fmt: skip
    text = card_kwargs(config, {})["dataset_description"]
    assert "--label-reach straight --act-by-label" in text and "its state-based label" in text
    planning = card_kwargs({**config, "act_by_label": "False", "label_reach": "path"}, {})
    assert "--no-act-by-label" in planning["dataset_description"]
    assert "from its current plan" in planning["dataset_description"]
    assert RECORDED_BEFORE_FIELD == {
        "label_reach": "path",
        "act_by_label": False,
        "carry_guard": False,
        "hand_check": "points",
    }


def test_replan_labels_are_recorded_beside_what_was_executed(tmp_path):
    """``--labels replan``: the action column is the state-based label, ``executed_action`` what the
    (DART-perturbed) expert did, ``dagger_round`` 0; the card names the labels."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from genh2r_plugin.demos.generate import GenerateConfig, generate

    root = tmp_path / "ds"
    cfg = GenerateConfig(
        "simple_train",
        "landmark",
        2,
        root,
        "local/replan",
        labels="replan",
        dart_fraction=1.0,
        keep_failures=True,
    )
    generate(cfg)
    ds = LeRobotDataset("local/replan", root=root)
    cols = ds.hf_dataset.select_columns(["action", "executed_action", "dagger_round"]).with_format("numpy")[:]
    assert (cols["dagger_round"] == 0).all()
    reach = cols["action"][:, 6] > 0
    assert np.abs(cols["action"][reach] - cols["executed_action"][reach]).max() > 0.01  # DART, corrected
    assert "--labels replan" in (root / "README.md").read_text()
    with pytest.raises(ValueError, match="labels"):
        GenerateConfig("simple_train", "landmark", 1, root, "x", labels="oracle").validate()


def test_an_expert_acting_by_its_straight_labels_executes_what_it_labels(tmp_path):
    """``--act-by-label --label-reach straight --labels replan``: before the close every executed action
    is the frame's label (no DART here), the reach steps are at most 3 cm, and the card says so."""
    from genh2r_plugin.demos.generate import GenerateConfig, generate
    from genh2r_plugin.diagnostics.dataset import read_frames

    root = tmp_path / "ds"
    cfg = GenerateConfig("simple_train", "landmark", 1, root, "local/a", labels="replan", keep_failures=True,
                         label_reach="straight", act_by_label=True)  # fmt: skip
    generate(cfg)
    frames = read_frames(root, ["action", "executed_action"])
    reach = frames["action"][:, 6] > 0
    assert reach.sum() > 5
    np.testing.assert_array_equal(frames["action"][reach], frames["executed_action"][reach])
    assert np.linalg.norm(frames["action"][reach, :3], axis=1).max() <= 0.03 + 1e-6
    card = (root / "README.md").read_text()
    assert "--label-reach straight --act-by-label" in card and "executes its state-based label" in card
    with pytest.raises(ValueError, match="--act-by-label needs a planner"):
        replace(cfg, planner="scripted", labels="plan", label_reach="path").validate()


def test_state_based_labels_of_another_labeller_version_are_not_mixed_in(tmp_path):
    from genh2r_plugin.demos.generate import ExpertVersionError, GenerateConfig, generate, sidecar

    root = tmp_path / "ds"
    cfg = GenerateConfig("simple_train", "landmark", 1, root, "local/v", labels="replan", keep_failures=True)
    generate(cfg)
    path = sidecar(root) / "generation_state.json"
    with pytest.raises(RecipeMismatchError, match="config.label_lead is '1' .* got '2'"):
        generate(replace(cfg, num_scenes=2, label_lead=2))  # labels placed elsewhere: not mixed in either
    state = json.loads(path.read_text())
    state["label_version"] = 1
    path.write_text(json.dumps(state))
    with pytest.raises(ExpertVersionError, match="label_version is 1"):
        generate(replace(cfg, num_scenes=2))
    with pytest.raises(ValueError, match="not 'scripted'"):
        replace(cfg, planner="scripted").validate()


def test_a_recipe_file_gives_the_options_and_the_command_line_overrides_it(tmp_path, capsys):
    from genh2r_plugin.demos.generate import main, read_recipe

    recipe = tmp_path / "recipe.json"
    recipe.write_text(json.dumps({"description": "d", "split": "simple_test", "planner": "scripted",
                                  "dart_fraction": 0.5, "keep_failures": True, "num_scenes": 1}))  # fmt: skip
    root = tmp_path / "ds"
    main(["--recipe", str(recipe), "--dart-fraction", "0", "--root", str(root), "--repo-id", "local/r"])
    recorded = json.loads((sidecar(root) / "generation_state.json").read_text())["config"]
    assert (recorded["split"], recorded["planner"]) == ("simple_test", "scripted")
    assert float(recorded["dart_fraction"]) == 0.0  # the command line over the file
    assert recorded["keep_failures"] in (True, "True")
    for shipped in (Path(__file__).parents[1] / "datasets").glob("*_*.json"):
        if not shipped.name.startswith("dagger_"):  # DAgger recipes: test_dagger reads them
            assert read_recipe(shipped)["split"]  # every shipped dataset recipe reads
    recipe.write_text(json.dumps({"split": "simple_test", "planer": "landmark"}))
    with pytest.raises(SystemExit):
        main(["--recipe", str(recipe), "--num-scenes", "1", "--root", str(root), "--repo-id", "x"])
    assert "recipe.json: unknown field ['planer']" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--split", "simple_test", "--num-scenes", "1", "--root", str(root), "--repo-id", "x"])
    assert "--planner is required" in capsys.readouterr().err


def _threads_around_a_decomposition(cache: str) -> tuple[int, int]:
    """(threads before, after) CoACD decomposes an L-shaped solid with an empty collision cache."""
    import trimesh

    from genh2r_plugin.scenes.objects.collision import convex_parts

    os.environ["GENH2R_CACHE"] = cache
    before = len(os.listdir("/proc/self/task"))
    solid = trimesh.util.concatenate(
        [trimesh.creation.box([0.1, 0.02, 0.02]), trimesh.creation.box([0.02, 0.1, 0.02])]
    )
    convex_parts(solid, convex=False)
    return before, len(os.listdir("/proc/self/task"))


@pytest.mark.slow  # two spawned workers, each importing SAPIEN and ManiSkill
@pytest.mark.skipif(not Path("/proc/self/task").exists() or os.cpu_count() < 2, reason="Linux, 2+ cores")
def test_a_generation_worker_decomposes_meshes_on_one_thread(tmp_path):
    """Each of --workers shares the cores with the others: CoACD's OpenMP must not start a thread per
    core in each of them (the workers start with OMP_NUM_THREADS=1 unless the user set it)."""
    import multiprocessing as mp

    from genh2r_plugin.demos.generate import one_thread_per_worker

    def threads(pool_env) -> int:
        with pool_env:
            pool = mp.get_context("spawn").Pool(1)
        with pool:
            before, after = pool.apply(_threads_around_a_decomposition, (str(tmp_path / str(id(pool))),))
        return after - before

    if "OMP_NUM_THREADS" in os.environ:
        pytest.skip("OMP_NUM_THREADS is set here: the workers keep the user's value")
    assert threads(one_thread_per_worker()) < threads(contextlib.nullcontext())
    assert "OMP_NUM_THREADS" not in os.environ


def _built_env_keys(_=None) -> list:
    from genh2r_plugin.demos.generate import _WORKER_ENV

    return list(_WORKER_ENV)


@pytest.mark.slow  # two spawned workers, each importing SAPIEN and ManiSkill and building its env
def test_the_workers_build_their_env_as_they_start_the_one_each_episode_uses(tmp_path):
    """The pool starts before the main process imports LeRobot, and each worker builds its env in the
    initializer, so the workers' start-up overlaps the main process's: the env it built must be the one
    ``run_episode`` looks up for the run's scenes, or every worker would build a second one."""
    from dataclasses import fields as dataclass_fields

    from genh2r_plugin.demos.generate import WorkerEnvKey, _episode_kwargs, start_workers

    cfg = GenerateConfig("simple_test", "scripted", 2, tmp_path / "r", "local/r", workers=2, start=5)
    kwargs = _episode_kwargs(cfg, 6)  # any scene's: the key holds no per-scene field
    episode_key = WorkerEnvKey(**{f.name: kwargs[f.name] for f in dataclass_fields(WorkerEnvKey)})
    with start_workers(cfg) as pool:
        assert pool.apply(_built_env_keys) == [episode_key]
    assert start_workers(replace(cfg, workers=1)) is None


def test_a_worker_closes_its_env_when_the_next_episode_needs_another(monkeypatch):
    import gymnasium

    from genh2r_plugin.demos import generate
    from genh2r_plugin.demos.generate import WorkerEnvKey, worker_env

    class Env:
        closed = False

        def close(self):
            self.closed = True

    monkeypatch.setattr(gymnasium, "make", lambda *args, **kwargs: Env())
    monkeypatch.setattr(generate, "_WORKER_ENV", {})
    first = worker_env(WorkerEnvKey("simple_test", "raycast", 1024))
    assert worker_env(WorkerEnvKey("simple_test", "raycast", 1024)) is first and not first.closed
    second = worker_env(WorkerEnvKey("t0_test", "raycast", 1024))
    assert first.closed and not second.closed and list(generate._WORKER_ENV.values()) == [second]


def test_an_env_that_fails_to_build_at_a_workers_start_is_left_to_the_first_episode(tmp_path):
    """A pool initializer that raises makes the pool restart its workers forever: the warm-up swallows the
    error, builds nothing, and the first episode raises it with its own message."""
    from genh2r_plugin.demos.generate import _WORKER_ENV, WorkerEnvKey, _warm_worker
    from genh2r_plugin.scenes.objects.user_meshes import MeshFolderError

    _warm_worker(WorkerEnvKey("simple_test", "raycast", 1024, object_source=str(tmp_path / "missing")))
    assert not _WORKER_ENV
    with pytest.raises(MeshFolderError, match="missing'? is not a folder"):
        run_episode("simple_test", 0, "scripted", "raycast", 1024, object_source=str(tmp_path / "missing"))


def test_goal_labels_are_recorded_and_the_labels_step_toward_them(tmp_path):
    """On real SAPIEN episodes (DART on, so off-path states too), the label of nearly every frame with an
    aimed grasp is ``goal_step`` toward that grasp as the frame records it; frames after the close have
    none; the same grasp on the object now stays put on the object, where the aim (on the forecast pose)
    moves with the person; the card names the option."""
    from genh2r_plugin.constants import EXPERT_GRASP, EXPERT_GRASP_NOW, EXPERT_GRASP_VALID
    from genh2r_plugin.demos.planners import PlannerConfig, goal_step
    from genh2r_plugin.diagnostics.dataset import read_frames
    from genh2r_plugin.motion import pose_to_matrix

    root = tmp_path / "ds"
    cfg = GenerateConfig("simple_train", "landmark", 2, root, "local/goal", labels="replan",
                         dart_fraction=1.0, keep_failures=True, goal_labels=True)  # fmt: skip
    generate(cfg)
    columns = ["action", "observation.state", "observation.environment_state", "episode_index"]
    frames = read_frames(root, [*columns, EXPERT_GRASP, EXPERT_GRASP_NOW, EXPERT_GRASP_VALID])
    valid = frames[EXPERT_GRASP_VALID].reshape(-1) > 0
    open_gripper = frames["action"][:, 6] > 0
    assert valid.sum() > 20 and not (valid & ~open_gripper).any()

    def poses(rows: np.ndarray) -> np.ndarray:
        return pose_to_matrix(torch.from_numpy(np.asarray(rows, np.float64))).numpy()

    planner = PlannerConfig()
    stepped = np.stack([goal_step(np.eye(4), g, planner) for g in poses(frames[EXPERT_GRASP][valid])])
    same = np.abs(stepped[:, :6] - frames["action"][valid, :6]).max(-1) < 1e-4
    assert same.mean() > 0.9  # the rest: the hand guard's back-away steps, the forecast pose's corridor
    # each grasp in the object's frame of the frame: the one on the object now barely moves in an episode
    tcp = poses(frames["observation.state"][valid, 9:16])
    obj = poses(frames["observation.environment_state"][valid, :7])
    spread = {}
    for name in (EXPERT_GRASP, EXPERT_GRASP_NOW):
        on_object = (np.linalg.inv(obj) @ tcp @ poses(frames[name][valid]))[:, :3, 3]
        episode = frames["episode_index"].reshape(-1)[valid]
        offsets = [
            on_object[episode == e] - np.median(on_object[episode == e], 0) for e in np.unique(episode)
        ]
        spread[name] = np.mean([np.median(np.linalg.norm(o, axis=1)) for o in offsets])
    assert spread[EXPERT_GRASP_NOW] < 0.5 * spread[EXPERT_GRASP]
    assert "--goal-labels" in (root / "README.md").read_text()
    with pytest.raises(ValueError, match="--goal-labels needs --labels replan"):
        GenerateConfig("simple_train", "landmark", 1, root, "x", goal_labels=True).validate()
