"""Paper figure 2 and the teacher's scenario sweep, both from fixed test seeds.

``fig2``: success rate and average (discounted) return of the teacher at NFE 2, 3, 4, 5 and 100
for circle crossing with 20 humans and square crossing with 30 humans, robot visible and
invisible, 500 episodes per point. The paper reduces the NFE "with conventional ODE": the few-step
points are computed with both DDIM (eta = 0, the probability-flow ODE) and sub-sampled DDPM.
NFE 100 is the teacher as trained (DDPM ancestral, 100 steps).

``sweep``: NFE 100 DDPM on circle 5/10/15/20 and square 5/10/20/30 humans, visible and invisible.

``headline``: the issue's goals, circle crossing with 5 humans at NFE 100 (DDPM and DDIM).

Outputs under ``results/teacher/``: headline.csv/.json, fig2.csv, fig2.png, sweep.csv, sweep.json (each row with 95%
intervals; the JSON also holds the resolved settings and the checkpoint's SHA-256).

    python scripts/paper_fig2.py headline fig2 sweep --episodes 500
"""

from __future__ import annotations

import csv
import json
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's twin and policies, not an installed copy's

from policies.checkpoint import read_metadata
from policies.teacher.policy import DEFAULT_CHECKPOINT, load_teacher

OUT = Path(__file__).resolve().parent.parent / "results" / "teacher"
FIG2_SCENES = (("circle", 20), ("square", 30))
FIG2_NFE = (2, 3, 4, 5, 100)
SWEEP_SCENES = (("circle", 5), ("circle", 10), ("circle", 15), ("circle", 20),
                ("square", 5), ("square", 10), ("square", 20), ("square", 30))
FIELDS = ("kind", "num_humans", "visibility", "sampler", "nfe", "episodes", "seed",
          "success", "success_lo", "success_hi", "collision", "timeout",
          "return", "return_lo", "return_hi", "time_to_goal_s", "time_to_goal_lo", "time_to_goal_hi", "wall_s")


def run_point(kind: str, num_humans: int, visibility: str, sampler: str, nfe: int, *, episodes: int, seed: int,
              checkpoint: Path, cache: dict) -> dict:
    """One evaluation (fixed seeds), as a flat row with 95% intervals; cached by its settings."""
    from twin.crowd.kinematic import WorldConfig
    from twin.crowd.scenarios import ScenarioConfig
    from twin.eval.runner import evaluate

    key = (kind, num_humans, visibility, sampler, nfe, episodes, seed)
    if key in cache:
        return cache[key]
    policy = load_teacher(nfe=nfe, sampler=sampler, checkpoint=checkpoint)
    cfg = WorldConfig(scenario=ScenarioConfig(kind=kind, num_humans=num_humans), visibility=visibility)
    t0 = time.perf_counter()
    s = evaluate(policy, cfg, episodes=episodes, seed=seed, progress=False).summary
    row = {
        "kind": kind, "num_humans": num_humans, "visibility": visibility, "sampler": sampler, "nfe": nfe,
        "episodes": episodes, "seed": seed,
        "success": s["success_rate"]["mean"], "success_lo": s["success_rate"]["ci95"][0],
        "success_hi": s["success_rate"]["ci95"][1], "collision": s["collision_rate"]["mean"],
        "timeout": s["timeout_rate"]["mean"], "return": s["mean_return"]["mean"],
        "return_lo": s["mean_return"]["ci95"][0], "return_hi": s["mean_return"]["ci95"][1],
        "time_to_goal_s": s["mean_time_to_goal_s"]["mean"], "time_to_goal_lo": s["mean_time_to_goal_s"]["ci95"][0],
        "time_to_goal_hi": s["mean_time_to_goal_s"]["ci95"][1], "wall_s": round(time.perf_counter() - t0, 1),
    }
    print(" ".join(f"{k}={row[k]:.3f}" if isinstance(row[k], float) else f"{k}={row[k]}" for k in FIELDS), flush=True)
    cache[key] = row
    return row


def write_rows(path: Path, rows: list[dict]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=FIELDS)
        w.writeheader()
        w.writerows(rows)


def provenance(checkpoint: Path, episodes: int, seed: int) -> dict:
    meta = read_metadata(checkpoint)
    return {"checkpoint": str(Path(checkpoint).name), "weights_sha256": meta["weights_sha256"],
            "git_commit_of_training": meta.get("git_commit"), "episodes": episodes, "seed": seed,
            "command": "python " + " ".join(["scripts/paper_fig2.py", *sys.argv[1:]])}


def fig2(*, episodes: int, seed: int, checkpoint: Path, cache: dict, out: Path = OUT) -> list[dict]:
    rows = []
    for kind, n in FIG2_SCENES:
        for vis in ("visible", "invisible"):
            for nfe in FIG2_NFE:
                for sampler in (("ddpm",) if nfe == 100 else ("ddim", "ddpm")):
                    rows.append(run_point(kind, n, vis, sampler, nfe, episodes=episodes, seed=seed,
                                          checkpoint=checkpoint, cache=cache))
    write_rows(out / "fig2.csv", rows)
    plot_fig2(rows, out / "fig2.png")
    return rows


def plot_fig2(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(10, 7), sharex=True)
    x_of = {nfe: i for i, nfe in enumerate(FIG2_NFE)}
    for col, (kind, n) in enumerate(FIG2_SCENES):
        for row_i, (metric, label) in enumerate((("success", "success rate"), ("return", "average return"))):
            ax = axes[row_i, col]
            for vis, color in (("visible", "tab:blue"), ("invisible", "tab:orange")):
                for sampler, style in (("ddim", "-"), ("ddpm", "--")):
                    pts = [r for r in rows if r["kind"] == kind and r["num_humans"] == n and r["visibility"] == vis
                           and (r["sampler"] == sampler or r["nfe"] == 100)]
                    pts.sort(key=lambda r: r["nfe"])
                    xs = [x_of[r["nfe"]] for r in pts]
                    ys = [r[metric] for r in pts]
                    lo = [r[f"{metric}_lo"] for r in pts]
                    hi = [r[f"{metric}_hi"] for r in pts]
                    alpha = 1.0 if vis == "visible" else 0.55
                    ax.plot(xs, ys, style, marker="o", color=color, alpha=alpha,
                            label=f"{vis}, {sampler.upper()} (NFE 100: DDPM)")
                    ax.fill_between(xs, lo, hi, color=color, alpha=0.12)
            ax.set_title(f"{kind} crossing, {n} humans")
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
            ax.set_xticks(range(len(FIG2_NFE)), [str(v) for v in FIG2_NFE])
            if row_i == 1:
                ax.set_xlabel("NFE (denoising steps)")
    axes[0, 0].legend(fontsize=7, loc="lower right")
    fig.suptitle(f"QSM teacher: success and return vs NFE ({rows[0]['episodes']} test episodes per point, 95% CI)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def sweep(*, episodes: int, seed: int, checkpoint: Path, cache: dict, out: Path = OUT) -> list[dict]:
    rows = [run_point(kind, n, vis, "ddpm", 100, episodes=episodes, seed=seed, checkpoint=checkpoint, cache=cache)
            for kind, n in SWEEP_SCENES for vis in ("visible", "invisible")]
    write_rows(out / "sweep.csv", rows)
    (out / "sweep.json").write_text(json.dumps({"provenance": provenance(checkpoint, episodes, seed),
                                                "rows": rows}, indent=2) + "\n")
    return rows


def headline(*, episodes: int, seed: int, checkpoint: Path, cache: dict, out: Path = OUT) -> list[dict]:
    """The issue's goals: circle crossing, 5 humans, NFE 100, visible and invisible (DDPM and DDIM)."""
    rows = [run_point("circle", 5, vis, sampler, 100, episodes=episodes, seed=seed, checkpoint=checkpoint,
                      cache=cache) for sampler in ("ddpm", "ddim") for vis in ("visible", "invisible")]
    write_rows(out / "headline.csv", rows)
    (out / "headline.json").write_text(json.dumps({"provenance": provenance(checkpoint, episodes, seed),
                                                   "rows": rows}, indent=2) + "\n")
    return rows


def main(argv: list[str]) -> None:
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("tasks", nargs="*", default=["headline", "fig2", "sweep"],
                        choices=["headline", "fig2", "sweep"])
    parser.add_argument("--episodes", type=int, default=500, help="episodes per point (test seeds 0..N-1)")
    parser.add_argument("--seed", type=int, default=0, help="evaluation seed (the test seeds: 0)")
    parser.add_argument("--checkpoint", type=Path, default=DEFAULT_CHECKPOINT, help="teacher checkpoint stem")
    parser.add_argument("--out", type=Path, default=OUT, help="output folder")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    cache: dict = {}
    for task in args.tasks or ["headline", "fig2", "sweep"]:
        fn = {"headline": headline, "fig2": fig2, "sweep": sweep}[task]
        fn(episodes=args.episodes, seed=args.seed, checkpoint=args.checkpoint, cache=cache, out=args.out)
    (args.out / "fig2_provenance.json").write_text(
        json.dumps(provenance(args.checkpoint, args.episodes, args.seed), indent=2) + "\n")


if __name__ == "__main__":
    main(sys.argv[1:])
