"""Compare teacher training runs: periodic-evaluation success and time to goal against wall-clock minutes.

    python scripts/plot_teacher_runs.py --runs runs/teacher runs/teacher_disk --labels "box" "disk" \
        --out results/teacher/runs.png

Reads each run's ``eval.csv`` (150 validation episodes per visibility, seeds from 100000, NFE 100)
and copies it next to the figure as ``<out stem>_<label>.csv`` so the comparison stays in the
repository after the run folders are gone.
"""

from __future__ import annotations

import argparse
import csv
import re
import shutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's twin and policies, not an installed copy's


def read(path: Path) -> list[dict]:
    with open(path) as f:
        return list(csv.DictReader(f))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=Path, nargs="+", required=True, help="run folders with eval.csv")
    parser.add_argument("--labels", nargs="+", required=True, help="one label per run")
    parser.add_argument("--out", type=Path, required=True, help="PNG path")
    args = parser.parse_args()
    if len(args.labels) != len(args.runs):
        parser.error(f"--labels needs one label per run ({len(args.runs)}), got {len(args.labels)}")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 4))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    for run, label in zip(args.runs, args.labels, strict=True):
        eval_csv = run / "eval.csv"
        if not eval_csv.is_file():
            raise SystemExit(f"{eval_csv} does not exist")
        rows = read(eval_csv)
        slug = re.sub(r"[^a-z0-9]+", "_", label.lower()).strip("_")
        shutil.copyfile(eval_csv, args.out.with_name(f"{args.out.stem}_{slug}.csv"))
        minutes = [float(r["minutes"]) for r in rows]
        success = [0.5 * (float(r["success_visible"]) + float(r["success_invisible"])) for r in rows]
        times = [0.5 * (float(r["time_to_goal_visible"]) + float(r["time_to_goal_invisible"])) for r in rows]
        (line,) = axes[0].plot(minutes, success, "-o", ms=3, label=label)
        axes[1].plot(minutes, times, "-o", ms=3, color=line.get_color(), label=label)
    axes[0].axhline(0.985, color="k", ls=":", lw=1, label="goal (0.99 visible, 0.98 invisible)")
    axes[1].axhline(11.5, color="k", ls=":", lw=1, label="goal 11.5 s")
    axes[0].set_ylabel("success (mean of visible and invisible)")
    axes[1].set_ylabel("mean time to goal (s)")
    for ax in axes:
        ax.set_xlabel("training wall-clock (minutes)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    axes[0].set_ylim(-0.02, 1.02)
    fig.suptitle("teacher runs: periodic evaluation, 150 validation episodes per visibility, NFE 100", fontsize=9)
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
