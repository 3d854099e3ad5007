"""Summary statistics with 95% confidence intervals for per-episode records."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from scipy import stats


def proportion_ci(successes: int, n: int, confidence: float = 0.95) -> dict:
    """Mean and Wilson score interval of a binomial proportion."""
    if n == 0:
        return {"mean": float("nan"), "ci95": [float("nan"), float("nan")], "n": 0}
    ci = stats.binomtest(int(successes), int(n)).proportion_ci(confidence_level=confidence, method="wilson")
    return {"mean": successes / n, "ci95": [float(ci.low), float(ci.high)], "n": int(n)}


def mean_ci(values: Sequence[float], confidence: float = 0.95) -> dict:
    """Mean and Student-t interval of the finite entries of `values`."""
    x = np.asarray([v for v in values if math.isfinite(v)], dtype=np.float64)
    n = x.size
    if n == 0:
        return {"mean": float("nan"), "ci95": [float("nan"), float("nan")], "n": 0}
    mean = float(x.mean())
    if n == 1:
        return {"mean": mean, "ci95": [mean, mean], "n": 1}
    half = float(stats.t.ppf(0.5 + confidence / 2, n - 1) * x.std(ddof=1) / math.sqrt(n))
    return {"mean": mean, "ci95": [mean - half, mean + half], "n": int(n)}


def summarize(records: Sequence) -> dict:
    """The evaluation contract: rates, times and returns, each {"mean", "ci95", "n"}.

    mean_time_to_goal_s is averaged over successful episodes only (CrowdNav's convention).
    """
    n = len(records)
    count = lambda key: sum(bool(getattr(r, key)) for r in records)  # noqa: E731
    return {
        "episodes": n,
        "success_rate": proportion_ci(count("success"), n),
        "collision_rate": proportion_ci(count("collision"), n),
        "timeout_rate": proportion_ci(count("timeout"), n),
        "mean_time_to_goal_s": mean_ci([r.time_to_goal_s for r in records]),
        "mean_return": mean_ci([r.discounted_return for r in records]),
        "discomfort_frequency": mean_ci([r.discomfort_frequency for r in records]),
        "min_distance_m": mean_ci([r.min_distance_m for r in records]),
        "path_length_m": mean_ci([r.path_length_m for r in records]),
    }
