"""Sim-to-real report: the same fixed-seed scenes in the kinematic world and in the MuJoCo twin.

    python scripts/sim_to_real.py --episodes 50 --out results/validate/sim_to_real
    python scripts/sim_to_real.py explain --policy teacher_qsm --humans 5 --perception lidar \\
        --profile jetson-agx-orin --episodes 50        # why the twin's episodes fail where the kinematic world's do not

For every policy (the teacher at 100 DDPM steps and each student whose checkpoint is shipped), crowd
size (5, 10, 20) and visibility, it runs episodes 0..E-1 of the seed in: the kinematic world (zero
latency, perfect state: what the policy was trained in); the twin with the ground-truth NavState
(wheels, physics, latency); the twin with LiDAR perception (the robot's own stack). Each twin cell
runs under the Jetson AGX Orin latency profile and under live latency (this machine's measured
act() time). Every cell is a resumable run folder under ``--work`` (default runs/sim_to_real), so an
interrupted report continues where it stopped; the tidy table is ``<out>.csv`` and the figure
``<out>.png``. The gap of a cell is the kinematic success minus the twin cell's success, on the same
scenes.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's twin and policies, not an installed copy's

TWIN_CELLS = (("ground-truth", "jetson-agx-orin"), ("lidar", "jetson-agx-orin"), ("ground-truth", "live"),
              ("lidar", "live"))
STUDENTS = ("student_flow", "rectified_flow", "consistency", "bc_gaussian")


def load_policies(names: list[str]) -> dict:
    from policies.base import make_policy

    out = {}
    for name in names:
        try:
            policy = make_policy(name, nfe=100) if name == "teacher_qsm" else make_policy(name)
        except (ValueError, TypeError, OSError) as err:
            print(f"skipping {name}: {err}")
            continue
        policy.batch_invariant = False  # one scene per call in the twin; the kinematic world pads nothing either
        out[name] = policy
    return out


def kinematic_cell(policy, humans: int, visible: bool, episodes: int, seed: int, folder: Path):
    from twin.crowd.kinematic import WorldConfig
    from twin.crowd.scenarios import ScenarioConfig
    from twin.eval.run_folder import open_run_folder
    from twin.eval.runner import run_in_folder

    cfg = WorldConfig(scenario=ScenarioConfig(num_humans=humans), visibility="visible" if visible else "invisible")
    config = {"world": "kinematic", "policy": policy.name, "nfe": policy.nfe, "episodes": episodes, "seed": seed,
              "world_config": replace(cfg, num_envs=1).to_dict()}
    with open_run_folder(folder, config, resume=True) as run:
        result = run_in_folder(policy, cfg, run, episodes=episodes, seed=seed, batch_size=64, progress=False)
    return result.summary, result.records


def twin_cell(policy, humans: int, visible: bool, perception: str, profile: str, wheels: str, episodes: int,
              seed: int, folder: Path):
    from twin.crowd.scenarios import ScenarioConfig
    from twin.eval.run_folder import open_run_folder
    from twin.latency import LatencyModel
    from twin.loop import LoopConfig, validate
    from twin.provenance import machine_info

    cfg = LoopConfig(scenario=ScenarioConfig(num_humans=humans), robot_visible=visible, wheels=wheels,
                     perception=perception, latency=LatencyModel(profile=profile))
    config = {"command": "validate", "policy": policy.name, "nfe": policy.nfe, "episodes": episodes, "seed": seed,
              "loop_config": cfg.to_dict()}
    with open_run_folder(folder, config, resume=True) as run:
        result = validate(policy, cfg, episodes=episodes, seed=seed, folder=run, progress=False)
        t = result.timers.as_dict()
        run.finish(result.summary, provenance={"machine": machine_info(), "timing": t,
                                               "episodes_run": result.episodes_run})
    return result.summary, result.records


class _Named:
    def __init__(self, name: str, nfe: int) -> None:
        self.name, self.nfe = name, nfe


def _stored(folder: Path, episodes: int):
    """The summary of a finished cell with `episodes` episodes, or None (--collect runs nothing)."""
    path = folder / "summary.json"
    if not path.exists():
        return None
    summary = json.loads(path.read_text())
    return summary if summary.get("episodes") == episodes else None


def report(args) -> None:
    import torch

    torch.set_num_threads(1)
    if args.collect:
        policies = {}
        for name in args.policies:
            cells = sorted(args.work.glob(f"{name}_h*_kinematic/config.json"))
            if cells:
                policies[name] = _Named(name, json.loads(cells[0].read_text()).get("nfe", 0))
    else:
        policies = load_policies(args.policies)
    rows = []
    t0 = time.perf_counter()
    for name, policy in policies.items():
        for humans in args.humans:
            for visible in args.visibility:
                vis = "visible" if visible else "invisible"
                tag = f"{name}_h{humans}_{vis}"
                episodes = args.episodes_for.get(humans, args.episodes)
                if args.collect:
                    ks = _stored(args.work / f"{tag}_kinematic", episodes)
                    if ks is None:
                        continue
                else:
                    ks, _ = kinematic_cell(policy, humans, visible, episodes, args.seed,
                                           args.work / f"{tag}_kinematic")
                rows.append(_row(name, policy, humans, vis, "kinematic", "-", "zero", ks, ks))
                for perception, profile in TWIN_CELLS:
                    if perception not in args.perception or profile not in args.profiles:
                        continue
                    folder = args.work / f"{tag}_twin_{args.wheels}_{perception}_{profile}"
                    if args.collect:
                        ts = _stored(folder, episodes)
                        if ts is None:
                            continue
                    else:
                        ts, _ = twin_cell(policy, humans, visible, perception, profile, args.wheels, episodes,
                                          args.seed, folder)
                    rows.append(_row(name, policy, humans, vis, f"twin-{args.wheels}", perception, profile, ts, ks))
                    print(f"{time.perf_counter() - t0:7.0f}s {tag} {perception:12s} {profile:15s} "
                          f"success {ts['success_rate']['mean']:.3f} (kinematic {ks['success_rate']['mean']:.3f})",
                          flush=True)
                _write(rows, args.out)
    _write(rows, args.out)
    _plot(rows, args.out)


def _row(name, policy, humans, vis, world, perception, profile, s, ks) -> dict:
    def ci(key):
        return s[key]["mean"], s[key]["ci95"][0], s[key]["ci95"][1]

    succ, lo, hi = ci("success_rate")
    row = {"policy": name, "nfe": policy.nfe, "humans": humans, "visibility": vis, "world": world,
           "perception": perception, "latency_profile": profile, "episodes": s["episodes"],
           "success": succ, "success_ci_low": lo, "success_ci_high": hi,
           "collision": s["collision_rate"]["mean"], "timeout": s["timeout_rate"]["mean"],
           "return": s["mean_return"]["mean"], "time_to_goal_s": s["mean_time_to_goal_s"]["mean"],
           "gap_vs_kinematic": ks["success_rate"]["mean"] - succ,
           "latency_mean_s": s.get("latency_mean_s", {}).get("mean", 0.0),
           "latency_max_s": s.get("latency_max_s", 0.0),
           "deadline_miss_rate": s.get("deadline_miss_rate", {}).get("mean", 0.0),
           "recall": s.get("perception_pooled", {}).get("recall", ""),
           "velocity_rmse_m_s": s.get("perception_pooled", {}).get("velocity_rmse_m_s", "")}
    return row


def _write(rows: list[dict], out: Path) -> None:
    if not rows:
        return
    out.parent.mkdir(parents=True, exist_ok=True)
    path = out.with_suffix(".csv")
    tmp = path.with_suffix(".csv.tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.4f}" if isinstance(v, float) else v) for k, v in r.items()})
    tmp.replace(path)


def _plot(rows: list[dict], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pols = sorted({r["policy"] for r in rows}, key=lambda n: (n != "teacher_qsm", n != "student_flow", n))
    visis = [v for v in ("visible", "invisible") if any(r["visibility"] == v for r in rows)]
    conds = [("kinematic", "-", "zero"), ("twin", "ground-truth", "jetson-agx-orin"), ("twin", "lidar",
                                                                                        "jetson-agx-orin"),
             ("twin", "ground-truth", "live"), ("twin", "lidar", "live")]
    labels = ["kinematic", "twin GT, Jetson", "twin LiDAR, Jetson", "twin GT, live", "twin LiDAR, live"]
    present = [i for i, (world, perc, prof) in enumerate(conds)
               if any(r["world"].startswith(world) and r["perception"] == perc and r["latency_profile"] == prof
                      for r in rows)]
    conds, labels = [conds[i] for i in present], [labels[i] for i in present]
    # Near-perfect cells (hundreds of episodes at 0.98-1.00) are unreadable on a 0-1 axis: start near the lowest.
    low = min((float(r["success_ci_low"]) for r in rows), default=0.0)
    y0 = 0.0 if low < 0.6 else max(0.0, np.floor((low - 0.05) * 20) / 20)
    fig, axes = plt.subplots(len(visis), len(pols), figsize=(max(3.6 * len(pols), 7.0), 3.2 * len(visis)),
                             squeeze=False, sharey=True)
    for ax, (pol, vis) in zip(axes.ravel(), [(p, v) for v in visis for p in pols], strict=True):
        humans = sorted({r["humans"] for r in rows if r["policy"] == pol})
        width = 0.8 / len(conds)
        for i, ((world, perc, prof), label) in enumerate(zip(conds, labels, strict=True)):
            ys, los, his = [], [], []
            for h in humans:
                m = [r for r in rows if r["policy"] == pol and r["visibility"] == vis and r["humans"] == h
                     and r["world"].startswith(world) and r["perception"] == perc and r["latency_profile"] == prof]
                ys.append(m[0]["success"] if m else np.nan)
                los.append(m[0]["success"] - m[0]["success_ci_low"] if m else 0)
                his.append(m[0]["success_ci_high"] - m[0]["success"] if m else 0)
            x = np.arange(len(humans)) + (i - (len(conds) - 1) / 2) * width
            ax.bar(x, ys, width, yerr=[los, his], capsize=2, label=label)
        ax.set_xticks(np.arange(len(humans)), [f"{h} humans" for h in humans])
        ax.set_title(f"{pol}, robot {vis}", fontsize=10)
        ax.set_ylim(y0, 1.01 if y0 > 0 else 1.05)
        ax.grid(axis="y", alpha=0.3)
    for row in axes:
        row[0].set_ylabel("success (95% interval)")
    axes[0][-1].legend(fontsize=7, loc="lower left")
    counts = sorted({(r["humans"], r["episodes"]) for r in rows})
    per = ", ".join(f"{e} at {h} humans" for h, e in counts)
    fig.suptitle(f"Sim-to-real on the same scenes: kinematic world vs MuJoCo twin (rollers)\nepisodes per bar: {per}",
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(out.with_suffix(".png"), dpi=120)


# ------------------------------------------------------------------------------------------------- explain


class _Diagnose:
    """Observer: per policy step, what the robot knew about the pedestrian it came closest to."""

    def __init__(self) -> None:
        self.steps = []

    def on_episode_start(self, start) -> None:
        self.goal = np.asarray(start.scenario.robot_goal)
        self.steps = []

    def on_frame(self, f) -> None:
        if not f.policy_step_end:
            return
        truth = f.truth
        gaps = np.linalg.norm(truth.human_pos_world - truth.robot_pose_world[:2], axis=1) - 0.6
        i = int(np.argmin(gaps)) if len(gaps) else -1
        tracked = None
        if f.tracks is not None and i >= 0:
            conf = f.tracks.confirmed
            d = np.linalg.norm(f.tracks.pos_world[conf] - truth.human_pos_world[i], axis=1)
            tracked = float(d.min()) if d.size else float("inf")
        self.steps.append({
            "t": round(f.time_s, 2), "closest_gap_m": round(float(gaps[i]), 3) if i >= 0 else None,
            "nearest_track_err_m": None if tracked is None else round(tracked, 3),
            "latency_s": None if f.latency_s is None else round(f.latency_s, 3), "miss": f.deadline_miss,
            "cmd_vs_achieved_m_s": round(float(np.linalg.norm(f.command_vel_world - f.achieved_vel_world)), 3),
            "outcome": f.outcome,
        })


class _NearestTruth:
    """Ground-truth NavState of the nearest `k` people only (a diagnostic: how many inputs help?)."""

    def __init__(self, config, k: int) -> None:
        from twin.loop import GroundTruthEstimator

        self.inner, self.k = GroundTruthEstimator(config), k

    def reset(self, world, scenario, first, seed) -> None:
        self.inner.reset(world, scenario, first, seed)

    def sense(self, world, step):
        return self.inner.sense(world, step)

    def navstate(self, step):
        from twin.navstate import build_navstate

        t, sc = step.truth, self.inner.scenario
        idx = np.argsort(np.linalg.norm(t.human_pos_world - t.robot_pose_world[:2], axis=1), kind="stable")[: self.k]
        return build_navstate(t.robot_pose_world[:2], t.robot_vel_world[:2], sc.robot_goal, t.human_pos_world[idx],
                              t.human_vel_world[idx], sc.human_radius[idx], v_pref=1.0, robot_radius=sc.robot_radius)

    def metrics(self) -> dict:
        return {}


def explain(args) -> None:
    """Re-run twin episodes that fail where the kinematic world succeeds, and print what happened before."""
    import torch

    from twin.crowd.scenarios import ScenarioConfig
    from twin.latency import LatencyModel
    from twin.loop import LoopConfig, make_world, record_from_dict, run_episode

    torch.set_num_threads(1)
    policy = load_policies([args.policy])[args.policy]
    vis = "visible" if args.visible else "invisible"
    tag = f"{args.policy}_h{args.humans}_{vis}"
    kin = {r["episode_id"]: r for r in map(json.loads, open(args.work / f"{tag}_kinematic" / "episodes.jsonl"))}
    twin_dir = args.work / f"{tag}_twin_{args.wheels}_{args.perception}_{args.profile}"
    twin = [record_from_dict(json.loads(line)) for line in open(twin_dir / "episodes.jsonl")]
    bad = [r for r in twin if not r.success and kin[r.episode_id]["success"]]
    print(f"{len(bad)} of {len(twin)} twin episodes fail where the kinematic world succeeds: "
          f"{sum(r.collision for r in bad)} collisions, {sum(r.timeout for r in bad)} timeouts")
    cfg = LoopConfig(scenario=ScenarioConfig(num_humans=args.humans), robot_visible=args.visible,
                     wheels=args.wheels, perception=args.perception, latency=LatencyModel(profile=args.profile))
    world = make_world(cfg)
    summary = []
    for r in bad[: args.limit]:
        diag = _Diagnose()
        rec = run_episode(world, policy, cfg, seed=args.seed, episode=r.episode_id, observers=[diag])
        last = diag.steps[-6:]
        outcome = ("success" if rec.success else "collision" if rec.collision else "timeout" if rec.timeout
                   else f"physics failure: {rec.physics_failure}")
        summary.append({"episode": r.episode_id, "outcome_now": outcome,
                        "deadline_misses": rec.deadline_misses, "actions": len(rec.latencies_s),
                        "velocity_tracking_rmse_m_s": round(rec.velocity_tracking_rmse_m_s, 3),
                        "last_steps": last})
        print(json.dumps(summary[-1]))
    ablation = {}
    if args.ablate:
        # The same episodes again under every (latency, perception) pair: which cause rescues them?
        ids = [r.episode_id for r in bad]
        for profile in ("zero", "jetson-agx-orin"):
            for perception in ("ground-truth", "lidar"):
                c = replace(cfg, perception=perception, latency=LatencyModel(profile=profile))
                recs = [run_episode(world, policy, c, seed=args.seed, episode=k) for k in ids]
                ablation[f"{perception}/{profile}"] = sum(r.success for r in recs)
                print(f"ablation {perception:12s} {profile:15s}: {ablation[f'{perception}/{profile}']} of {len(ids)} "
                      "succeed", flush=True)
    if args.nearest:
        # The ground-truth NavState restricted to the nearest K people, on all the cell's episodes.
        for k in args.nearest:
            est = _NearestTruth(replace(cfg, perception="ground-truth"), k)
            recs = [run_episode(world, policy, replace(cfg, perception="ground-truth"), seed=args.seed, episode=e,
                                estimator=est) for e in range(args.episodes)]
            ablation[f"ground-truth nearest {k}/{args.profile}"] = sum(r.success for r in recs) / len(recs)
            print(f"ground truth, nearest {k} people only, {args.profile}: success "
                  f"{ablation[f'ground-truth nearest {k}/{args.profile}']:.2f} on {len(recs)} episodes", flush=True)
    if args.save:
        Path(args.save).write_text(json.dumps({"cell": str(twin_dir), "episodes": args.episodes,
                                               "discrepant": summary, "ablation": ablation}, indent=1) + "\n")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="cmd")
    for p in (parser, sub.add_parser("explain")):
        p.add_argument("--episodes", type=int, default=50)
        p.add_argument("--seed", type=int, default=0)
        p.add_argument("--wheels", default="rollers")
        p.add_argument("--work", type=Path, default=Path("runs/sim_to_real"))
    parser.add_argument("--policies", nargs="+", default=["teacher_qsm", *STUDENTS])
    parser.add_argument("--humans", type=int, nargs="+", default=[5, 10, 20])
    parser.add_argument("--visibility", nargs="+", default=["visible", "invisible"])
    parser.add_argument("--perception", nargs="+", default=["ground-truth", "lidar"])
    parser.add_argument("--profiles", nargs="+", default=["jetson-agx-orin", "live"])
    parser.add_argument("--out", type=Path, default=Path("results/validate/sim_to_real"))
    parser.add_argument("--plot-csv", nargs="+", type=Path, default=None, metavar="CSV",
                        help="Run nothing: plot the rows of these report CSVs (e.g. two runs' tables) into --out.")
    parser.add_argument("--collect", action="store_true",
                        help="Run nothing: tabulate and plot the finished cells found under --work.")
    parser.add_argument("--episodes-for", nargs="*", default=[], metavar="HUMANS=EPISODES",
                        help="Episodes for a crowd size instead of --episodes, e.g. 10=20 20=20.")
    ex = sub.choices["explain"]
    ex.add_argument("--policy", default="teacher_qsm")
    ex.add_argument("--humans", type=int, default=5)
    ex.add_argument("--visible", action="store_true")
    ex.add_argument("--perception", default="lidar")
    ex.add_argument("--profile", default="jetson-agx-orin")
    ex.add_argument("--limit", type=int, default=8)
    ex.add_argument("--save", type=Path, default=None)
    ex.add_argument("--ablate", action="store_true", help="Re-run the discrepant episodes under zero/Jetson latency "
                    "x ground-truth/LiDAR.")
    ex.add_argument("--nearest", type=int, nargs="*", default=[],
                    help="Also run the cell's episodes with the ground-truth NavState of the nearest K people.")
    args = parser.parse_args()
    if args.cmd == "explain":
        explain(args)
        return
    if args.plot_csv:
        rows = []
        for path in args.plot_csv:
            for r in csv.DictReader(open(path)):
                rows.append({**r, "humans": int(r["humans"]), "episodes": int(r["episodes"]),
                             **{k: float(r[k]) for k in ("success", "success_ci_low", "success_ci_high")}})
        _plot(rows, args.out)
        print(f"wrote {args.out.with_suffix('.png')}")
        return
    args.visibility = [v == "visible" for v in args.visibility]
    args.episodes_for = {int(h): int(e) for h, e in (item.split("=") for item in args.episodes_for)}
    report(args)


if __name__ == "__main__":
    main()
