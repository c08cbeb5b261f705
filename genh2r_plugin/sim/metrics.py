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


def success_curve(
    results: Sequence[EpisodeResult], t_max: float = T_MAX, num: int = 101
) -> tuple[np.ndarray, np.ndarray]:
    """(t / T_max, Success(t)): the share of episodes that succeeded within t * T_max; its integral is AS."""
    ts = np.linspace(0, 1, num)
    times = np.array([r.time for r in results if r.outcome == "success"])
    return ts, np.array([(times <= t * t_max).sum() / len(results) for t in ts])
