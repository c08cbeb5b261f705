"""The tables and pictures of a run, rebuilt from its stages' results (``results.md``, ``results.json``,
the success curves and a GIF grid of episodes), and copied with the record to ``--publish``."""

from __future__ import annotations

import json
import logging
import shutil
from dataclasses import asdict
from pathlib import Path

import numpy as np

from ..constants import METRICS_FILE
from .commands import current_commit
from .plan import Scale, episodes_to_evaluate, evaluations, has_endpoints, no_endpoints_experts, plan_runs
from .record import RECORD_DIR, copy_record, expert_versions

log = logging.getLogger("genh2r.reproduce")


RESULT_FILES = (
    "results.md",
    "results.json",
    "results_success_curves.png",
    "results_ablation_curves.png",
    "results_episodes.gif",
)


# the imitation error's names for a policy's own demonstrations, and for those of them without DART noise
# (the same states as the expert's own episodes it is also scored on)
TRAINING_SET = "training demonstrations"


CLEAN_TRAINING_SET = "clean training episodes"


# the checkpoint the repository ships (genh2r-dagger's CPU recipe; policies/genh2r/README.md)
SHIPPED_CHECKPOINT = Path(__file__).resolve().parents[2] / "policies" / "genh2r" / "dagger_simple_cpu"


SHIPPED_METHOD = "genh2r, shipped checkpoint (policies/genh2r/dagger_simple_cpu)"


# the paper's own t0 row for its method (Table 1), shown beside ours and labelled as the paper's
PAPER_T0_GENH2R = {"S": 41.43, "AS": 22.3}


def _expert_episodes(out: Path, split: str, planner: str) -> list[dict] | None:
    path = out / "expert_eval" / f"{split}_{planner}" / "meta" / "genh2r_episodes.json"
    if not path.exists():
        return None
    return [
        {"outcome": e["outcome"], "time": e["time"], "scene_index": e["scene_index"]}
        for e in json.loads(path.read_text())
    ]


def imitation_errors(out: Path, name: str) -> dict | None:
    """Run ``name``'s imitation errors (``genh2r-imitation-error``), if scored by this version of it."""
    from ..policies.genh2r.imitation_error import RESULT_VERSION

    path = out / "imitation" / f"{name}.json"
    if not path.exists():
        return None
    result = json.loads(path.read_text())
    return result["datasets"] if result.get("version") == RESULT_VERSION else None


def eval_metrics(out: Path, name: str) -> dict | None:
    path = out / "eval" / name / METRICS_FILE
    return json.loads(path.read_text()) if path.exists() else None


def all_evaluated(out: Path, scale: Scale) -> bool:
    """Whether every evaluation the plan of ``scale`` asks for is there (then a report is a finished one)."""
    runs = plan_runs(scale)
    evaluated = all(eval_metrics(out, name) is not None for r in runs for _, name in evaluations(scale, r))
    return evaluated and all(imitation_errors(out, r.name) is not None for r in runs if r.policy == "genh2r")


def _metrics(episodes: list[dict]) -> dict:
    from ..sim.metrics import metrics_of_records

    return metrics_of_records(episodes).to_dict()


KEYS = (
    "success_rate",
    "mean_success_time",
    "average_success",
    "hand_contact_rate",
    "drop_rate",
    "timeout_rate",
)


def aggregate(per_seed: list[dict]) -> dict:
    """Mean and standard deviation over seeds (population std; T over the seeds that had a success)."""
    agg = {"seeds": len(per_seed), "episodes": sum(m["num_episodes"] for m in per_seed)}
    for k in KEYS:
        vals = [m[k] for m in per_seed if m[k] is not None and m[k] == m[k]]
        agg[k] = float(np.mean(vals)) if vals else None
        agg[k + "_std"] = float(np.std(vals)) if len(vals) > 1 else None
    return agg


def collect(out: Path, scale: Scale) -> dict:
    """Every measured row so far: {table: [{method, split: {aggregate, per_seed, episodes}}]}."""
    tables: dict[str, list[dict]] = {"main": [], "ablation": [], "endpoints": [], "data": []}

    def expert_row(method: str, key: str, splits: tuple[str, ...]) -> dict:
        row = {"method": f"{method} (expert, privileged)", "kind": "expert", "splits": {}}
        for split in splits:
            eps = _expert_episodes(out, split, key)
            if eps:
                m = _metrics(eps)
                row["splits"][split] = {**aggregate([m]), "per_seed": [m], "episodes_list": eps}
        return row

    for planner in scale.planners:
        row = expert_row(f"{planner} planner", planner, scale.eval_splits)
        if row["splits"]:
            tables["main"].append(row)
    for table, split, key in no_endpoints_experts(scale):
        method = "landmark planner" + (" w/o endpoints" if key == "landmark_no_endpoints" else "")
        row = expert_row(method, key, (split,))
        if row["splits"]:
            tables[table].append(row)
    if scale.shipped_episodes:
        split = scale.eval_splits[0]
        m = eval_metrics(out, f"shipped_genh2r_{split}")
        if m is not None:
            per = {k: m[k] for k in (*KEYS, "num_episodes", "mean_planning_time")}
            cell = {"per_seed": [per], "episodes_list": m["episodes"], "seed_values": [None]}
            cell.update(aggregate([per]))
            tables["main"].append(
                {"method": SHIPPED_METHOD, "kind": "genh2r", "splits": {split: cell}, "runs": []}
            )
    by_method: dict[tuple[str, str], dict] = {}
    for r in plan_runs(scale):
        row = by_method.setdefault(
            (r.table, r.method), {"method": r.method, "kind": r.policy, "splits": {}, "runs": []}
        )
        for split, name in evaluations(scale, r):
            m = eval_metrics(out, name)
            if m is None:
                continue
            s = row["splits"].setdefault(split, {"per_seed": [], "episodes_list": [], "seed_values": []})
            s["per_seed"].append({k: m[k] for k in (*KEYS, "num_episodes", "mean_planning_time")})
            s["seed_values"].append(r.seed)
            s["episodes_list"] += m["episodes"]
            row["runs"].append(name)
        errors = imitation_errors(out, r.name) if r.policy == "genh2r" else None
        if errors is not None:
            row.setdefault("imitation", []).append(errors)
    for (table, _), row in by_method.items():
        for s in row["splits"].values():
            s.update(aggregate(s["per_seed"]))
        if row["splits"] or row.get("imitation"):  # the imitation error comes before the evaluations
            tables[table].append(row)
    return tables


def _cell(agg: dict, key: str, digits: int = 1) -> str:
    v, sd = agg.get(key), agg.get(key + "_std")
    if v is None:
        return "-"
    return f"{v:.{digits}f} ± {sd:.{digits}f}" if sd is not None else f"{v:.{digits}f}"


def results_table(rows: list[dict], splits: tuple[str, ...]) -> list[str]:
    head = (
        "| method | "
        + " | ".join(f"{s}: S | T | AS" for s in splits)
        + " | hand contact | drop | timeout | seeds × episodes |"
    )
    cols = 3 * len(splits) + 5
    lines = [head, "|" + "---|" * cols]
    for row in rows:
        cells = [row["method"]]
        first = None
        for split in splits:
            agg = row["splits"].get(split)
            if agg is None:
                cells += ["not run yet"] * 3
                continue
            first = first or agg
            cells += [
                _cell(agg, "success_rate"),
                _cell(agg, "mean_success_time", 2),
                _cell(agg, "average_success"),
            ]
        if first is None:
            continue
        cells += [_cell(first, "hand_contact_rate"), _cell(first, "drop_rate"), _cell(first, "timeout_rate")]
        cells.append(f"{first['seeds']} × {first['episodes'] // max(1, first['seeds'])}")
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def failure_table(rows: list[dict], splits: tuple[str, ...]) -> list[str]:
    """The failure breakdown on the main table's columns after the first (the main table carries the
    first column's): hand contact, drop, timeout per column, mean ± std over the seeds."""
    if len(splits) < 2:
        return []
    kinds = ("hand_contact_rate", "drop_rate", "timeout_rate")
    lines = []
    for row in rows:
        if not any(split in row["splits"] for split in splits[1:]):
            continue  # nothing measured beyond the first column yet
        cells = []
        for split in splits[1:]:
            agg = row["splits"].get(split)
            cells += [_cell(agg, k) for k in kinds] if agg else ["not run yet"] * len(kinds)
        lines.append(f"| {row['method']} | " + " | ".join(cells) + " |")
    if not lines:
        return []  # a partial run that has evaluated no later column yet
    head = "| method | " + " | ".join(f"{s}: hand contact | drop | timeout" for s in splits[1:]) + " |"
    return [
        f"### Failures on {', '.join(f'`{s}`' for s in splits[1:])} (percent of episodes)",
        "",
        head,
        "|" + "---|" * (1 + len(kinds) * (len(splits) - 1)),
        *lines,
        "",
    ]


PHASE_COLUMNS = (  # (failure, phase, column): failure_phases' keys, as the phase table's columns
    ("hand_contact", "before_close", "hand contact before the close"),
    ("hand_contact", "after_close", "after"),
    ("drop", "released_before_close", "drop, let go before the close"),
    ("drop", "released_after_close", "after"),
    ("timeout", "never_closed", "timeout, never closed"),
    ("timeout", "closed", "closed"),
)


def _phase_table(rows: list[dict], split: str) -> list[str]:
    """Each learned row's failures split at its first close command (``sim.metrics.failure_phases``), in
    percent of its episodes over all seeds: a bad approach fails before the close, a bad grasp after.
    Rows whose evaluations predate the close and release times are left out."""
    from ..sim.metrics import EpisodeResult, failure_phases

    lines = []
    for row in rows:
        episodes = row["splits"].get(split, {}).get("episodes_list") or []
        if row["kind"] == "expert" or not episodes or any("close_time" not in e for e in episodes):
            continue
        results = [EpisodeResult.from_record(e) for e in episodes]
        phases = failure_phases(results)
        cells = [f"{100.0 * phases[f][p] / len(results):.1f}" for f, p, _ in PHASE_COLUMNS]
        lines.append(f"| {row['method']} | " + " | ".join(cells) + f" | {len(results)} |")
    if not lines:
        return []
    head = "| method | " + " | ".join(c for _, _, c in PHASE_COLUMNS) + " | episodes |"
    return [
        f"### When the learned policies fail ({split}, all seeds pooled)",
        "",
        "Each failure against the policy's first close command: hand contact before it is the approach "
        "running into the hand; a drop whose object the person let go of before it was knocked loose by "
        "a finger pad on the way in; a timeout that closed carried nothing. Percent of all episodes. "
        "genh2r closes by its grasp rule; ACT and diffusion output the gripper themselves, and their close "
        "is their first gripper command below half open (for diffusion often sampling noise in the first "
        "steps, so its split says little).",
        "",
        head,
        "|" + "---|" * (len(PHASE_COLUMNS) + 2),
        *lines,
        "",
    ]


IMITATION_COLUMNS = ((TRAINING_SET, "action_error"), (CLEAN_TRAINING_SET, "action_error"))


HELD_OUT_COLUMNS = ("action_error", "prediction_error", "mean_action_error")


def _imitation_table(rows: list[dict], split: str, intro: list[str] | None = None) -> list[str]:
    """Each genh2r row's open-loop imitation error (``genh2r-imitation-error``) in mm, mean ± std over its
    seeds: on its own training demonstrations (the fit) and on its expert's episodes of ``split``.
    ``intro``: the heading and text above it (default: the main one's)."""
    lines = []
    for row in rows:
        per_seed = row.get("imitation") or []
        if not per_seed:
            continue
        cells = []
        for dataset, key in (*IMITATION_COLUMNS, *((split, k) for k in HELD_OUT_COLUMNS)):
            vals = [1000 * e[dataset][key] for e in per_seed if e.get(dataset, {}).get(key) is not None]
            agg = {"v": np.mean(vals), "v_std": np.std(vals) if len(vals) > 1 else None} if vals else {}
            cells.append(_cell(agg, "v", 2))
        frames = per_seed[0].get(split, {}).get("frames", "-")
        lines.append(f"| {row['method']} | " + " | ".join(cells) + f" | {len(per_seed)} | {frames} |")
    if not lines:
        return []
    intro = intro or [
        "## Imitation error on the experts' frames (open loop)",
        "",
        "Each genh2r checkpoint's own training losses in eval mode (`genh2r-imitation-error`): the action's "
        "point-matching distance (mean L1 over the gripper's control points) and the forecast's, in mm, on "
        "the frames before the expert closes. On the training demonstrations it is the fit (on all of them, "
        "DART's corrections from perturbed states included, and on the episodes recorded without noise); "
        f"on `{split}` it is the same planner's expert on the evaluation scenes, never trained on (a row "
        "distilled from dense demonstrations is scored on the dense expert's episodes, w/o endpoints on the "
        "landmark expert's planned without them). Open loop: the policy sees the expert's states, not its "
        "own drift. Beside it, the same distance for always answering the mean action of the training "
        "demonstrations: a policy that learnt nothing of the scene. Mean ± std over the seeds.",
    ]
    return [
        *intro,
        "",
        f"| method | training demonstrations: action | clean ones: action | {split}: action | forecast | "
        f"the mean training action | seeds | {split} frames |",
        "|---|---|---|---|---|---|---|---|",
        *lines,
        "",
    ]


def _expert_versions(results: dict) -> str:
    from ..demos import EXPERT_VERSION

    versions = results.get("expert_versions") or []
    if not versions:
        return ""
    made = ", ".join(map(str, versions))
    return f"; experts version {made}" + (
        "" if versions == [EXPERT_VERSION] else f" (this code's: {EXPERT_VERSION})"
    )


def _markdown(results: dict, scale: Scale) -> str:
    s = results["config"]
    splits = tuple(s["eval_splits"])
    t = results["tables"]
    status = (
        "finished"
        if results["finished"]
        else "**partial: the run was still going or stopped; re-running resumes it**"
    )
    lines = [
        f"# Results at scale `{results['scale']}`",
        "",
        f"Produced by `{results['command']}`; {results['wall_s'] / 60:.0f} min of stages so far "
        f"({status}); stages done: {results['stages_done']}, at commits "
        + ", ".join(f"`{c}` ({n})" for c, n in results.get("stage_commits", {}).items())
        + f"; tables written at `{results['commit']}`"
        + _expert_versions(results)
        + ".",
        "",
        f"- Demonstrations: {s['demo_scenes']} attempted scenes of `{s['demo_split']}` per planner "
        f"(successful episodes kept), DART noise on {100 * s['dart_fraction']:.0f} % of them.",
        f"- Training: {s['steps']} steps of {s['batch_size']} per policy, training seeds {list(s['seeds'])} "
        "for the main table (one seed for the ablations and the data-scale row).",
        f"- Evaluation: {evaluation_counts(scale)} (experts: {s['expert_eval_episodes']} of each; "
        f"diffusion: {max(episodes_to_evaluate(scale, 'diffusion', x) for x in splits)} at most). "
        "S and AS in percent, T in seconds; mean ± std over the seeds"
        + (
            "; Table 1's failure shares are the first split's, the other splits' follow it."
            if len(splits) > 1
            else "."
        ),
        *carry_over_note(scale),
        "",
        "## Table 1 form: experts, the distilled genh2r policy, LeRobot baselines",
        "",
        *results_table(t["main"], splits),
        "",
        *failure_table(t["main"], splits),
        f"For reference, **the paper's** reported t0 row for its own method (ShapeNet objects, DexYCB "
        f"and GenH2R-Sim hands, 1M demonstrations, GPU training): S {PAPER_T0_GENH2R['S']}, "
        f"AS {PAPER_T0_GENH2R['AS']}. It is not a number of ours.",
        "",
        "![success vs. time](results_success_curves.png)",
        "",
        *_phase_table(t["main"] + t["ablation"] + t["data"], splits[0]),
    ]
    base = [r for r in t["main"] if r["method"] == "genh2r from landmark demonstrations"]
    if s["ablations"]:
        lines += [
            "## Table 2 form: ablations (landmark demonstrations, first seed)",
            "",
            *results_table(_first_seed(base) + t["ablation"], splits[:1]),
            "",
            "![ablations](results_ablation_curves.png)",
            "",
            *_endpoints_section(t["endpoints"], scale),
        ]
    if s["data_fraction"]:
        lines += [
            "## Data scale (first seed)",
            "",
            *results_table(_first_seed(base) + t["data"], splits[:1]),
            "",
        ]
    lines += _imitation_table(t["main"] + t["ablation"] + t["data"], splits[0])
    lines += [
        "## Episodes",
        "",
        "A success and each failure kind, from the evaluation videos (LeRobot renders the first 10 "
        "episodes of each run):",
        "",
        "![episodes](results_episodes.gif)",
        "",
    ]
    return "\n".join(lines) + "\n"


def _endpoints_section(rows: list[dict], scale: Scale) -> list[str]:
    """The w/o-endpoints ablation of a scale trained on ``simple`` scenes, which have no endpoint to leave
    out: the pair trained on ``endpoints_pair``'s split, both experts beside it (or why there is none)."""
    if has_endpoints(scale.demo_split):
        return []  # the w/o-endpoints row is in the ablation table
    why = (
        f"Every `{scale.demo_split}` trajectory is one straight reach, so there is no endpoint to leave out "
        "there (the forecaster cuts none, and the landmark demonstrations planned without endpoints are the "
        "same, action for action)."
    )
    if scale.endpoints_pair is None:
        return [f"No w/o-endpoints row: {why} It is an ablation for `t0`.", ""]
    train, test = scale.endpoints_pair
    n = episodes_to_evaluate(scale, "genh2r", test, first_column=True)
    return [
        f"### w/o endpoints, on `{train}` (first seed)",
        "",
        f"{why} So the pair is trained on `{train}`: landmark demonstrations of its first "
        f"{scale.demo_scenes} scenes planned with the forecaster's endpoints and without any "
        f"(`--endpoints none`), DART on {100 * scale.dart_fraction:.0f} % of them, {scale.steps} steps "
        f"of {scale.batch_size} each, the first seed; both evaluated on the first {n} scenes of `{test}`, "
        f"with the two experts on the same scenes ({scale.expert_eval_episodes}).",
        "",
        *results_table(rows, (test,)),
        "",
        *_phase_table(rows, test),
        *_imitation_table(
            rows,
            test,
            [
                f"#### The pair's imitation error (open loop, mm; `{test}`: each row's own expert)",
                "",
                "As in the imitation-error table below: the w/o-endpoints row is scored on the episodes of "
                "the landmark expert planned without endpoints, the other on the one with them.",
            ],
        ),
    ]


def evaluation_counts(scale: Scale) -> str:
    """'the first 24 scenes of `simple_test`, 12 of `t0_test` and `unseen_test`': the learned policies'
    counts (``episodes_to_evaluate``), the splits that share one grouped."""
    groups: list[tuple[int, list[str]]] = []
    for split in scale.eval_splits:
        n = episodes_to_evaluate(scale, "genh2r", split)
        if groups and groups[-1][0] == n:
            groups[-1][1].append(split)
        else:
            groups.append((n, [split]))
    (n, first), rest = groups[0], groups[1:]
    text = f"the first {n} scenes of " + ", ".join(f"`{x}`" for x in first)
    return text + "".join(f", {k} of " + " and ".join(f"`{x}`" for x in names) for k, names in rest)


def carry_over_note(scale: Scale) -> list[str]:
    """A line saying which columns test a policy on trajectories or objects it was not trained on."""
    from ..scenes import SPLITS

    train = SPLITS[scale.demo_split]
    notes = []
    for name in scale.eval_splits:
        split, differs = SPLITS[name], []
        if split.kind != train.kind:
            differs.append(f"`{split.kind}` trajectories (trained on `{train.kind}` ones)")
        if split.object_split == "unseen":
            differs.append("object families never trained on")
        if differs:
            notes.append(f"`{name}`: " + " and ".join(differs))
    if not notes:
        return []
    return ["- Columns that test what the learned policies carry over: " + "; ".join(notes) + "."]


def _first_seed(rows: list[dict]) -> list[dict]:
    """The main-table row restricted to its first seed, to compare with single-seed rows."""
    out = []
    for row in rows:
        splits = {}
        for split, s in row["splits"].items():
            m = s["per_seed"][:1]
            splits[split] = {**aggregate(m), "per_seed": m}
        out.append({**row, "method": row["method"] + " (first seed)", "splits": splits})
    return out


def write_results(out: Path, scale: Scale, state: dict, finished: bool = False) -> dict:
    """Rewrite the tables and pictures from every stage done so far (and copy them to ``--publish``)."""
    tables = collect(out, scale)
    markers = [json.loads(m.read_text()) for m in sorted((out / "stages").glob("*.json"))]
    stage_commits: dict[str, int] = {}
    for m in markers:
        stage_commits[m.get("commit", "unknown")] = stage_commits.get(m.get("commit", "unknown"), 0) + 1
    results = {
        "scale": state["scale"],
        "command": state["command"],
        "config": asdict(scale),
        "commit": current_commit(),
        "stage_commits": stage_commits,
        # the experts behind every row (1: recorded before versions); a record of older experts says so
        "expert_versions": sorted(set(expert_versions(out).values())),
        "wall_s": sum(m["wall_s"] for m in markers),
        "stages_done": len(markers),
        "finished": finished,
        "tables": tables,
    }
    slim = json.loads(json.dumps(results, default=str))
    for rows in slim["tables"].values():
        for row in rows:
            for s in row["splits"].values():
                s.pop("episodes_list", None)
    (out / "results.json").write_text(json.dumps(slim, indent=1))
    (out / "results.md").write_text(_markdown(results, scale))
    _plots(out, scale, tables)
    if state.get("publish"):
        dest = Path(state["publish"])
        dest.mkdir(parents=True, exist_ok=True)
        for name in RESULT_FILES:
            if (out / name).exists():
                shutil.copy2(out / name, dest / name)
        copy_record(out, dest / RECORD_DIR / state["scale"])
    return results


def _plots(out: Path, scale: Scale, tables: dict) -> None:
    from ..sim.metrics import EpisodeResult
    from ..viz import episode_grid_gif, plot_success_curves

    split = scale.eval_splits[0]

    def curves(rows):
        return {
            r["method"]: [EpisodeResult.from_record(e) for e in r["splits"][split]["episodes_list"]]
            for r in rows
            if split in r["splits"] and r["splits"][split].get("episodes_list")
        }

    main = curves(tables["main"])
    if main:
        plot_success_curves(
            main, out / "results_success_curves.png", f"{split}: success vs. time (area = AS)"
        )
    landmark = [r for r in tables["main"] if r["method"] == "genh2r from landmark demonstrations"]
    ablation = curves(landmark + tables["ablation"] + tables["data"])
    if len(ablation) > 1:
        plot_success_curves(ablation, out / "results_ablation_curves.png", f"{split}: ablations")
    learned = _pick_videos(out, tables)
    if learned:
        episode_grid_gif(_expert_video(out, scale) + learned, out / "results_episodes.gif")
    else:  # e.g. resumed from a record, which keeps no videos: a grid of the expert alone would replace one
        log.info("no learned policy's episode video here: results_episodes.gif is left as it was")


def _expert_video(out: Path, scale: Scale) -> list[tuple[Path, str]]:
    """A success of the landmark expert (privileged), rendered once: what the policies imitate."""
    from ..viz import record_episode

    split = scale.eval_splits[0]
    episodes = _expert_episodes(out, split, "landmark") or []
    success = next((e for e in episodes if e["outcome"] == "success"), None)
    if success is None:
        return []
    video = out / "expert_videos" / f"{split}_landmark_{success['scene_index']}.mp4"
    if not video.exists():
        tmp = video.with_name(f"tmp_{video.name}")
        record_episode(split, success["scene_index"], tmp, policy="landmark")
        tmp.replace(video)
    label = (
        f"landmark expert (privileged), scene {success['scene_index']}: success at {success['time']:.1f} s"
    )
    return [(video, label)]


def _pick_videos(out: Path, tables: dict) -> list[tuple[Path, str]]:
    """One rendered episode per outcome (success twice), from the learned policies' evaluation runs."""
    wanted = {"success": 2, "hand_contact": 1, "drop": 1, "timeout": 1}
    picks: list[tuple[Path, str]] = []
    for rows in (tables["main"], tables["ablation"], tables["data"]):
        for row in rows:
            for run_name in row.get("runs", []):
                metrics = eval_metrics(out, run_name)
                videos = sorted((out / "eval" / run_name / "videos").glob("*/eval_episode_*.mp4"))
                for video in videos:
                    i = int(video.stem.rsplit("_", 1)[1])
                    if metrics is None or i >= len(metrics["episodes"]):
                        continue
                    e = metrics["episodes"][i]
                    if wanted.get(e["outcome"], 0) > 0:
                        wanted[e["outcome"]] -= 1
                        label = (
                            f"{row['method']}, scene {e['scene_index']}: {e['outcome']} at {e['time']:.1f} s"
                        )
                        picks.append((video, label))
    return picks
