"""Benchmark `twin sweep`: wall-clock of the same grid with 1 and 2 worker processes, and the speed-up.

    python scripts/bench_sweep.py --out results/sweep/bench_sweep.json

Two grids, each about a minute of work for one worker so that the workers' start-up (spawned
processes import torch, numba and MuJoCo: seconds each) does not decide the ratio: kinematic
cells (``twin eval`` runs: orca and straight x 5/10/20 humans x 4 seeds, 2000 episodes each) and
twin cells (``twin validate`` runs on the capsule wheels: orca x 2/5 humans x 4 seeds, 16 episodes
each). Each grid runs into a fresh folder with 1 and then 2 workers, repeated
(interleaved); the speed-up is the ratio of median wall-clock times, worker start-up included
(``speedup_2_workers``). Spawned workers first import torch, numba and MuJoCo and compile their
kernels, which a long sweep pays once: ``speedup_2_workers_steady`` compares the spans from the
first cell's start to the last cell's end instead, and ``cpu_share_per_worker`` (cells' CPU
seconds over span x workers) says how much of a core each worker actually got.
The CSVs of both worker counts are compared (they must be identical). Keep the machine otherwise
idle: with other jobs on the second core a second worker cannot give 2x.
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's twin and policies, not an installed copy's

from policies.base import make_policy
from twin.eval.sweep import SweepGrid, run_sweep


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--grids", default="kinematic,twin")
    args = parser.parse_args()
    from twin.eval.runner import machine_info
    from twin.paths import check_output_file

    check_output_file(args.out, suffixes=(".json",))
    grids = {
        "kinematic": SweepGrid(policies=("orca", "straight"), humans=(5, 10, 20), seeds=(0, 1, 2, 3),
                               episodes=2000),
        "twin": SweepGrid(worlds=("twin",), policies=("orca",), humans=(2, 5), seeds=(0, 1, 2, 3), wheels=("fast",),
                          episodes=16, device_profile="zero"),
    }
    load_before = machine_info()["load_average_1min"]
    results = []
    tmp = Path(tempfile.mkdtemp(prefix="bench_sweep_"))
    for name in args.grids.split(","):
        grid = grids[name]
        times = {1: [], 2: []}
        spans = {1: [], 2: []}
        share = {1: [], 2: []}
        csvs = {}
        for r in range(args.repeats):
            for workers in (1, 2):
                out = tmp / f"{name}_{workers}_{r}"
                t0 = time.perf_counter()
                res = run_sweep(grid, out, policy_factory=make_policy, workers=workers, progress=False, plots=False)
                times[workers].append(time.perf_counter() - t0)
                cells = res.timing.values()
                span = max(c["finished_at"] for c in cells) - min(c["started_at"] for c in cells)
                spans[workers].append(span)
                share[workers].append(sum(c["cpu_s"] for c in cells) / (span * workers))
                csvs[workers] = res.csv_path.read_text()
                print(json.dumps({"grid": name, "workers": workers, "repeat": r, "wall_s": round(times[workers][-1], 2),
                                  "span_s": round(span, 2), "cpu_share": round(share[workers][-1], 2),
                                  "load_1min": machine_info()["load_average_1min"]}), flush=True)
                shutil.rmtree(out)
        m1, m2 = statistics.median(times[1]), statistics.median(times[2])
        results.append({"grid": name, "cells": len(grid.cells()), "episodes_per_cell": grid.episodes,
                        "wall_s_1_worker": m1, "wall_s_2_workers": m2, "speedup_2_workers": m1 / m2,
                        "speedup_2_workers_steady": statistics.median(spans[1]) / statistics.median(spans[2]),
                        "cpu_share_per_worker_1": statistics.median(share[1]),
                        "cpu_share_per_worker_2": statistics.median(share[2]),
                        "runs_1": times[1], "runs_2": times[2], "spans_1": spans[1], "spans_2": spans[2],
                        "csv_identical": csvs[1] == csvs[2]})
    shutil.rmtree(tmp, ignore_errors=True)
    payload = {"results": results, "goal_speedup": 1.8, "load_average_1min_before": load_before,
               "machine": machine_info()}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(payload, indent=2) + "\n")
    print(json.dumps({r["grid"]: round(r["speedup_2_workers"], 2) for r in results}))


if __name__ == "__main__":
    main()
