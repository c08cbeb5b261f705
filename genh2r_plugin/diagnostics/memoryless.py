"""The memoryless expert: execute the state-based labels themselves, closed loop.

A policy that imitated ``HandoverPlanner.label`` perfectly would act as this expert does (the planner with
``act_by_label``): each step it executes the label planned afresh from the current state (no memory of an
earlier plan), and once the label says close, it runs the shared post-grasp script
(``post_grasp.PostGrasp``) open loop, as the policy's grasp rule does. Its S, T and AS are the ceiling of
what imitating these labels can reach.

Beside the outcome, each episode counts how often the grasp its reach labels aim for changes from one reach
step to the next, and by how much (the turn between the two grasps' orientations, the jump between their
stand-offs): a label whose target switches between neighbouring states is one a policy that cannot see
which grasp the expert picks averages (docs/results_dagger.md, section 15).
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..constants import ENV_ID
from ..demos import DEFAULT_GRASP_CHOICE, DEFAULT_LABEL_REACH
from ..demos.planners import (
    GRASP_CHOICES,
    GRASP_SCORES,
    HAND_CHECKS,
    LABEL_REACH,
    PLANNERS,
    SWITCH_CAUSES,
    HandoverPlanner,
    PlannerConfig,
    grasp_choice_fields,
)
from ..geometry import make_pose, matrix_to_axis_angle
from ..sim.metrics import EpisodeResult, compute_metrics
from ..sim.rules import Outcome

SAME_GRASP_M, SAME_GRASP_RAD = 1e-6, 1e-6  # two label targets closer than this are one grasp
FIRST_REACH_STEPS = 3  # an episode's first reach labels, which turn the gripper from its start pose


class GraspSwitches:
    """The reach labels' target grasps along one episode: how often it changes between consecutive reach
    steps, and by how much (orientation turn, stand-off jump)."""

    def __init__(self, standoff: float):
        self.to_standoff, self.previous = make_pose(translation=[0.0, 0.0, -standoff]), None  # as the expert
        self.reach_steps, self.pairs, self.turns_deg, self.jumps_m = 0, 0, [], []
        self.previous_action, self.step_changes_mm, self.turn_changes_deg = None, [], []
        self.previous_stage, self.causes = None, []
        self.label_turns_deg: list[float] = []  # each reach label's own turn, in order

    def see(
        self,
        phase: str,
        grasp: np.ndarray | None,
        action: np.ndarray | None = None,
        stage: str | None = None,
        why: Callable[[np.ndarray, str | None, str | None], str] | None = None,
    ) -> None:
        """One label: its phase, the grasp it aims for, its action (to measure how far consecutive reach
        labels differ) and the fallback stage that found its grasp; at a switch, ``why(previous grasp, its
        stage, this stage)`` names the cause (SWITCH_CAUSES; ``HandoverPlanner.passed_over``)."""
        if phase != "reach" or grasp is None:
            # a switch counts between consecutive reach steps only
            self.previous = self.previous_action = self.previous_stage = None
            return
        self.reach_steps += 1
        action = None if action is None else np.asarray(action, np.float64)
        if action is not None:
            self.label_turns_deg.append(float(np.degrees(np.linalg.norm(action[3:6]))))
            if self.previous_action is not None:
                change = action - self.previous_action
                self.step_changes_mm.append(float(1000 * np.linalg.norm(change[:3])))
                self.turn_changes_deg.append(float(np.degrees(np.linalg.norm(change[3:6]))))
        self.previous_action = action
        if self.previous is not None:
            self.pairs += 1
            turn = float(np.linalg.norm(matrix_to_axis_angle(self.previous[:3, :3].T @ grasp[:3, :3])))
            jump = float(
                np.linalg.norm((grasp @ self.to_standoff)[:3, 3] - (self.previous @ self.to_standoff)[:3, 3])
            )
            if turn > SAME_GRASP_RAD or jump > SAME_GRASP_M:
                self.turns_deg.append(float(np.degrees(turn)))
                self.jumps_m.append(jump)
                if why is not None:
                    self.causes.append(why(self.previous, self.previous_stage, stage))
        self.previous, self.previous_stage = grasp, stage

    def summary(self) -> dict:
        return {
            "reach_steps": self.reach_steps,
            "consecutive_pairs": self.pairs,
            "switches": len(self.turns_deg),
            "turns_deg": self.turns_deg,
            "standoff_jumps_m": self.jumps_m,
            "label_step_changes_mm": self.step_changes_mm,
            "label_turn_changes_deg": self.turn_changes_deg,
            "label_turns_deg": self.label_turns_deg,
            "switch_causes": self.causes,
        }


def run_episode(env, scene: int, cfg: PlannerConfig) -> dict:
    """One episode of the planner executing its own state-based labels (``act_by_label``)."""
    env.reset(options={"scene_index": scene})
    expert = HandoverPlanner(env, replace(cfg, act_by_label=True))
    phases: dict[str, int] = {}
    switches = GraspSwitches(cfg.standoff)
    while True:
        label = None
        if expert.phase != "post_grasp":
            label = expert.label()
            phases[label.phase] = phases.get(label.phase, 0) + 1
            switches.see(label.phase, label.grasp_in_object, label.action, label.stage, expert.passed_over)
        *_, terminated, truncated, info = env.step(expert.act(label))
        if terminated or truncated:
            break
    return {
        "scene_index": scene,
        "outcome": Outcome(int(info["outcome"])).label,
        "time": float(info["outcome_time"]),
        "label_phases": phases,
        # the phase the episode ended in (reach, insert or post_grasp): where a hand contact happened
        "final_phase": expert.phase,
        "post_grasp_stage": cfg.post_grasp.stage(expert.counter - 1)
        if expert.phase == "post_grasp"
        else None,
        "grasp_switches": switches.summary(),
    }


def failures_by_phase(episodes: list[dict]) -> dict[str, int]:
    """The failed episodes counted by outcome and the phase they ended in, e.g. ``hand_contact/insert`` or
    ``drop/post_grasp:carry``."""
    counts: dict[str, int] = {}
    for e in episodes:
        if e["outcome"] != Outcome.SUCCESS.label:
            stage = e.get("post_grasp_stage")
            key = f"{e['outcome']}/{e.get('final_phase', '?')}" + (f":{stage}" if stage else "")
            counts[key] = counts.get(key, 0) + 1
    return dict(sorted(counts.items()))


def switch_summary(episodes: list[dict]) -> dict:
    """Over episodes: the share of consecutive reach steps whose target grasp changes, and the median
    turn and stand-off jump of the changes."""
    steps = sum(e["grasp_switches"]["reach_steps"] for e in episodes)
    turns = [t for e in episodes for t in e["grasp_switches"]["turns_deg"]]
    jumps = [j for e in episodes for j in e["grasp_switches"]["standoff_jumps_m"]]
    pairs = max(sum(e["grasp_switches"]["consecutive_pairs"] for e in episodes), 1)
    moved = [c for e in episodes for c in e["grasp_switches"].get("label_step_changes_mm", [])]
    turns_changed = [c for e in episodes for c in e["grasp_switches"].get("label_turn_changes_deg", [])]
    causes = [c for e in episodes for c in e["grasp_switches"].get("switch_causes", [])]
    turns_each = [e["grasp_switches"].get("label_turns_deg", []) for e in episodes]
    every = [t for each in turns_each for t in each]
    first = [t for each in turns_each for t in each[:FIRST_REACH_STEPS]]
    return {
        # how far the reach labels turn: on average, in each episode's first reach steps (where the labels
        # turn the gripper from its start toward the chosen grasp; the policy hardly turns there), and in all
        "mean_label_turn_deg": float(np.mean(every)) if every else 0.0,
        "mean_first_label_turn_deg": float(np.mean(first)) if first else 0.0,
        "mean_episode_turn_deg": float(np.mean([sum(each) for each in turns_each])) if every else 0.0,
        # why the target changed (HandoverPlanner.passed_over), counted
        "switch_causes": {c: causes.count(c) for c in SWITCH_CAUSES},
        # how far consecutive reach labels' translations (mm) and rotations (deg) differ, on average
        "mean_label_step_change_mm": float(np.mean(moved)) if moved else 0.0,
        "mean_label_turn_change_deg": float(np.mean(turns_changed)) if turns_changed else 0.0,
        "reach_steps": steps,
        "switches": len(turns),
        "switch_share": len(turns) / pairs,
        "median_turn_deg": float(np.median(turns)) if turns else 0.0,
        "median_standoff_jump_m": float(np.median(jumps)) if jumps else 0.0,
    }


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--split", default="simple_test")
    ap.add_argument("--scenes", type=int, nargs=2, default=[0, 24], metavar=("START", "STOP"))
    ap.add_argument("--planner", default="landmark", choices=PLANNERS)
    ap.add_argument(
        "--label-lead", type=int, default=1, help="the waypoint of the fresh path a reach label steps to"
    )
    ap.add_argument(
        "--label-reach",
        default=DEFAULT_LABEL_REACH,
        choices=LABEL_REACH,
        help="the reach label: along (the experts' since version 7), straight (versions 5-6), clear, or path",
    )
    ap.add_argument(
        "--guard-step",
        action=argparse.BooleanOptionalAction,
        default=PlannerConfig.guard_step,
        help="the hand guard checks the arm where a straight or clear reach step would take it, not where "
        "it is (PlannerConfig.guard_step; the default since experts version 6). Version 5's experts: "
        "--no-guard-step --step-clearance 0.01",
    )
    ap.add_argument(
        "--step-clearance",
        type=float,
        default=PlannerConfig.step_clearance,
        help="metres from where the hand will be at which the guard backs the arm away",
    )
    ap.add_argument(
        "--carry-guard",
        action=argparse.BooleanOptionalAction,
        default=PlannerConfig.carry_guard,
        help="in the carry the arm's next step is checked against the hand, backing away with the gripper "
        "closed (PlannerConfig.carry_guard, the default since experts version 8; genh2r-generate's option)",
    )
    ap.add_argument(
        "--hand-margin",
        type=float,
        default=PlannerConfig.hand_margin,
        help="metres the gripper should keep from the hand at the grasp the insert goes for, where a grasp "
        "whose corridor holds the TCP keeps it (PlannerConfig.hand_margin; 0: off)",
    )
    ap.add_argument(
        "--hand-check",
        default=PlannerConfig.hand_check,
        choices=list(HAND_CHECKS),
        help="the gripper the candidates keep 6 mm from the hand with: the scene's sampled points, or also "
        "its collision shapes, in the reach and the insert, the insert only, or first where one is reachable "
        "(PlannerConfig.hand_check: points | collision | insert | prefer, the default since version 8)",
    )
    ap.add_argument(
        "--object-check",
        action=argparse.BooleanOptionalAction,
        default=PlannerConfig.object_check,
        help="only candidates whose gripper's collision shapes stay out of the object, where any does "
        "(PlannerConfig.object_check)",
    )
    ap.add_argument(
        "--wide-fallbacks",
        action=argparse.BooleanOptionalAction,
        default=PlannerConfig.wide_fallbacks,
        help="where no fallback finds a grasp among the nearest 40, the last tries every candidate, then any "
        "approach side (PlannerConfig.wide_fallbacks, since experts version 9; --no-wide-fallbacks: "
        "version 8's)",
    )
    ap.add_argument(
        "--grasp-choice",
        default=DEFAULT_GRASP_CHOICE,
        choices=list(GRASP_CHOICES),
        help="the named grasp rule (planners.GRASP_CHOICES); the five flags below replace its fields",
    )
    ap.add_argument(
        "--grasp-turn-weight",
        type=float,
        help="metres a radian of turn weighs when the nearest grasp is chosen (PlannerConfig)",
    )
    ap.add_argument(
        "--grasp-score",
        choices=GRASP_SCORES,
        help="the nearest grasp by the distance to its grasp pose or to its stand-off (PlannerConfig)",
    )
    ap.add_argument(
        "--side-min",
        type=float,
        help="the least cosine between a candidate's approach axis and the direction from the robot's base",
    )
    ap.add_argument(
        "--side-weight",
        type=float,
        help="metres per unit of (1 - that cosine) added to a candidate's distance (PlannerConfig)",
    )
    ap.add_argument(
        "--away-weight",
        type=float,
        help="metres per unit of (1 - the cosine between a candidate's approach axis and the object-to-palm "
        "direction) added to its distance: come in from the side opposite the hand (PlannerConfig)",
    )
    ap.add_argument("--out", type=Path, default=Path("outputs/diagnose/memoryless.json"))


def grasp_rule(a: argparse.Namespace) -> dict:
    """The grasp rule's PlannerConfig fields: the named choice's, each replaced where its flag is given."""
    rule = grasp_choice_fields(a.grasp_choice)
    for name in rule:
        if getattr(a, name, None) is not None:
            rule[name] = getattr(a, name)
    return rule


def planner_config(a: argparse.Namespace) -> PlannerConfig:
    """The expert the probe runs, from its flags."""
    return PlannerConfig(
        a.planner,
        label_lead=a.label_lead,
        label_reach=a.label_reach,
        guard_step=a.guard_step,
        step_clearance=a.step_clearance,
        carry_guard=a.carry_guard,
        hand_margin=a.hand_margin,
        hand_check=a.hand_check,
        object_check=a.object_check,
        wide_fallbacks=a.wide_fallbacks,
        **grasp_rule(a),
    )


def run(a: argparse.Namespace) -> dict:
    import gymnasium as gym
    import torch
    from tqdm import tqdm

    start, stop = a.scenes
    if not 0 <= start < stop:
        raise ValueError(f"--scenes START STOP must satisfy 0 <= START < STOP, got {start} {stop}")
    if a.step_clearance < 0:
        raise ValueError(f"--step-clearance must be >= 0 metres (0: no guard), got {a.step_clearance}")
    cfg = planner_config(a)  # a bad value fails before the env starts
    torch.set_num_threads(1)
    env = gym.make(ENV_ID, split=a.split, camera="raycast")
    scenes = tqdm(range(start, stop), desc=f"memoryless {a.planner} on {a.split}", unit="scene")
    episodes = [run_episode(env, s, cfg) for s in scenes]
    env.close()
    metrics = compute_metrics([EpisodeResult(e["outcome"], e["time"]) for e in episodes])
    print(metrics.summary())
    print(
        "failures by the phase they ended in: "
        + ", ".join(f"{k} {n}" for k, n in failures_by_phase(episodes).items())
    )
    switches = switch_summary(episodes)
    print(
        f"reach labels: the target grasp changed {switches['switches']} times in "
        f"{switches['reach_steps']} reach steps ({100 * switches['switch_share']:.1f} % of consecutive "
        "pairs); "
        f"median turn {switches['median_turn_deg']:.1f} deg, median stand-off jump "
        f"{100 * switches['median_standoff_jump_m']:.1f} cm; consecutive reach labels differ by "
        f"{switches['mean_label_step_change_mm']:.1f} mm and "
        f"{switches['mean_label_turn_change_deg']:.1f} deg on average"
    )
    print("why it changed: " + ", ".join(f"{c} {n}" for c, n in switches["switch_causes"].items()))
    print(
        f"reach labels turn {switches['mean_label_turn_deg']:.1f} deg a step, "
        f"{switches['mean_first_label_turn_deg']:.1f} in an episode's first {FIRST_REACH_STEPS}, "
        f"{switches['mean_episode_turn_deg']:.1f} in an episode"
    )
    return {
        "split": a.split,
        "planner": a.planner,
        "label_lead": a.label_lead,
        "label_reach": a.label_reach,
        "guard_step": a.guard_step,
        "step_clearance": a.step_clearance,
        "carry_guard": a.carry_guard,
        "hand_margin": a.hand_margin,
        "hand_check": a.hand_check,
        "object_check": a.object_check,
        "wide_fallbacks": a.wide_fallbacks,
        "grasp_choice": a.grasp_choice,
        **grasp_rule(a),
        "metrics": metrics.to_dict(),
        "failures_by_phase": failures_by_phase(episodes),
        "grasp_switches": switches,
        "episodes": episodes,
    }
