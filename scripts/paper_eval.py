"""Paper figures 3, 4 and 5 for the teacher and its students, from the shipped weights.

    python scripts/paper_eval.py figures --episodes 500        # figures 4 (visible) and 5 (invisible) + table
    python scripts/paper_eval.py trajectories                  # figure 3: 10 sampled rollouts per method
    python scripts/paper_eval.py figures trajectories --quick  # minutes: 50 episodes a point, fewer scenes

Every policy runs the same fixed-seed scenes (``twin.eval.runner.evaluate``, seed 0, episode k =
the same scene and per-episode noise stream for every policy), so student-minus-teacher
differences are paired: the table gives the mean per-episode difference with a 95% paired
(Student-t) interval. Per-episode outcomes are cached under ``results/distill/episodes/`` (a
rerun only computes what is missing). Outputs under ``results/distill/``: ``fig45.csv``,
``fig4.png``, ``fig5.png``, ``paired_diff.csv`` / ``.md``, ``fig3_*.png``, ``paper_eval.json``.
"""

from __future__ import annotations

import argparse
import csv
import functools
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

OUT = ROOT / "results" / "distill"
#: (label, registry name, options): the six lines of figures 4 and 5.
POLICIES: tuple[tuple[str, str, dict], ...] = (
    ("teacher_qsm", "teacher_qsm", {"nfe": 100, "sampler": "ddpm"}),
    ("teacher_ode3", "teacher_qsm", {"nfe": 3, "sampler": "ddim"}),
    ("student_flow", "student_flow", {}),
    ("rectified_flow", "rectified_flow", {}),
    ("consistency", "consistency", {}),
    ("bc_gaussian", "bc_gaussian", {}),
)
SCENES = (("circle", 5), ("circle", 10), ("circle", 15), ("circle", 20),
          ("square", 5), ("square", 10), ("square", 20), ("square", 30))
QUICK_SCENES = (("circle", 5), ("circle", 20), ("square", 30))
EPISODE_FIELDS = ("episode_id", "success", "collision", "timeout", "discounted_return", "time_to_goal_s")
STYLE: dict = {"teacher_qsm": ("k", "-"), "teacher_ode3": ("tab:gray", "--"), "student_flow": ("tab:red", "-"),
         "rectified_flow": ("tab:blue", "-"), "consistency": ("tab:green", "-"), "bc_gaussian": ("tab:purple", ":")}


#: Ablations of the student flow (``scripts/distill.py --ablations``): stage folder of the shipped teacher's run.
ABLATIONS = {"flow_unpaired": "flow_unpaired", "flow_paired_ode": "flow_paired_ode", "prior_diag": "prior_diag"}
STYLE_ABLATION = {"flow_unpaired": ("tab:olive", "-."), "flow_paired_ode": ("tab:cyan", "-."),
                  "prior_diag": ("tab:pink", ":")}


#: One-step variants of the shipped students (same weights; ``make_policy(name, steps=1)``).
ONE_STEP = {"student_flow_1step": "student_flow", "consistency_1step": "consistency"}
STYLE_ABLATION.update({"student_flow_1step": ("tab:brown", "--"), "consistency_1step": ("tab:olive", "--")})


def teacher_run_dir() -> Path:
    from policies.checkpoint import read_metadata

    sha = read_metadata(ROOT / "policies" / "checkpoints" / "teacher_qsm")["weights_sha256"]
    return ROOT / "runs" / "distill" / sha[:12]


@functools.cache
def load(label: str):
    """The policy of a label, built once per process (every cell and the episode cache's weights tag reuse it)."""
    from policies.base import make_policy

    if label in ONE_STEP:
        return make_policy(ONE_STEP[label], steps=1)
    if label in ABLATIONS:
        kind = "bc_gaussian" if label == "prior_diag" else "student_flow"
        return make_policy(kind, checkpoint=teacher_run_dir() / ABLATIONS[label] / "final",
                           teacher=ROOT / "policies" / "checkpoints" / "teacher_qsm")
    name, options = next((n, o) for lab, n, o in POLICIES if lab == label)
    return make_policy(name, **options)


def episodes_of(label: str, kind: str, n: int, vis: str, episodes: int, seed: int, cache_dir: Path) -> list[dict]:
    """Per-episode outcomes of one policy on one cell (cached; a cached run with more episodes is reused).

    The cache file is named by the policy's weights (the first 12 hex digits of their SHA-256), so
    re-trained weights never reuse another policy's episodes.
    """
    from twin.crowd.kinematic import WorldConfig
    from twin.crowd.scenarios import ScenarioConfig
    from twin.eval.runner import evaluate

    policy = load(label)
    weights = getattr(policy, "metadata", {}).get("weights_sha256", "analytic")[:12]
    path = cache_dir / f"{label}_{weights}_{kind}{n}_{vis}_seed{seed}.csv"
    if path.is_file():
        with open(path) as f:
            rows = [{k: float(v) for k, v in r.items()} for r in csv.DictReader(f)]
        if len(rows) >= episodes:
            return rows[:episodes]
    cfg = WorldConfig(scenario=ScenarioConfig(kind=kind, num_humans=n), visibility=vis)
    t0 = time.perf_counter()
    res = evaluate(policy, cfg, episodes=episodes, seed=seed, progress=False)
    rows = [{k: float(getattr(r, k)) for k in EPISODE_FIELDS} for r in res.records]
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=EPISODE_FIELDS)
        w.writeheader()
        w.writerows(rows)
    print(f"{label:15s} {kind}{n:<3d} {vis:9s} success {np.mean([r['success'] for r in rows]):.3f} "
          f"return {np.mean([r['discounted_return'] for r in rows]):+.3f} ({time.perf_counter() - t0:.0f} s)",
          flush=True)
    return rows


def cell_row(label: str, kind: str, n: int, vis: str, rows: list[dict], seed: int) -> dict:
    from twin.eval.stats import mean_ci, proportion_ci

    s = proportion_ci(int(sum(r["success"] for r in rows)), len(rows))
    ret = mean_ci([r["discounted_return"] for r in rows])
    return {"policy": label, "kind": kind, "num_humans": n, "visibility": vis, "episodes": len(rows), "seed": seed,
            "success": s["mean"], "success_lo": s["ci95"][0], "success_hi": s["ci95"][1],
            "collision": float(np.mean([r["collision"] for r in rows])),
            "timeout": float(np.mean([r["timeout"] for r in rows])),
            "return": ret["mean"], "return_lo": ret["ci95"][0], "return_hi": ret["ci95"][1]}


def paired(a: list[dict], b: list[dict], key: str) -> dict:
    """Mean of a - b over the same episodes and its 95% paired Student-t interval."""
    from twin.eval.stats import mean_ci

    ids_a = [r["episode_id"] for r in a]
    if ids_a != [r["episode_id"] for r in b]:
        raise ValueError("paired differences need the same episodes")
    d = mean_ci([x[key] - y[key] for x, y in zip(a, b, strict=True)])
    return {"mean": d["mean"], "lo": d["ci95"][0], "hi": d["ci95"][1]}


def figures(episodes: int, seed: int, scenes, labels, out: Path) -> list[dict]:
    # One cache for every output folder: episode k of seed s is the same rollout whatever the episode count
    # (twin.eval.runner), so a --quick run reuses the first episodes of a full one.
    cache = OUT / "episodes"
    rows, diffs = [], []
    for vis in ("visible", "invisible"):
        for kind, n in scenes:
            per = {lab: episodes_of(lab, kind, n, vis, episodes, seed, cache) for lab in labels}
            rows += [cell_row(lab, kind, n, vis, per[lab], seed) for lab in labels]
            for lab in labels:
                if lab == "teacher_qsm" or "teacher_qsm" not in per:
                    continue
                ds, dr = paired(per[lab], per["teacher_qsm"], "success"), paired(per[lab], per["teacher_qsm"],
                                                                                  "discounted_return")
                # Goal (issue 10): not worse than the teacher by more than 2 points of success / 0.02 of return
                # beyond the paired interval, i.e. the interval's upper end must reach -0.02.
                diffs.append({"policy": lab, "kind": kind, "num_humans": n, "visibility": vis, "episodes": episodes,
                              "d_success": ds["mean"], "d_success_lo": ds["lo"], "d_success_hi": ds["hi"],
                              "d_return": dr["mean"], "d_return_lo": dr["lo"], "d_return_hi": dr["hi"],
                              "within_goal": bool(ds["hi"] >= -0.02 and dr["hi"] >= -0.02)})
    write_csv(out / "fig45.csv", rows)
    write_csv(out / "paired_diff.csv", diffs)
    write_markdown(out / "paired_diff.md", diffs, episodes)
    write_table(out / "fig45.md", rows, labels, episodes)
    for vis, fig in (("visible", "fig4"), ("invisible", "fig5")):
        plot(rows, vis, scenes, labels, out / f"{fig}.png", episodes)
    return rows


def write_csv(path: Path, rows: list[dict]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def write_markdown(path: Path, diffs: list[dict], episodes: int) -> None:
    lines = [f"Student minus 100-step teacher, paired over the same {episodes} episodes (seed 0), "
             "mean [95% paired interval]; goal: upper end >= -0.02 for both.", "",
             "| policy | scene | robot | d success | d return | goal |", "|---|---|---|---|---|---|"]
    for d in diffs:
        lines.append(f"| {d['policy']} | {d['kind']} {d['num_humans']} | {d['visibility']} | "
                     f"{d['d_success']:+.3f} [{d['d_success_lo']:+.3f}, {d['d_success_hi']:+.3f}] | "
                     f"{d['d_return']:+.3f} [{d['d_return_lo']:+.3f}, {d['d_return_hi']:+.3f}] | "
                     f"{'met' if d['within_goal'] else 'missed'} |")
    path.write_text("\n".join(lines) + "\n")


def write_table(path: Path, rows: list[dict], labels, episodes: int) -> None:
    """Success / average return of every policy in every cell, as a markdown table."""
    lines = [f"Success / average return, {episodes} episodes a cell (seed 0, the same scenes for every policy).", "",
             "| scene | robot | " + " | ".join(labels) + " |", "|---|---|" + "---|" * len(labels)]
    cells = sorted({(r["visibility"], r["kind"], r["num_humans"]) for r in rows},
                   key=lambda c: (c[0] != "visible", c[1], c[2]))
    for vis, kind, n in cells:
        by = {r["policy"]: r for r in rows if (r["visibility"], r["kind"], r["num_humans"]) == (vis, kind, n)}
        lines.append(f"| {kind} {n} | {vis} | " + " | ".join(
            f"{by[lab]['success']:.3f} / {by[lab]['return']:+.3f}" if lab in by else "-" for lab in labels) + " |")
    path.write_text("\n".join(lines) + "\n")


def plot(rows: list[dict], vis: str, scenes, labels, path: Path, episodes: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kinds = [k for k in ("circle", "square") if any(s[0] == k for s in scenes)]
    fig, axes = plt.subplots(2, len(kinds), figsize=(5.5 * len(kinds), 7), squeeze=False)
    for col, kind in enumerate(kinds):
        for r, (metric, ylabel) in enumerate((("success", "success rate"), ("return", "average return"))):
            ax = axes[r, col]
            for lab in labels:
                pts = sorted((x for x in rows if x["policy"] == lab and x["kind"] == kind and x["visibility"] == vis),
                             key=lambda x: x["num_humans"])
                xs = [p["num_humans"] for p in pts]
                color, ls = STYLE[lab]
                ax.plot(xs, [p[metric] for p in pts], ls, color=color, marker="o", ms=4, label=lab)
                ax.fill_between(xs, [p[f"{metric}_lo"] for p in pts], [p[f"{metric}_hi"] for p in pts],
                                color=color, alpha=0.12)
            ax.set_title(f"{kind} crossing, robot {vis}")
            ax.set_ylabel(ylabel)
            ax.set_xlabel("number of humans")
            ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(f"Figure {4 if vis == 'visible' else 5}: teacher (NFE 100), 3-step ODE teacher and students, "
                 f"{episodes} episodes a point (seed 0, paired scenes), 95% intervals")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def trajectories(scenes, labels, rollouts: int, seed: int, out: Path) -> list[Path]:
    """Figure 3: `rollouts` sampled rollouts of each method on fixed scenes, teacher first in each row."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from twin.crowd.kinematic import KinematicWorld, WorldConfig
    from twin.crowd.scenarios import ScenarioConfig

    paths = []
    for kind, n, vis, episode in scenes:
        cols = min(len(labels), 3)
        rows_n = -(-len(labels) // cols)
        fig, axes = plt.subplots(rows_n, cols, figsize=(4.2 * cols, 4.2 * rows_n), squeeze=False)
        for ax in axes.flat[len(labels):]:
            ax.axis("off")
        for ax, lab in zip(axes.flat, labels, strict=False):
            policy = load(lab)
            world = KinematicWorld(WorldConfig(scenario=ScenarioConfig(kind=kind, num_humans=n), visibility=vis,
                                               num_envs=rollouts, autoreset=False))
            obs = world.reset(seed=seed, episode_ids=np.full(rollouts, episode))
            # One numpy generator for the batch: the same scene, a different noise draw in every slot.
            gen = np.random.default_rng([seed, episode, 3])
            robot, humans, alive = [world.robot_pos.copy()], [world.human_pos.copy()], [world.active.copy()]
            while not world.all_done:
                obs, *_, info = world.step(policy.act(obs, generator=gen))
                robot.append(world.robot_pos.copy())
                humans.append(world.human_pos.copy())
                alive.append(world.active.copy())
            robot, humans, alive = np.array(robot), np.array(humans), np.array(alive)
            wins = 0
            for e in range(rollouts):
                steps = int(alive[:, e].sum()) + 1
                wins += int(np.linalg.norm(robot[steps - 1, e] - world.robot_goal[e]) < 0.3 + 1e-6)
                ax.plot(robot[:steps, e, 0], robot[:steps, e, 1], color=STYLE[lab][0], lw=1.0, alpha=0.6)
            steps0 = int(alive[:, 0].sum()) + 1
            for h in range(n):  # the humans of the first rollout (they react to the robot when it is visible)
                ax.plot(humans[:steps0, 0, h, 0], humans[:steps0, 0, h, 1], color="tab:orange", lw=0.6, alpha=0.5)
            ax.plot(*world.robot_goal[0], marker="*", color="k", ms=9)
            lim = 6 if kind == "circle" else 11
            ax.set_xlim(-lim, lim)
            ax.set_ylim(-lim, lim)
            ax.set_aspect("equal")
            ax.grid(alpha=0.3)
            ax.set_title(f"{lab} (NFE {policy.nfe}): {wins}/{rollouts} reach", fontsize=8)
        fig.suptitle(f"Figure 3: {rollouts} sampled rollouts, {kind} {n} humans, robot {vis}, seed {seed} "
                     f"episode {episode}\n(robot paths coloured, humans of the first rollout orange)", fontsize=10)
        fig.tight_layout()
        path = out / f"fig3_{kind}{n}_{vis}_ep{episode}.png"
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=100)
        plt.close(fig)
        paths.append(path)
        print(f"wrote {path}", flush=True)
    return paths


def curves(run_dir: Path, out: Path) -> Path:
    """Learning curves of every stage of a distillation run: held-out loss and validation success."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    stages = sorted(p.parent.name for p in run_dir.glob("*/metrics.csv"))
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2))
    merged = []
    for stage in stages:
        with open(run_dir / stage / "metrics.csv") as f:
            rows = list(csv.DictReader(f))
        merged += [{"stage": stage, **r} for r in rows]
        it = [int(r["iteration"]) for r in rows]
        loss = [float(r["val_loss"]) for r in rows]
        # Losses differ in kind (NLL in nats, squared velocity error): each curve relative to its final value.
        axes[0].plot(it, np.array(loss) - loss[-1], label=stage)
        pts = [(int(r["iteration"]), float(r["val_success"])) for r in rows if r.get("val_success")]
        if pts:
            axes[1].plot(*zip(*pts, strict=True), marker="o", label=stage)
    axes[0].set_yscale("symlog", linthresh=1e-3)
    axes[0].set_xlabel("iteration")
    axes[0].set_ylabel("held-out loss minus its final value")
    axes[1].set_xlabel("iteration")
    axes[1].set_ylabel("validation success (circle 15 visible + square 20 invisible)")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"Distillation learning curves ({run_dir.name})")
    fig.tight_layout()
    out.mkdir(parents=True, exist_ok=True)
    path = out / "learning_curves.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    keys: list[str] = []
    for r in merged:
        keys += [k for k in r if k not in keys]
    with open(out / "learning_curves.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(merged)
    return path


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("what", nargs="+", choices=["figures", "trajectories", "curves"])
    p.add_argument("--episodes", type=int, default=500)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quick", action="store_true", help="50 episodes a point on 3 scenes (a separate output folder)")
    p.add_argument("--policies", nargs="+", default=[lab for lab, _, _ in POLICIES],
                   choices=[lab for lab, _, _ in POLICIES] + list(ABLATIONS) + list(ONE_STEP),
                   help="policies (and ablations: %(choices)s) to evaluate; the teacher_qsm reference first")
    p.add_argument("--out", type=Path, default=None)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--run-dir", type=Path, default=None, help="distillation run for 'curves' (default: the "
                   "run of the shipped teacher, runs/distill/<sha[:12]>)")
    args = p.parse_args(argv)
    if args.episodes < 2:
        p.error(f"--episodes must be >= 2, got {args.episodes}")
    if args.seed < 0:
        p.error(f"--seed must be >= 0, got {args.seed}")
    import torch

    torch.set_num_threads(args.threads)
    STYLE.update(STYLE_ABLATION)
    episodes = 50 if args.quick else args.episodes
    out = args.out or (OUT / "quick" if args.quick else OUT)
    scenes = QUICK_SCENES if args.quick else SCENES
    t0 = time.perf_counter()
    record = {"command": "python " + " ".join(["scripts/paper_eval.py", *sys.argv[1:]]), "episodes": episodes,
              "seed": args.seed, "policies": [list(x) for x in POLICIES if x[0] in args.policies]}
    if "figures" in args.what:
        figures(episodes, args.seed, scenes, args.policies, out)
    if "trajectories" in args.what:
        # Fixed scenes: the first episode of each cell in which, in the figure 4 evaluation, the 100-step
        # teacher and student_flow reached the goal and the 3-step ODE teacher did not.
        traj = (("circle", 15, "visible", 0), ("square", 20, "visible", 5)) if not args.quick else \
            (("circle", 15, "visible", 0),)
        trajectories(traj, args.policies, 10, args.seed, out)
    if "curves" in args.what:
        from policies.checkpoint import read_metadata

        sha = read_metadata(ROOT / "policies" / "checkpoints" / "teacher_qsm")["weights_sha256"]
        run_dir = args.run_dir or ROOT / "runs" / "distill" / sha[:12]
        if not run_dir.is_dir():
            p.error(f"--run-dir {run_dir} does not exist")
        print(f"wrote {curves(run_dir, out)}")
    from twin.eval.runner import machine_info

    record.update(wall_s=round(time.perf_counter() - t0, 1), machine=machine_info())
    (out / f"paper_eval_{'_'.join(args.what)}.json").write_text(json.dumps(record, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
