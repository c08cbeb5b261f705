"""The dataset card and per-episode metadata of a generated GenH2R dataset.

Both live inside the dataset folder (``README.md`` and ``meta/genh2r_episodes.json``), so they travel
with it to the Hub; the card says how the data was generated, from the generation state, and is what
``push_dataset`` hands to LeRobot's own ``LeRobotDataset.push_to_hub``.
"""

from __future__ import annotations

import json
from pathlib import Path

EPISODES_FILE = "genh2r_episodes.json"
PAPER = "https://GenH2R.github.io"
CITATION = """@inproceedings{wang2024genh2r,
  title={GenH2R: Learning Generalizable Human-to-Robot Handover
         via Scalable Simulation, Demonstration, and Imitation},
  author={Wang, Zifan and Chen, Junyu and Chen, Ziqing and Xie, Pengwei and Chen, Rui and Yi, Li},
  booktitle={CVPR},
  year={2024}
}"""


def episode_metadata(state: dict, kept_scenes: list[int], split: str, planner: str) -> list[dict]:
    """One record per dataset episode (in episode order): split, scene index, planner, outcome, time, and
    for state-based labels (``--labels replan``) the DAgger round it was collected in."""
    replan = state.get("config", {}).get("labels") == "replan"
    out = []
    for episode_index, scene in enumerate(kept_scenes):
        attempt = state["attempts"][str(scene)]
        out.append(
            {
                "episode_index": episode_index,
                "split": split,
                "scene_index": scene,
                "planner": planner,
                "outcome": attempt["outcome"],
                "time": attempt["time"],
                "dart": attempt.get("dart", False),
                **({"dagger_round": attempt.get("dagger_round", 0)} if replan else {}),
            }
        )
    return out


def scene_ranges(scenes: list[int]) -> str:
    """``[0, 1, 2, 7, 8]`` as ``"0..2, 7..8"``: the scenes attempted over every run into a dataset."""
    runs: list[list[int]] = []
    for s in sorted(set(scenes)):
        if runs and s == runs[-1][1] + 1:
            runs[-1][1] = s
        else:
            runs.append([s, s])
    return ", ".join(f"{a}..{b}" for a, b in runs)


def write_episode_metadata(root: Path, records: list[dict]) -> None:
    path = Path(root) / "meta" / EPISODES_FILE
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(records, indent=1))
    tmp.replace(path)


# what a card says of each hand check but the scene's own sampled gripper ("points")
HAND_CHECK_WORDS = {
    "collision": "its grasp candidates keep 6 mm from the person's hand with the gripper's collision shapes "
    "too",
    "insert": "its insert prefers a grasp whose gripper's collision shapes keep 6 mm from the person's hand",
    "prefer": "it reaches for a grasp whose gripper's collision shapes keep 6 mm from the person's hand "
    "where one is reachable, and its insert prefers one",
}


def recorded_flag(config: dict, name: str) -> bool:
    """A boolean option of a generation state's recorded config (which holds str(value)); False where the
    run was made before the option existed."""
    return str(config.get(name, False)) == "True"


def card_kwargs(config: dict, report: dict) -> dict:
    """Keyword arguments for LeRobot's dataset card template."""
    cmd = (
        f"genh2r-generate --split {config['split']} --planner {config['planner']} "
        f"--num-scenes {config['num_scenes']} --start {config['start']} --workers {config['workers']} "
        f"--root ROOT --repo-id {config['repo_id']}"
    )
    if config["planner"] == "landmark":
        cmd += f" --endpoints {config.get('endpoints', 'forecast')}"
    if float(config.get("dart_fraction", 0)) > 0:
        cmd += f" --dart-fraction {config['dart_fraction']}"
    for name, default in (("camera", "raycast"), ("num_points", "1024"), ("wrist_rgb", "0")):
        if str(config.get(name, default)) != default:
            cmd += f" --{name.replace('_', '-')} {config[name]}"
    source = config.get("object_source")
    source = None if source in (None, "None") else source  # the recorded config holds str(None)
    if source is not None:
        cmd += f" --object-source {source}"
    if recorded_flag(config, "keep_failures"):
        cmd += " --keep-failures"
    replan = config.get("labels", "plan") == "replan"
    lead = int(config.get("label_lead", 1))  # a dataset made before label_lead existed: 1
    reach = config.get("label_reach", "path")  # a dataset made before label_reach existed: path
    acts = recorded_flag(config, "act_by_label")
    if replan:
        cmd += " --labels replan" + (f" --label-lead {lead}" if lead != 1 else "")
    if replan or acts:  # a label is computed: its reach, always named (the default changed in version 5)
        cmd += f" --label-reach {reach}"
    choice = config.get("grasp_choice", "nearest")  # a dataset made before grasp_choice existed: nearest
    planned = config.get("planner") != "scripted"
    if planned:  # its grasp rule, always named (the default changed in version 7)
        cmd += (" --act-by-label" if acts else " --no-act-by-label") + f" --grasp-choice {choice}"
    guarded = recorded_flag(config, "carry_guard")  # a dataset made before carry_guard existed: off
    if planned:  # always named, as the hand check (the defaults changed in version 8)
        cmd += " --carry-guard" if guarded else " --no-carry-guard"
    margin = float(config.get("hand_margin", 0.0))  # a dataset made before hand_margin existed: 0 (off)
    if margin > 0:
        cmd += f" --hand-margin {margin:g}"
    check = config.get("hand_check", "points")  # a dataset made before hand_check existed: points
    if planned:
        cmd += f" --hand-check {check}"
    goal = recorded_flag(config, "goal_labels")
    if goal:
        cmd += " --goal-labels"
    step = {
        "straight": "stepping straight toward the grasp's stand-off (`--label-reach straight`)",
        "clear": "stepping straight toward the grasp's stand-off, deflected smoothly around the person's "
        "hand (`--label-reach clear`)",
        "along": "stepping straight toward the grasp's stand-off, turning in proportion to the step "
        "(`--label-reach along`)",
    }.get(reach, f"stepping to the fresh path's waypoint {lead} (`--label-lead`)")
    labels = (
        "the expert's state-based label (`--labels replan`): the action it takes when it plans afresh "
        f"from the frame's state, with no memory of an earlier plan, {step}; what was executed is "
        "`executed_action`, the DAgger round `dagger_round`"
        if replan
        else f"the action the expert executed: its state-based label, planned afresh from the frame's state, "
        f"{step} (DART noise, where applied, is not in it)"
        if acts
        else "the action the expert executed from its current plan (DART noise, where applied, is not in it)"
    )
    if choice == "steady":
        labels += (
            "; the grasp aimed for is the nearest by its stand-off, turn and approach side weighed "
            "(`--grasp-choice steady`), so it rarely changes between neighbouring states"
        )
    if guarded:
        labels += (
            "; in the carry the expert checks its arm's next step against the person's hand and backs "
            "away, gripper closed (`--carry-guard`)"
        )
    if margin > 0:
        labels += (
            f"; its insert prefers a grasp whose open gripper keeps {1000 * margin:.0f} mm from the person's "
            f"hand (`--hand-margin {margin:g}`)"
        )
    if planned and check != "points":
        labels += (
            f"; {HAND_CHECK_WORDS.get(check, 'its grasp candidates are checked against the hand')} "
            f"(`--hand-check {check}`)"
        )
    if goal:
        labels += (
            "; `expert_grasp` holds the grasp each label heads for, in the frame's TCP frame (xyz, wxyz), "
            "`expert_grasp_now` that grasp on the object where the frame shows it (`expert_grasp_valid` 0 "
            "where the label has none), the targets of `--policy.goal_head` (`--goal-labels`)"
        )
    if acts and replan:
        labels += (
            "; the expert executes its state-based label each step (`--act-by-label`: memoryless, it "
            "plans afresh from every state)"
        )
    rounds = config.get("dagger_rounds") or {}
    dagger = "".join(
        f"\n  - round {k}: scenes {r['scenes']}, driven by `{r['checkpoint']}`"
        + (f" with `{json.dumps(r['policy'])}`" if r.get("policy") else "")
        + f" (the expert's label executed with probability {r['beta']}); outcomes are the driven episodes', "
        "all kept"
        for k, r in sorted(rounds.items(), key=lambda kv: int(kv[0]))
    )
    if dagger:
        dagger = f"\n- **DAgger rounds** (`genh2r-dagger`; round 0 is the expert's own episodes):{dagger}"
    wrist = int(config.get("wrist_rgb", 0))
    images = (
        f"\n  `observation.images.wrist` uint8 ({wrist}, {wrist}, 3): the wrist camera's RGB, for image "
        f"policies (evaluate them with `--env.wrist_pixels=true --env.wrist_size={wrist}`)."
        if wrist
        else ""
    )
    record = config.get("object_source_record") or {}
    skipped = record.get("skipped", [])
    objects = (
        f"the user's meshes in `{source}` ({record.get('meshes', '?')} usable"
        + (
            f"; {len(skipped)} skipped: " + "; ".join(f"`{m['path']}` ({m['reason']})" for m in skipped)
            if skipped
            else ""
        )
        + ")"
        if source is not None
        else "procedural objects (genh2r_plugin.scenes.objects)"
    )
    points = config.get("num_points", 1024)
    start, count = int(config["start"]), int(config["num_scenes"])
    scenes = config.get("scenes") or f"{start}..{start + count - 1}"
    description = f"""Human-to-robot handover demonstrations from genh2r-lerobot (the `lerobot_policy_genh2r`
LeRobot plugin, a reimplementation of GenH2R, CVPR 2024), on procedural objects and a procedural hand.

- **How it was generated**: `{cmd}`
- **Expert**: `{config["planner"]}` (privileged: object and hand poses, the future trajectory, sampled
  antipodal grasps, seeded IK, joint-space trajectory optimisation), split `{config["split"]}`, scenes
  {scenes}, objects: {objects}. Only successful episodes
  are kept unless `--keep-failures`; every attempt is in `meta/{EPISODES_FILE}` (kept episodes) and the
  generation report.
- **Expert results on these scenes**: {report.get("summary") or "n/a"}
- **Labels** (`action`): {labels}.{dagger}
- **Frames** (one per 0.13 s control step): `observation.pointcloud` int16 ({points}, 4) (xyz in the
  end-effector frame in mm, label 0 none / 1 object / 2 hand), `observation.state` (9 joints + TCP pose),
  `observation.environment_state` (privileged object and hand poses), `action` (egocentric delta pose +
  gripper), `future_object_poses` (the object's next 3 poses in the current end-effector frame),
  `past_object_motion` (the object's world motion from each of the 3 previous frames, found by the genh2r
  policy's ICP tracker from the clouds alone: its flow input, stored so training loads one frame).{images}
- **Use**: `lerobot-train --dataset.repo_id=... --policy.type=genh2r` (or act, diffusion), then
  `lerobot-eval --policy.path=... --env.type=genh2r`.
"""
    return {
        "dataset_description": description,
        "paper": PAPER,
        "citation_bibtex": CITATION,
        "license": "apache-2.0",
        "tags": ["genh2r", "handover", "point-cloud", "maniskill"],
    }


def write_card(root: Path, repo_id: str, config: dict, report: dict) -> Path:
    """The card as ``README.md`` in the dataset folder (what the Hub shows)."""
    from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata
    from lerobot.datasets.utils import create_lerobot_dataset_card

    meta = LeRobotDatasetMetadata(repo_id, root=root)
    kwargs = card_kwargs(config, report)
    tags = kwargs.pop("tags")
    card = create_lerobot_dataset_card(tags=tags, dataset_info=meta.info, repo_id=repo_id, **kwargs)
    path = Path(root) / "README.md"
    card.save(str(path))
    return path


def push_dataset(root: Path, repo_id: str, config: dict, report: dict, private: bool = False) -> None:
    """Upload through LeRobot's ``LeRobotDataset.push_to_hub``, with this card."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    kwargs = card_kwargs(config, report)
    tags = kwargs.pop("tags")
    LeRobotDataset(repo_id, root=root).push_to_hub(tags=tags, private=private, push_videos=False, **kwargs)
