"""Evaluate a teacher checkpoint against ORCA on the cells of figures 4-5, same scenes, paired intervals.

``python scripts/eval_teacher_cells.py --checkpoint runs/teacher_mix/teacher_best \
--out results/teacher_mix/eval_seed0.csv``

For every cell (kind:humans) and visibility, the teacher (DDPM, NFE 100) and ORCA run the same
fixed-seed episodes (``twin.eval``: episode k of seed s is one scene whatever the policy); each row
gives the success rates, the paired difference teacher - ORCA with its 95% interval (normal
approximation of the per-episode differences) and the goal test of issue 14. Rows are written as
each cell finishes (atomic rewrite of the CSV), so an interrupted run keeps its finished cells.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's twin and policies, not an installed copy's


@dataclass
class Args:
    """Teacher vs ORCA on fixed seeds, cell by cell."""

    checkpoint: str = "runs/teacher_mix/teacher_best"
    """teacher checkpoint stem (.safetensors + .json)"""
    cells: str = "circle:5,circle:20,square:20,square:30,circle:10,circle:15,square:5,square:10"
    """comma-separated kind:humans, evaluated in this order"""
    visibilities: str = "visible,invisible"
    """robot visibilities, comma-separated"""
    episodes: int = 500
    """episodes per cell and visibility"""
    seed: int = 0
    """seed of the episodes (0: the README's test seeds; use 100000+ while developing)"""
    nfe: int = 100
    """DDPM steps of the teacher"""
    out: str = "results/teacher_mix/eval_seed0.csv"
    """CSV of the results (rewritten after every cell)"""

    def __post_init__(self) -> None:
        from policies.training.worlds import parse_cells

        parse_cells(self.cells)
        if self.episodes < 1 or self.nfe < 1 or self.seed < 0:
            raise ValueError(f"Args: episodes and nfe must be >= 1 and seed >= 0, got {self.episodes}, {self.nfe}, "
                             f"{self.seed}")
        for vis in self.visibilities.split(","):
            if vis not in ("visible", "invisible"):
                raise ValueError(f"Args.visibilities: {vis!r} is not visible or invisible")


def main(argv: list[str] | None = None) -> None:
    import torch

    from policies.base import make_policy
    from policies.teacher.policy import load_teacher
    from policies.training import cli
    from policies.training.worlds import parse_cells
    from twin.crowd.kinematic import WorldConfig
    from twin.crowd.scenarios import ScenarioConfig
    from twin.eval.runner import evaluate
    from twin.provenance import git_commit, write_csv

    args = cli.parse(Args, argv, prog="eval_teacher_cells.py")
    torch.set_num_threads(1)
    teacher = load_teacher(checkpoint=args.checkpoint, nfe=args.nfe)
    orca = make_policy("orca")
    rows: list[dict] = []
    for cell in parse_cells(args.cells):
        for vis in args.visibilities.split(","):
            cfg = WorldConfig(scenario=ScenarioConfig(kind=cell.kind, num_humans=cell.num_humans), visibility=vis,
                              num_envs=100)
            res = {}
            for name, policy in (("teacher", teacher), ("orca", orca)):
                t0 = time.monotonic()
                r = evaluate(policy, cfg, episodes=args.episodes, seed=args.seed, progress=False)
                res[name] = (np.array([rec.success for rec in r.records], float), r.summary,
                             time.monotonic() - t0)
            diff = res["teacher"][0] - res["orca"][0]
            half = 1.96 * float(diff.std(ddof=1)) / math.sqrt(len(diff)) if len(diff) > 1 else float("nan")
            orca_success = float(res["orca"][0].mean())
            d = float(diff.mean())
            rows.append({
                "kind": cell.kind, "num_humans": cell.num_humans, "visibility": vis, "episodes": args.episodes,
                "seed": args.seed, "teacher_success": float(res["teacher"][0].mean()),
                "teacher_collision": res["teacher"][1]["collision_rate"]["mean"],
                "teacher_timeout": res["teacher"][1]["timeout_rate"]["mean"],
                "teacher_time_to_goal_s": res["teacher"][1]["mean_time_to_goal_s"]["mean"],
                "orca_success": orca_success, "orca_collision": res["orca"][1]["collision_rate"]["mean"],
                "orca_time_to_goal_s": res["orca"][1]["mean_time_to_goal_s"]["mean"],
                "diff": d, "diff_lo": d - half, "diff_hi": d + half,
                # issue 14: not below ORCA beyond the paired interval, and >= 0.95 wherever ORCA reaches 0.90
                "not_below_orca": bool(d + half >= 0.0),
                "goal_met": bool(d + half >= 0.0 and (orca_success < 0.90 or res["teacher"][0].mean() >= 0.95)),
                "teacher_wall_s": round(res["teacher"][2], 1), "orca_wall_s": round(res["orca"][2], 1),
                "checkpoint": args.checkpoint, "nfe": args.nfe, "commit": git_commit(),
            })
            write_csv(args.out, rows)
            r0 = rows[-1]
            print(f"{cell.name} {vis}: teacher {r0['teacher_success']:.3f} orca {r0['orca_success']:.3f} "
                  f"diff {d:+.3f} [{r0['diff_lo']:+.3f}, {r0['diff_hi']:+.3f}] ({r0['teacher_wall_s']:.0f} s)",
                  flush=True)


if __name__ == "__main__":
    main()
