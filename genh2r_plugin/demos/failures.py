"""Why an expert episode failed, by phase: what ``genh2r-generate`` records for every planner episode and
``scripts/expert_table.py`` tallies ("When the experts fail" in ``docs/expert_table.md``).

The trace is read from the planner while it acts: the phase it ended in, whether it ever held a reachable,
hand-clear grasp, and how far the TCP moved in the episode's last second. It is the raw record; the cause
is derived from it (``failure_cause``), so a new breakdown never needs the episodes rerun.
"""

from __future__ import annotations

from collections import Counter, deque
from collections.abc import Iterable
from dataclasses import asdict, dataclass

import numpy as np

from ..constants import CONTROL_DT

# Seconds of the episode's end over which the TCP's motion tells a waiting timeout from a moving one, and
# the motion below which it was waiting (the planner's wait and ready steps are 0 and <= 3 cm a step).
LAST_WINDOW_S = 1.0
WAITING_MOTION = 0.01  # metres in the last LAST_WINDOW_S

NO_GRASP = "no reachable hand-clear grasp"
FAILURE_CAUSES = (
    NO_GRASP,
    "hand contact while reaching",
    "hand contact while inserting",
    "hand contact after the close",
    "drop before the close",
    "drop at the close",
    "timeout while waiting",
    "timeout while moving",
    "timeout after the close",
)


@dataclass(frozen=True)
class ExpertTrace:
    """What the planner was doing when its episode ended."""

    phase: str  # HandoverPlanner.phase at the end: reach | insert | post_grasp
    grasp_found: bool  # it held a reachable, hand-clear grasp at some step
    last_motion: float  # metres the TCP moved over the last LAST_WINDOW_S

    def to_dict(self) -> dict:
        return asdict(self)


class TraceRecorder:
    """Follows one planner episode step by step (``observe`` after each ``act``)."""

    def __init__(self):
        self._tcp = deque(maxlen=max(2, round(LAST_WINDOW_S / CONTROL_DT) + 1))
        self._grasp_found = False

    def observe(self, planner, tcp_position: np.ndarray) -> None:
        self._grasp_found = self._grasp_found or planner.grasp_in_object is not None
        self._tcp.append(np.asarray(tcp_position, np.float64))

    def trace(self, planner) -> ExpertTrace:
        path = np.asarray(self._tcp)
        motion = float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum()) if len(path) > 1 else 0.0
        return ExpertTrace(planner.phase, self._grasp_found, motion)


def failure_cause(outcome: str, trace: dict | ExpertTrace) -> str | None:
    """One of ``FAILURE_CAUSES`` for a failed episode; None for a success."""
    t = trace if isinstance(trace, ExpertTrace) else ExpertTrace(**trace)
    if outcome == "success":
        return None
    if not t.grasp_found:
        return NO_GRASP
    closed = t.phase == "post_grasp"
    if outcome == "hand_contact":
        return {"reach": "hand contact while reaching", "insert": "hand contact while inserting"}.get(
            t.phase, "hand contact after the close"
        )
    if outcome == "drop":
        return "drop at the close" if closed else "drop before the close"
    if outcome == "timeout":
        if closed:
            return "timeout after the close"
        return "timeout while waiting" if t.last_motion < WAITING_MOTION else "timeout while moving"
    raise ValueError(f"unknown outcome {outcome!r}; allowed: success, hand_contact, drop, timeout")


def failure_counts(attempts: Iterable[dict]) -> tuple[int, dict[str, int]]:
    """(how many attempts carry a trace, failures per cause in ``FAILURE_CAUSES`` order) of a generation
    state's attempts; attempts recorded before the traces existed have none and are left out."""
    traced = [a for a in attempts if "trace" in a]
    causes = Counter(failure_cause(a["outcome"], a["trace"]) for a in traced)
    return len(traced), {c: causes[c] for c in FAILURE_CAUSES}
