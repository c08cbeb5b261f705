"""HandoverSim's metrics from a list of episode outcomes: S, T, AS, the failure breakdown and the
success-vs-time curve (SPEC section 2).

AS = integral over t in [0, 1] of Success(t), where Success(t) counts successes completed within
t * T_max; equivalently the mean over all episodes of (1 - t_i / T_max) for successes and 0 otherwise.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np

from .rules import T_MAX, Outcome


@dataclass(frozen=True)
class EpisodeResult:
    outcome: str  # "success", "hand_contact", "drop" or "timeout"
    time: float  # seconds at which the outcome was decided
    planning_time: float = 0.0  # mean policy/planner time per step, seconds
    close_time: float = float("nan")  # when the gripper was first told to close (nan: never)
    release_time: float = float("nan")  # when the person let go of the object (nan: never)

    @classmethod
    def from_record(cls, record: dict) -> EpisodeResult:
        """From an episode as ``genh2r_metrics.json`` stores it (a time that never came is null there;
        records written before a field existed lack it)."""
        times = {k: record.get(k) for k in ("close_time", "release_time")}
        return cls(
            record["outcome"],
            record["time"],
            record.get("planning_time", 0.0),
            **{k: float("nan") if v is None else v for k, v in times.items()},
        )


@dataclass(frozen=True)
class HandoverMetrics:
    num_episodes: int
    success_rate: float  # S, percent
    mean_success_time: float  # T, seconds (nan without successes)
    average_success: float  # AS, percent
    hand_contact_rate: float
    drop_rate: float
    timeout_rate: float
    counts: dict[str, int]
    mean_planning_time: float

    def to_dict(self) -> dict:
        return asdict(self)

    def summary(self) -> str:
        """HandoverSim's one-line report."""
        n, c = self.num_episodes, self.counts
        return (
            f"{self.success_rate:.2f} ({c['success']}/{n}) | exec {self.mean_success_time:.3f} s | "
            f"plan {self.mean_planning_time:.3f} s | AS {self.average_success:.2f} | "
            f"hand contact {self.hand_contact_rate:.2f} ({c['hand_contact']}/{n}) | "
            f"drop {self.drop_rate:.2f} ({c['drop']}/{n}) | "
            f"timeout {self.timeout_rate:.2f} ({c['timeout']}/{n})"
        )


OUTCOMES = tuple(o.label for o in Outcome if o != Outcome.RUNNING)


def compute_metrics(results: Sequence[EpisodeResult], t_max: float = T_MAX) -> HandoverMetrics:
    """S, T, AS and the failure shares of ``results`` (an empty list is an error)."""
    if not results:
        raise ValueError("compute_metrics needs at least one episode")
    for r in results:
        if r.outcome not in OUTCOMES:
            raise ValueError(f"unknown outcome {r.outcome!r}; allowed: {list(OUTCOMES)}")
    n = len(results)
    counts = {k: sum(r.outcome == k for r in results) for k in OUTCOMES}
    times = np.array([r.time for r in results if r.outcome == "success"])
    return HandoverMetrics(
        num_episodes=n,
        success_rate=100.0 * counts["success"] / n,
        mean_success_time=float(times.mean()) if len(times) else float("nan"),
        average_success=100.0 * float(np.clip(1 - times / t_max, 0, 1).sum()) / n,
        hand_contact_rate=100.0 * counts["hand_contact"] / n,
        drop_rate=100.0 * counts["drop"] / n,
        timeout_rate=100.0 * counts["timeout"] / n,
        counts=counts,
        mean_planning_time=float(np.mean([r.planning_time for r in results])),
    )


def metrics_of_records(records: Sequence[dict], t_max: float = T_MAX) -> HandoverMetrics:
    """``compute_metrics`` of episodes as a metrics file lists them (``genh2r_metrics.json``'s ``episodes``):
    one way to pool evaluations made in parts."""
    return compute_metrics([EpisodeResult.from_record(r) for r in records], t_max)


def success_curve(
    results: Sequence[EpisodeResult], t_max: float = T_MAX, num: int = 101
) -> tuple[np.ndarray, np.ndarray]:
    """(t / T_max, Success(t)): the share of episodes that succeeded within t * T_max; its integral is AS."""
    ts = np.linspace(0, 1, num)
    times = np.array([r.time for r in results if r.outcome == "success"])
    return ts, np.array([(times <= t * t_max).sum() / len(results) for t in ts])


def failure_phases(results: Sequence[EpisodeResult]) -> dict[str, dict[str, int]]:
    """Each failure split by when it happened relative to the policy's first close command, which tells a
    bad approach from a bad grasp: hand contact before / after the close; a drop whose object the
    person let go of before the close (knocked loose by a finger pad on the way in) / after it; a
    timeout that never closed / closed and carried nothing."""

    def before(t: float, close: float) -> bool:
        return np.isnan(close) or (not np.isnan(t) and t < close)

    phases = {
        "hand_contact": {"before_close": 0, "after_close": 0},
        "drop": {"released_before_close": 0, "released_after_close": 0},
        "timeout": {"never_closed": 0, "closed": 0},
    }
    for r in results:
        if r.outcome == "hand_contact":
            phases["hand_contact"]["before_close" if before(r.time, r.close_time) else "after_close"] += 1
        elif r.outcome == "drop":
            early = before(r.release_time, r.close_time)
            phases["drop"]["released_before_close" if early else "released_after_close"] += 1
        elif r.outcome == "timeout":
            phases["timeout"]["never_closed" if np.isnan(r.close_time) else "closed"] += 1
    return phases
