"""genh2r-reproduce: stages run once, resume after an interruption, and fail loudly with their log."""

from __future__ import annotations

import dataclasses
import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

from genh2r_plugin.policies.genh2r.imitation_error import RESULT_VERSION
from genh2r_plugin.reproduce import SCALES, Pipeline, Scale, plan_runs, write_results


def test_stages_run_once_and_resume(tmp_path):
    p = Pipeline(tmp_path, workers=1, device="cpu", ray_address=None)
    counter = tmp_path / "count.txt"
    cmd = [
        sys.executable,
        "-c",
        f"import pathlib; f = pathlib.Path({str(counter)!r}); "
        "f.write_text(str(int(f.read_text() if f.exists() else 0) + 1))",
    ]
    p.stage("count", cmd)
    p.stage("count", cmd)  # done before: skipped
    assert counter.read_text() == "1"
    assert (tmp_path / "stages" / "count.json").exists() and (tmp_path / "logs" / "count.log").exists()
    with pytest.raises(RuntimeError, match=r"stage broken failed \(exit 3\); see .*broken.log"):
        p.stage("broken", [sys.executable, "-c", "print('boom'); raise SystemExit(3)"])
    assert "boom" in (tmp_path / "logs" / "broken.log").read_text()
    assert not (tmp_path / "stages" / "broken.json").exists()  # a failed stage runs again next time


def test_a_stage_runs_again_when_its_settings_change_not_its_paths(tmp_path):
    p = Pipeline(tmp_path, workers=1, device="cpu", ray_address=None)
    counter = tmp_path / "count.txt"
    script = (
        f"import pathlib; f = pathlib.Path({str(counter)!r}); "
        "f.write_text(str(int(f.read_text() if f.exists() else 0) + 1))"
    )
    cmd = [sys.executable, "-c", script, "--steps=300", f"--output_dir={tmp_path}/a", "--root", "x"]
    p.stage("train", cmd)
    moved = [sys.executable, "-c", script, "--steps=300", "--output_dir=elsewhere/a", "--root", "y"]
    assert p.unchanged("train", moved)  # another machine's paths: the same stage
    assert p.unchanged("train", [*moved, "--dataset.repo_id=local/b"])  # a local dataset's name: a path
    assert not p.unchanged("train", [*moved, "--dataset.repo_id=lerobot/pusht"])  # a Hub dataset
    p.stage("train", moved)
    assert counter.read_text() == "1"
    changed = [sys.executable, "-c", script, "--steps=600", f"--output_dir={tmp_path}/a", "--root", "x"]
    assert not p.unchanged("train", changed)
    p.stage("train", changed)
    assert counter.read_text() == "2"
    assert "--steps=600" in json.loads((tmp_path / "stages" / "train.json").read_text())["command"]


def test_scales_are_ordered():
    sizes = [SCALES[k].demo_scenes for k in ("tiny", "small", "medium", "paper")]
    assert sizes == sorted(sizes) and SCALES["paper"].demo_scenes == 1_000_000
    assert len(SCALES["small"].seeds) == 3 and SCALES["small"].ablations and SCALES["small"].data_fraction


def test_runs_put_one_seed_of_every_row_first():
    runs = plan_runs(SCALES["small"])
    names = [r.name for r in runs]
    assert len(names) == len(set(names))
    first_other_seed = next(i for i, r in enumerate(runs) if r.seed != 1000)
    assert {r.table for r in runs[:first_other_seed]} == {"main", "ablation", "endpoints", "data"}
    assert all(r.table == "main" for r in runs[first_other_seed:])
    # simple trajectories are one segment: no endpoints to leave out there, so small's w/o-endpoints row is
    # a pair of its own, both trained on t0_train and evaluated on t0_test; at medium it is an ablation row
    pair = [r for r in runs if r.table == "endpoints"]
    assert [r.demos for r in pair] == ["landmark", "landmark_no_endpoints"]
    assert {(r.demo_split, r.eval_split, r.seed) for r in pair} == {("t0_train", "t0_test", 1000)}
    assert all(r.demo_split is None for r in runs if r.table != "endpoints")
    medium = [r for r in plan_runs(SCALES["medium"]) if r.demos == "landmark_no_endpoints"]
    assert [(r.table, r.demo_split) for r in medium] == [("ablation", None)]
    no_pair = dataclasses.replace(SCALES["small"], endpoints_pair=None)
    assert not any(r.demos == "landmark_no_endpoints" for r in plan_runs(no_pair))
    # w/o DART: the same scenes without noise, where the landmark demonstrations have some
    assert sum(r.demos == "landmark_no_dart" for r in runs) == 1 and SCALES["small"].dart_fraction > 0
    noiseless = dataclasses.replace(SCALES["small"], dart_fraction=0.0)
    assert not any(r.demos == "landmark_no_dart" for r in plan_runs(noiseless))  # it would be the same data
    stacking = next(r for r in runs if "frame stacking" in r.method)
    assert "--policy.use_flow=false" in stacking.policy_args  # the config refuses flow + stacking


def test_small_evaluates_fewer_scenes_on_the_columns_beside_simple_test():
    from genh2r_plugin.reproduce.plan import episodes_to_evaluate
    from genh2r_plugin.reproduce.report import carry_over_note, evaluation_counts

    small = SCALES["small"]
    assert small.eval_splits[0] == "simple_test" and {"t0_test", "unseen_test"} <= set(small.eval_splits)
    runs = {r.policy: r for r in plan_runs(small) if r.table == "main"}
    counts = {(p, s): episodes_to_evaluate(small, p, s) for p in runs for s in small.eval_splits}
    assert counts[("genh2r", "simple_test")] == 24 and counts[("genh2r", "t0_test")] == 12
    assert counts[("diffusion", "simple_test")] == 12 and counts[("diffusion", "unseen_test")] == 12
    assert (
        evaluation_counts(small) == "the first 24 scenes of `simple_test`, 12 of `t0_test` and `unseen_test`"
    )
    note = " ".join(carry_over_note(small))
    assert "`t0_test`: `t0` trajectories (trained on `simple` ones)" in note
    assert "`unseen_test`: `t0` trajectories (trained on `simple` ones) and object families" in note
    assert carry_over_note(SCALES["tiny"]) == []  # trained and tested on simple


def _episodes(outcomes: list[tuple[str, float]]) -> list[dict]:
    return [
        {"rollout": i, "env": 0, "scene_index": i, "outcome": o, "time": t, "planning_time": 0.02}
        for i, (o, t) in enumerate(outcomes)
    ]


def _fake_eval(out, name: str, outcomes, video: bool = False, close_times=None) -> None:
    """An evaluation's metrics file; ``close_times``: its episodes record close and release times (the
    release at 3.5 s), as evaluations since those were recorded do."""
    from genh2r_plugin.sim.metrics import EpisodeResult, compute_metrics

    d = out / "eval" / name
    d.mkdir(parents=True)
    m = compute_metrics([EpisodeResult(o, t) for o, t in outcomes]).to_dict()
    m = {k: (None if isinstance(v, float) and v != v else v) for k, v in m.items()}
    episodes = _episodes(outcomes)
    for e, close in zip(episodes, close_times or (), strict=False):
        e.update(close_time=close, release_time=3.5)
    (d / "genh2r_metrics.json").write_text(json.dumps({**m, "episodes": episodes}))
    if video:
        import imageio.v2 as imageio

        (d / "videos" / "genh2r_0").mkdir(parents=True)
        for i in range(len(outcomes)):
            frames = [np.full((32, 32, 3), 40 * k, np.uint8) for k in range(4)]
            imageio.mimsave(d / "videos" / "genh2r_0" / f"eval_episode_{i}.mp4", frames, fps=8)


def test_results_tables_from_the_stages_done(tmp_path):
    scale = Scale(
        "simple_train", 4, ("landmark",), 2, 2, ("simple_test",), 2, 2, ("act",),
        seeds=(1000, 1001), ablations=True, data_fraction=0.5,
    )  # fmt: skip
    out = tmp_path / "run"
    (out / "stages").mkdir(parents=True)
    (out / "stages" / "x.json").write_text(json.dumps({"wall_s": 120}))
    experts = out / "expert_eval" / "simple_test_landmark" / "meta"
    experts.mkdir(parents=True)
    experts.joinpath("genh2r_episodes.json").write_text(
        json.dumps(
            [
                {"scene_index": 0, "outcome": "success", "time": 6.5},
                {"scene_index": 1, "outcome": "drop", "time": 3.0},
            ]
        )
    )
    _fake_eval(
        out, "genh2r_landmark_s1000_simple_test", [("success", 6.5), ("hand_contact", 2.0)], video=True
    )
    _fake_eval(out, "genh2r_landmark_s1001_simple_test", [("timeout", 13.0), ("timeout", 13.0)])
    _fake_eval(
        out, "genh2r_no_flow_s1000_simple_test", [("timeout", 13.0), ("drop", 4.0)], close_times=(5.0, 3.0)
    )
    for name, held_out in (("genh2r_landmark_s1000", 0.020), ("genh2r_landmark_s1001", 0.030)):
        _fake_imitation(out, name, training=0.010, held_out=held_out)
    _fake_imitation(out, "genh2r_no_prediction_s1000", training=0.012, held_out=0.025, prediction=False)
    expert_video = out / "expert_videos" / "simple_test_landmark_0.mp4"  # rendered before: not again
    expert_video.parent.mkdir()
    shutil.copy(next((out / "eval").rglob("eval_episode_0.mp4")), expert_video)
    publish = tmp_path / "docs"
    results = write_results(out, scale, {"scale": "x", "command": "genh2r-reproduce", "publish": publish})

    main = {r["method"]: r for r in results["tables"]["main"]}
    landmark = main["genh2r from landmark demonstrations"]["splits"]["simple_test"]
    assert (
        landmark["seeds"] == 2 and landmark["success_rate"] == 25.0 and landmark["success_rate_std"] == 25.0
    )
    assert main["landmark planner (expert, privileged)"]["splits"]["simple_test"]["success_rate"] == 50.0
    assert "LeRobot ACT from landmark demonstrations" not in main  # not evaluated yet: no row
    md = (out / "results.md").read_text()
    assert "| genh2r from landmark demonstrations | 25.0 ± 25.0 | 6.50 | 12.5 ± 12.5 |" in md
    assert "| genh2r w/o flow | 0.0 | - | 0.0 | 0.0 | 50.0 | 50.0 | 1 × 2 |" in md
    assert "(first seed) | 50.0 | 6.50 | 25.0 |" in md  # the ablation table compares like with like
    assert "partial" in md and "the paper's" in md and "at commits `unknown` (1)" in md
    assert "No w/o-endpoints row" in md  # a simple split has no endpoints to leave out
    # the phase table: only the row whose episodes carry close times (a timeout that closed at 5 s, a drop
    # let go at 3.5 s, after its close at 3 s)
    assert "| genh2r w/o flow | 0.0 | 0.0 | 0.0 | 50.0 | 0.0 | 50.0 | 2 |" in md
    phases = md.split("### When the learned policies fail")[1].split("##")[0]
    assert "| genh2r from landmark demonstrations |" not in phases  # no close times: not in it
    # the imitation table: mm, mean ± std over the seeds; no forecast without the prediction head
    assert (
        "| genh2r from landmark demonstrations | 10.00 ± 0.00 | 8.00 ± 0.00 | 25.00 ± 5.00 | 37.50 ± " in md
    )
    assert "| genh2r w/o prediction | 12.00 | 9.60 | 25.00 | - | 40.00 | 1 | 40 |" in md
    from genh2r_plugin.reproduce.plan import evaluations
    from genh2r_plugin.reproduce.report import all_evaluated, imitation_errors

    assert not all_evaluated(out, scale)  # ACT, the other ablations and the data row are missing
    for r in plan_runs(scale):
        for _, name in evaluations(scale, r):
            if not (out / "eval" / name).exists():
                _fake_eval(out, name, [("timeout", 13.0), ("timeout", 13.0)])
    assert not all_evaluated(out, scale)  # evaluated, but not every genh2r run's imitation error
    stale = out / "imitation" / "genh2r_landmark_s1000.json"
    kept = stale.read_text()
    stale.write_text(kept.replace(f'"version": {RESULT_VERSION}', '"version": 0'))
    assert imitation_errors(out, "genh2r_landmark_s1000") is None  # another version's: not this one's
    stale.write_text(kept)
    for r in plan_runs(scale):
        if r.policy == "genh2r" and not (out / "imitation" / f"{r.name}.json").exists():
            _fake_imitation(out, r.name, training=0.01, held_out=0.02)
    assert all_evaluated(out, scale)
    for name in ("results.md", "results.json", "results_success_curves.png", "results_ablation_curves.png"):
        assert (publish / name).stat().st_size > 0
    gif = publish / "results_episodes.gif"
    assert gif.stat().st_size > 0  # the success and the hand contact, from the rendered episodes
    from PIL import Image

    assert Image.open(gif).size == (3 * 192, 192 + 40)  # the expert's success, then the policy's two
    # where no learned policy's video is left (a run resumed from a record keeps none), the grid stays as it
    # was: one of the expert alone would replace it
    grid = gif.read_bytes()
    shutil.rmtree(out / "eval" / "genh2r_landmark_s1000_simple_test" / "videos")
    write_results(out, scale, {"scale": "x", "command": "genh2r-reproduce", "publish": publish})
    assert gif.read_bytes() == grid and (out / "results_episodes.gif").read_bytes() == grid
    record = publish / "results_record" / "x"
    assert (record / "stages" / "x.json").exists()
    assert (record / "eval" / "genh2r_landmark_s1001_simple_test" / "genh2r_metrics.json").exists()
    assert (record / "imitation" / "genh2r_landmark_s1000.json").exists()
    assert not list(record.rglob("*.mp4"))  # results only: no videos, datasets or checkpoints


def _fake_imitation(
    out, name: str, training: float, held_out: float, prediction: bool = True, split: str = "simple_test"
) -> None:
    """What genh2r-imitation-error writes for run ``name`` (errors in metres)."""

    def errors(action: float) -> dict:
        return {
            "episodes": 2,
            "frames": 40,
            "action_error": action,
            "prediction_error": 1.5 * action if prediction else None,
            "mean_action_error": 0.04,
        }

    (out / "imitation").mkdir(exist_ok=True)
    datasets = {
        "training demonstrations": errors(training),
        "clean training episodes": errors(0.8 * training),
        split: errors(held_out),
    }
    result = {"version": RESULT_VERSION, "checkpoint": "x", "datasets": datasets}
    (out / "imitation" / f"{name}.json").write_text(json.dumps(result))


def test_a_run_resumes_from_a_published_record_on_another_machine(tmp_path):
    from genh2r_plugin.reproduce import resume_from_record

    record = tmp_path / "docs" / "results_record" / "small"
    _fake_eval(record, "genh2r_landmark_s1000_simple_test", [("success", 6.5)])
    (record / "stages").mkdir()
    (record / "stages" / "eval_genh2r_landmark_s1000_simple_test.json").write_text('{"wall_s": 1}')
    (record / "stages" / "train_genh2r_landmark_s1000.json").write_text('{"wall_s": 1}')
    out = tmp_path / "fresh"
    assert resume_from_record(record, out) == 3
    assert resume_from_record(record, out) == 0  # never overwrites what the new run has
    # a recorded stage whose output is gone (checkpoints are not recorded) runs again
    p = Pipeline(out, workers=1, device="cpu", ray_address=None)
    ran = out / "ran.txt"
    cmd = [sys.executable, "-c", f"import pathlib; pathlib.Path({str(ran)!r}).write_text('x')"]
    p.stage("train_genh2r_landmark_s1000", cmd, output=out / "train" / "missing_checkpoint")
    assert ran.exists()
    ran.unlink()
    p.stage(
        "eval_genh2r_landmark_s1000_simple_test",
        cmd,
        output=out / "eval" / "genh2r_landmark_s1000_simple_test" / "genh2r_metrics.json",
    )
    assert not ran.exists()  # recorded with its output: skipped
    with pytest.raises(FileNotFoundError, match="not a reproduce record"):
        resume_from_record(tmp_path, out)


def test_ablations_are_named_and_a_record_of_index_named_runs_resumes_under_the_names(tmp_path):
    """An ablation's runs are named by its key, so reordering ABLATIONS relabels nothing; a record written
    when they were named by position (ablation0...) is renamed as genh2r-reproduce opens it (resumed or
    reported), paths in markers too."""
    from genh2r_plugin.reproduce import ABLATIONS
    from genh2r_plugin.reproduce.cli import main
    from genh2r_plugin.reproduce.record import LEGACY_RUN_NAMES

    keys = [a.key for a in ABLATIONS]
    assert len(set(keys)) == len(keys)
    assert set(LEGACY_RUN_NAMES.values()) <= {a.run_name for a in ABLATIONS}
    names = {r.name for r in plan_runs(SCALES["small"]) if r.table != "main"}
    assert {"genh2r_no_flow_s1000", "genh2r_no_dart_s1000", "genh2r_no_endpoints_s1000"} <= names
    assert not any(n.startswith("ablation") for n in names)

    record = tmp_path / "record"
    _fake_eval(record, "ablation4_s1000_t0_test", [("success", 6.5)])
    _fake_imitation(record, "ablation1_s1000", training=0.01, held_out=0.02)
    (record / "stages").mkdir()
    command = {"command": ["lerobot-train", "--output_dir=/x/train/ablation0_s1000"], "wall_s": 1}
    (record / "stages" / "train_ablation0_s1000.json").write_text(json.dumps(command))
    (record / "stages" / "train_ablation10_s1000.json").write_text('{"wall_s": 1}')  # not a legacy name: kept
    out = tmp_path / "out"
    main(["--scale", "small", "--out", str(out), "--resume-from", str(record), "--report-only"])
    assert (out / "eval" / "genh2r_no_endpoints_s1000_t0_test" / "genh2r_metrics.json").exists()
    assert (out / "imitation" / "genh2r_no_prediction_s1000.json").exists()
    marker = json.loads((out / "stages" / "train_genh2r_no_flow_s1000.json").read_text())
    assert marker["command"][1] == "--output_dir=/x/train/genh2r_no_flow_s1000"
    assert (out / "stages" / "train_ablation10_s1000.json").exists()
    assert not list(out.rglob("ablation[0-5]_s*"))
    old = tmp_path / "old_run"  # a local run folder of that time, reported without --resume-from
    shutil.copytree(record, old)
    main(["--scale", "small", "--out", str(old), "--report-only"])
    assert (old / "eval" / "genh2r_no_endpoints_s1000_t0_test" / "genh2r_metrics.json").exists()
    # the committed record is under the names already
    committed = Path(__file__).parents[1] / "docs" / "results_record"
    assert not list(committed.rglob("*ablation[0-9]_s*"))


def test_a_run_whose_demonstrations_came_from_other_experts_is_refused(tmp_path):
    from genh2r_plugin.demos import EXPERT_VERSION
    from genh2r_plugin.reproduce import run

    (tmp_path / "stages").mkdir()
    marker = tmp_path / "stages" / "demos_landmark.json"
    marker.write_text(json.dumps({"command": ["genh2r-generate"], "wall_s": 1}))  # written before versions
    with pytest.raises(RuntimeError, match=r"demos_landmark.json: expert_version is 1, but .* version"):
        run("tiny", tmp_path)
    marker.write_text(json.dumps({"command": ["x"], "wall_s": 1, "expert_version": EXPERT_VERSION + 1}))
    with pytest.raises(RuntimeError, match="start a new run"):
        run("tiny", tmp_path)


def test_the_endpoints_pair_plans_on_its_own_split(tmp_path, monkeypatch):
    """small's w/o-endpoints pair: demonstrations of t0_train (with and without endpoints, both with DART),
    under their own stage names and folders, and each row's held-out expert planned as its demonstrations."""
    from genh2r_plugin.reproduce.stages import held_out_demos, training_demos

    small = SCALES["small"]
    p = Pipeline(tmp_path, workers=2, device="cpu", ray_address=None)
    stages: dict[str, list[str]] = {}
    monkeypatch.setattr(p, "stage", lambda name, args, *a, **k: stages.setdefault(name, args))
    assert training_demos(p, small, "landmark_no_endpoints", "t0_train") == tmp_path / "data" / (
        "t0_train_landmark_no_endpoints"
    )
    assert training_demos(p, small, "landmark") == tmp_path / "data" / "simple_train_landmark"
    held_out_demos(p, small, "t0_test", "landmark_no_endpoints")
    held_out_demos(p, small, "t0_test", "landmark")

    def option(name, flag):
        args = stages[name]
        return args[args.index(flag) + 1] if flag in args else None

    assert set(stages) == {  # the simple_train demonstrations keep the names small's record has
        "demos_t0_train_landmark_no_endpoints",
        "demos_landmark",
        "heldout_t0_test_landmark_no_endpoints",
        "heldout_t0_test_landmark",
    }
    assert option("demos_t0_train_landmark_no_endpoints", "--split") == "t0_train"
    assert option("demos_t0_train_landmark_no_endpoints", "--endpoints") == "none"
    assert option("demos_t0_train_landmark_no_endpoints", "--dart-fraction") == "0.5"
    assert option("demos_landmark", "--endpoints") is None  # the forecaster's, by default
    assert option("heldout_t0_test_landmark_no_endpoints", "--endpoints") == "none"
    assert option("heldout_t0_test_landmark", "--endpoints") is None
    assert option("heldout_t0_test_landmark", "--dart-fraction") is None  # the expert, without noise


def test_the_endpoints_pair_gets_its_own_table_with_both_experts(tmp_path):
    scale = dataclasses.replace(SCALES["small"], seeds=(1000,), endpoints_pair=("t0_train", "t0_test"))
    out = tmp_path / "run"
    (out / "stages").mkdir(parents=True)
    for key, outcomes in (("landmark", ("success", "drop")), ("landmark_no_endpoints", ("drop", "drop"))):
        d = out / "expert_eval" / f"t0_test_{key}" / "meta"
        d.mkdir(parents=True)
        episodes = [{"scene_index": i, "outcome": o, "time": 6.0} for i, o in enumerate(outcomes)]
        (d / "genh2r_episodes.json").write_text(json.dumps(episodes))
    _fake_eval(out, "endpoints_landmark_s1000_t0_test", [("success", 7.0), ("hand_contact", 2.0)])
    _fake_eval(out, "genh2r_no_endpoints_s1000_t0_test", [("timeout", 13.0), ("hand_contact", 2.0)])
    _fake_imitation(out, "genh2r_no_endpoints_s1000", training=0.010, held_out=0.030, split="t0_test")
    results = write_results(out, scale, {"scale": "small", "command": "genh2r-reproduce"})
    rows = {r["method"]: r["splits"] for r in results["tables"]["endpoints"]}
    assert rows["landmark planner (expert, privileged)"]["t0_test"]["success_rate"] == 50.0
    assert rows["landmark planner w/o endpoints (expert, privileged)"]["t0_test"]["drop_rate"] == 100
    md = (out / "results.md").read_text()
    pair = md.split("### w/o endpoints, on `t0_train` (first seed)")[1].split("## Imitation error")[0]
    assert "| genh2r from landmark demonstrations of `t0_train` | 50.0 | 7.00 |" in pair
    row = "| genh2r w/o endpoints (landmark demos planned without endpoints) |"
    assert f"{row} 0.0 | - | 0.0 | 50.0 |" in pair
    assert "first 24 scenes of `t0_test`" in pair and "No w/o-endpoints row" not in md
    assert f"{row} 10.00 | 8.00 | 30.00 |" in pair  # scored on its own expert's t0_test episodes
    assert "w/o endpoints" not in md.split("## Table 2 form")[1].split("### w/o endpoints")[0]


def test_only_t0_trajectories_have_endpoints_to_leave_out():
    from genh2r_plugin.reproduce.plan import has_endpoints
    from genh2r_plugin.scenes import make_scene

    for i in range(5):  # one straight reach: its only endpoint is its end
        traj = make_scene("simple_train", i).trajectory
        assert traj.endpoint_times == (traj.duration,)
    assert any(len(make_scene("t0_train", i).trajectory.endpoint_times) > 1 for i in range(5))
    assert not has_endpoints("simple_train") and has_endpoints("t0_train")


def test_the_columns_after_the_first_get_their_own_failure_breakdown():
    from genh2r_plugin.reproduce.report import aggregate, failure_table, results_table
    from genh2r_plugin.sim.metrics import EpisodeResult, compute_metrics

    def split(*per_seed):
        ms = [compute_metrics([EpisodeResult(o, t) for o, t in outcomes]).to_dict() for outcomes in per_seed]
        return aggregate(ms)

    rows = [
        {
            "method": "genh2r",
            "splits": {
                "simple_test": split([("success", 5.0), ("drop", 3.0)]),
                "t0_test": split([("hand_contact", 2.0), ("drop", 3.0)], [("timeout", 13.0)] * 2),
            },
        },
        {"method": "act", "splits": {"simple_test": split([("timeout", 13.0)] * 2)}},
    ]
    md = "\n".join(failure_table(rows, ("simple_test", "t0_test")))
    assert "| method | t0_test: hand contact | drop | timeout |" in md
    assert "| genh2r | 25.0 ± 25.0 | 25.0 ± 25.0 | 50.0 ± 50.0 |" in md  # over the two seeds
    assert "| act |" not in md  # nothing measured on t0_test yet
    assert "| genh2r | 50.0 | 5.00 | " in "\n".join(results_table(rows, ("simple_test", "t0_test")))
    assert failure_table(rows, ("simple_test",)) == []  # one column: Table 1 has its failures
    assert failure_table(rows[1:], ("simple_test", "t0_test")) == []  # no later column measured yet


def test_the_shipped_checkpoint_gets_a_row_where_the_scale_evaluates_it(tmp_path):
    from genh2r_plugin.reproduce.report import SHIPPED_METHOD

    scale = Scale("simple_train", 4, ("landmark",), 2, 2, ("simple_test",), 2, 2, (), shipped_episodes=2)
    out = tmp_path / "run"
    (out / "stages").mkdir(parents=True)
    _fake_eval(out, "shipped_genh2r_simple_test", [("success", 6.5), ("drop", 4.0)])
    results = write_results(out, scale, {"scale": "x", "command": "genh2r-reproduce"})
    main = {r["method"]: r for r in results["tables"]["main"]}
    assert main[SHIPPED_METHOD]["splits"]["simple_test"]["success_rate"] == 50.0
    assert SHIPPED_METHOD in (out / "results.md").read_text()
    assert SCALES["tiny"].shipped_episodes > 0 and SCALES["small"].shipped_episodes == 0


def test_the_baselines_settings_come_from_the_policies_config_files(tmp_path, monkeypatch):
    """ACT's and diffusion's lerobot-train settings are those of policies/<name>/train_genh2r_small.json
    (the documented --config_path commands), and a number written another way is the same setting."""
    from genh2r_plugin.reproduce import commands

    act = commands.baseline_args("act", 300)
    config = json.loads((commands.POLICY_CONFIGS / "act" / commands.BASELINE_CONFIG).read_text())
    assert act[0] == "--policy.type=act" and "--policy.device=cpu" not in act
    assert f"--policy.dim_model={config['policy']['dim_model']}" in act
    copy = tmp_path / "policies"
    shutil.copytree(commands.POLICY_CONFIGS, copy)
    edited = json.loads((copy / "act" / commands.BASELINE_CONFIG).read_text())
    edited["policy"]["dim_model"] = 128
    (copy / "act" / commands.BASELINE_CONFIG).write_text(json.dumps(edited))
    monkeypatch.setattr(commands, "POLICY_CONFIGS", copy)
    assert "--policy.dim_model=128" in commands.baseline_args("act", 300)
    assert "--policy.scheduler_warmup_steps=30" in commands.baseline_args("diffusion", 300)
    assert commands.stage_settings(["x", "--policy.optimizer_lr=1e-4"]) == commands.stage_settings(
        ["x", "--policy.optimizer_lr=0.0001"]
    )
    with pytest.raises(ValueError, match="unknown baseline 'vq_bet'"):
        commands.baseline_args("vq_bet", 300)


def test_scales_are_recipe_files_and_a_wrong_one_names_its_field(tmp_path):
    from genh2r_plugin.reproduce import SCALES_DIR, load_scale, load_scales

    assert (
        set(load_scales())
        == {"tiny", "small", "medium", "paper"}
        == {p.stem for p in SCALES_DIR.glob("*.json")}
    )
    good = json.loads((SCALES_DIR / "tiny.json").read_text())
    for change, message in (
        ({"steps": 0}, "steps must be an integer >= 1"),
        ({"planners": ["oracle"]}, "planners must be some of"),
        ({"eval_splits": ["simple_tst"]}, "simple_tst"),
        ({"dart_fractions": 0.5}, r"unknown field \['dart_fractions'\]"),
        ({"data_fraction": 1.5}, r"data_fraction must be in \(0, 1\]"),
    ):
        path = tmp_path / "bad.json"
        path.write_text(json.dumps({**good, **change}))
        with pytest.raises(ValueError, match=rf"bad.json: .*{message}"):
            load_scale(path)
    path.write_text(json.dumps({k: v for k, v in good.items() if k != "steps"}))
    with pytest.raises(ValueError, match=r"bad.json: missing field \['steps'\]"):
        load_scale(path)
