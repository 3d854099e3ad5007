"""Fixed-seed periodic evaluation of a policy over crowd cells, its schedule and best-of selection."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from policies.training.worlds import CrowdCell

VISIBILITIES = ("visible", "invisible")


def _mean(value) -> float:
    return float(value["mean"] if isinstance(value, dict) else value)


def evaluate_cells(policy, cells: Sequence[CrowdCell], *, episodes: int, seed: int,
                   visibilities: Sequence[str] = VISIBILITIES, batch_size: int = 100) -> dict:
    """One row of fixed-seed results: episodes `seed`, `seed`+1, ... of every cell and visibility.

    Columns ``success_<cell>_<vis>``, ``collision_<cell>_<vis>``, ``timeout_<cell>_<vis>``,
    ``time_to_goal_<cell>_<vis>`` (s, NaN without a success), and their means over the cells
    ``success_<vis>``, ... (with one cell only the means are written). The same seeds give the
    same scenes every time, so rows of a run are comparable with each other and with ORCA's.
    """
    from dataclasses import replace

    from twin.crowd.kinematic import WorldConfig
    from twin.crowd.scenarios import ScenarioConfig
    from twin.eval.runner import evaluate

    row: dict = {}
    for vis in visibilities:
        per_cell = []
        for cell in cells:
            cfg = WorldConfig(scenario=ScenarioConfig(kind=cell.kind, num_humans=cell.num_humans), visibility=vis,
                              num_envs=1, autoreset=True)
            summ = evaluate(policy, replace(cfg, num_envs=min(episodes, batch_size)), episodes=episodes, seed=seed,
                            batch_size=batch_size, progress=False).summary
            values = {"success": _mean(summ["success_rate"]), "collision": _mean(summ["collision_rate"]),
                      "timeout": _mean(summ["timeout_rate"]), "time_to_goal": _mean(summ["mean_time_to_goal_s"])}
            per_cell.append(values)
            if len(cells) > 1:
                for k, v in values.items():
                    row[f"{k}_{cell.name}_{vis}"] = v
        for k in ("success", "collision", "timeout"):
            row[f"{k}_{vis}"] = float(np.mean([v[k] for v in per_cell]))
        times = [v["time_to_goal"] for v in per_cell if math.isfinite(v["time_to_goal"])]
        row[f"time_to_goal_{vis}"] = float(np.mean(times)) if times else float("nan")
    return row


def selection_score(row: dict, visibilities: Sequence[str] = VISIBILITIES) -> float:
    """Mean success over the visibilities (each already a mean over cells), ties broken by speed:
    minus 1e-3 times the mean time to goal (25 s when nothing succeeded)."""
    score = float(np.mean([float(row[f"success_{v}"]) for v in visibilities]))
    times = [float(row[f"time_to_goal_{v}"]) for v in visibilities]
    times = [t for t in times if math.isfinite(t)]
    return score - 1e-3 * (float(np.mean(times)) if times else 25.0)


@dataclass
class BestOf:
    """The best selection score seen so far (higher is better)."""

    best: float | None = None

    def offer(self, score: float) -> bool:
        """Record `score`; True when it beats every earlier one (the caller then saves the weights)."""
        if self.best is None or score > self.best:
            self.best = float(score)
            return True
        return False


@dataclass
class Every:
    """A wall-clock schedule: :meth:`due` once `minutes` have passed since the last :meth:`mark`."""

    minutes: float
    last: float = 0.0

    def due(self, now_min: float) -> bool:
        return now_min - self.last >= self.minutes

    def mark(self, now_min: float) -> None:
        self.last = float(now_min)
