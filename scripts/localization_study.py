"""Measurements behind results/validate/localization.md (the LiDAR localiser against the arena's walls).

    python scripts/localization_study.py extent      # where ORCA pedestrians go (open arena, circle and square)
    python scripts/localization_study.py bench       # replayed twin scans: error and cost per localiser setting
    python scripts/localization_study.py perception-cost   # the perception step: open vs walls vs localised
    python scripts/localization_study.py report      # closed loop: the run folders of runs/loc (see the .md)

Each part writes its section into results/validate/localization.json (the other sections are kept).
One process, one core; every random draw is keyed by (seed, episode) as in `twin validate`.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
OUT = ROOT / "results" / "validate" / "localization.json"
RUNS = ROOT / "runs" / "loc"


def _write(section: str, value) -> None:
    data = json.loads(OUT.read_text()) if OUT.exists() else {}
    data[section] = value
    data.setdefault("machine", {})["python"] = platform.python_version()
    data["machine"]["processor"] = platform.processor() or platform.machine()
    OUT.write_text(json.dumps(data, indent=1, default=float) + "\n")
    print(f"wrote section {section!r} of {OUT}")


def _policy():
    from policies.base import make_policy

    pol = make_policy("student_flow", runtime="numpy")
    pol.batch_invariant = False
    return pol


def _loop_config(**kw):
    from twin.crowd.scenarios import ScenarioConfig
    from twin.latency import LatencyModel
    from twin.loop import LoopConfig

    humans = kw.pop("humans", 5)
    kind = kw.pop("kind", "circle")
    return LoopConfig(scenario=ScenarioConfig(kind=kind, num_humans=humans), perception=kw.pop("perception", "lidar"),
                      latency=LatencyModel(profile=kw.pop("profile", "jetson-agx-orin")), **kw)


# ------------------------------------------------------------------------------------------------ extent


class _Extent:
    def __init__(self):
        self.max_abs = 0.0
        self.robot_max_abs = 0.0

    def on_frame(self, f):
        if len(f.truth.human_pos_world):
            self.max_abs = max(self.max_abs, float(np.abs(f.truth.human_pos_world).max()))
        self.robot_max_abs = max(self.robot_max_abs, float(np.abs(f.truth.robot_pose_world[:2]).max()))


def extent(args) -> None:
    """Farthest |x| or |y| of any pedestrian centre (and of the robot) over whole episodes, open arena."""
    from twin.loop import make_world, run_episode

    pol = _policy()
    out = {}
    for kind, episodes in (("circle", args.episodes), ("square", max(args.episodes // 4, 1))):
        cfg = _loop_config(kind=kind, perception="ground-truth", wheels="fast", profile="zero")
        world = make_world(cfg)
        per = []
        robot = 0.0
        for k in range(episodes):
            obs = _Extent()
            run_episode(world, pol, cfg, seed=0, episode=k, observers=[obs])
            per.append(obs.max_abs)
            robot = max(robot, obs.robot_max_abs)
        out[kind] = {"episodes": episodes, "humans": 5, "max_abs_coordinate_m": float(max(per)),
                     "p99_abs_coordinate_m": float(np.quantile(per, 0.99)), "robot_max_abs_coordinate_m": robot,
                     "config_reach_m": cfg.scenario_reach_m()}
        print(kind, out[kind], flush=True)
    _write("pedestrian_extent", out)


# ------------------------------------------------------------------------------------------------- bench


def _recording_estimator(cfg, store):
    from twin.loop import LidarEstimator

    class Recording(LidarEstimator):
        def _localize(self, scan, step):
            pose = super()._localize(scan, step)
            store.append((scan, np.array(step.odometry_pose_world), np.array(step.odometry_vel_robot),
                          np.array(step.truth.robot_pose_world), np.array(pose)))
            return pose

    return Recording(cfg)


def _replay(seqs, config, *, timed: bool, repeats: int = 1):
    """Run the localiser over recorded episodes; position errors (m), yaw errors, statuses, ns per update."""
    from twin.perception.localization import Localizer, WallMap
    from twin.world.arena import ArenaConfig

    wall_map = WallMap.from_arena(ArenaConfig(half_size_m=10.0, walls=True))
    errs, yaws, statuses, ns, corrected = [], [], {}, [], []
    for _ in range(repeats):
        for seq in seqs:
            loc = Localizer(wall_map, config)
            loc.reset(seq[0][1], seq[0][1])
            for scan, odom, vel, truth, _ in seq:
                t0 = time.thread_time_ns() if timed else 0
                res = loc.update(scan, odom, vel)
                if timed:
                    ns.append(time.thread_time_ns() - t0)
                errs.append(math.hypot(*(res.pose_world[:2] - truth[:2])))
                yaws.append(abs((res.pose_world[2] - truth[2] + math.pi) % (2 * math.pi) - math.pi))
                statuses[res.status] = statuses.get(res.status, 0) + 1
                corrected.append(res.status != "predicted")
    return np.asarray(errs), np.asarray(yaws), statuses, (np.asarray(ns), np.asarray(corrected))


def bench(args) -> None:
    """Record the scans of closed-loop episodes (walls, localisation on), then replay every setting on them."""
    from twin.loop import make_world, run_episode
    from twin.perception.localization import LocalizerConfig
    from twin.world.arena import ArenaConfig

    pol = _policy()
    walls = ArenaConfig(half_size_m=10.0, walls=True)
    out = {"episodes": {}, "settings": []}
    seqs_by_crowd = {}
    for humans, episodes in ((5, args.episodes), (20, max(args.episodes // 4, 1))):
        cfg = _loop_config(humans=humans, arena=walls)
        world = make_world(cfg)
        seqs, odo_err = [], []
        for k in range(episodes):
            store = []
            rec = run_episode(world, pol, cfg, seed=args.seed, episode=k, estimator=_recording_estimator(cfg, store))
            seqs.append(store)
            odo_err.append(rec.odometry_max_m)
        seqs_by_crowd[humans] = seqs
        print(f"recorded {episodes} episodes at {humans} humans ({sum(map(len, seqs))} scans)", flush=True)
        # The replay reproduces the loop's poses exactly (same inputs, same code).
        e, y, st, _ = _replay(seqs, cfg.localizer, timed=False)
        in_loop = np.array([math.hypot(*(s[4][:2] - s[3][:2])) for q in seqs for s in q])
        assert np.array_equal(e, in_loop), "replay differs from the loop"
        out["episodes"][str(humans)] = {"episodes": episodes, "scans": int(len(e)),
                                        "odometry_max_error_m_mean": float(np.mean(odo_err)),
                                        "odometry_max_error_m_max": float(np.max(odo_err))}
    base = LocalizerConfig()
    settings = [("default (every scan, stride 2)", base),
                ("stride 1 (1081 beams)", replace(base, beam_stride=1)),
                ("stride 4 (271 beams)", replace(base, beam_stride=4)),
                ("every 2nd scan", replace(base, every_n_scans=2)),
                ("every 4th scan", replace(base, every_n_scans=4)),
                ("no de-skew", replace(base, deskew=False)),
                ("no Huber (huber = gate)", replace(base, huber_m=base.gate_m)),
                ("2 iterations", replace(base, iterations=2))]
    _replay(seqs_by_crowd[5][:1], base, timed=True)  # compile and warm
    for label, config in settings:
        for humans, seqs in seqs_by_crowd.items():
            e, y, st, ns = _replay(seqs, config, timed=True, repeats=args.repeats)
            ns, corrected = ns
            n_up = int(corrected.sum())
            corr = ns[corrected]  # scans with a scan-matching correction (the others only predict)
            row = {"setting": label, "humans": humans, "updates": int(len(e)),
                   "position_rmse_m": float(np.sqrt(np.mean(e ** 2))), "position_max_m": float(e.max()),
                   "position_p99_m": float(np.quantile(e, 0.99)), "yaw_rmse_rad": float(np.sqrt(np.mean(y ** 2))),
                   "status_share": {k: v / len(e) for k, v in sorted(st.items())},
                   "us_per_update_median": float(np.median(corr)) / 1e3,
                   "us_per_update_p99": float(np.quantile(corr, 0.99)) / 1e3,
                   "us_per_scan_mean": float(np.mean(ns)) / 1e3, "corrections": n_up}
            out["settings"].append(row)
            print(f"{label:34s} h{humans:2d} rmse {row['position_rmse_m'] * 1e3:6.2f} mm max "
                  f"{row['position_max_m'] * 1e3:6.2f} mm  {row['us_per_update_median']:6.1f} us median "
                  f"{row['us_per_update_p99']:6.1f} p99  {row['status_share']}", flush=True)
    out["timer"] = "time.thread_time_ns around Localizer.update (CPU time of this thread: the machine was shared)"
    _write("replay", out)


# ----------------------------------------------------------------------------------------- perception cost


def perception_cost(args) -> None:
    """The loop's perception step per scan (detection + tracking + localiser + NavState, wall clock, LiDAR ray cast
    and metrics excluded) in the open arena, with walls and with walls + localisation: the same episodes,
    interleaved episode by episode so that the machine's load falls on all three alike."""
    from twin.loop import LoopTimers, make_world, run_episode
    from twin.world.arena import ArenaConfig

    pol = _policy()
    walls = ArenaConfig(half_size_m=10.0, walls=True)
    variants = {"open": _loop_config(), "walls, odometry": _loop_config(arena=walls, localization=False),
                "walls, localised": _loop_config(arena=walls)}
    worlds = {k: make_world(c) for k, c in variants.items()}
    timers = {k: LoopTimers() for k in variants}
    for k in range(args.episodes):
        for name, cfg in variants.items():
            run_episode(worlds[name], pol, cfg, seed=args.seed, episode=k, timers=timers[name])
    out = {"episodes": args.episodes, "seed": args.seed, "humans": 5, "variants": {}}
    for name, t in timers.items():
        d = t.as_dict()
        scans = d["sim_s"] * 40
        out["variants"][name] = {
            "perception_ms_per_scan": 1e3 * d["perception_s"] / scans,
            "lidar_ms_per_scan": 1e3 * d["lidar_s"] / scans,
            "localization_us_per_update": (1e6 * d["localization_s"] / d["localization_updates"]
                                           if d["localization_updates"] else None),
            "real_time_factor": d["sim_s"] / d["total_s"]}
        print(name, out["variants"][name], flush=True)
    out["timer"] = "time.perf_counter (wall clock) of the loop's own timers, episodes interleaved across variants"
    _write("perception_cost", out)


# ------------------------------------------------------------------------------------------------ report


def _records(folder: Path) -> list[dict]:
    rows = [json.loads(line) for line in (folder / "episodes.jsonl").read_text().splitlines() if line.strip()]
    rows.sort(key=lambda r: r["episode_id"])
    return rows


def _paired(a: list[dict], b: list[dict], key: str) -> dict:
    """a - b over the same episodes: mean, paired 95% Student-t interval, discordant pairs and McNemar's exact p."""
    from scipy import stats

    from twin.eval.stats import mean_ci

    assert [r["episode_id"] for r in a] == [r["episode_id"] for r in b]
    d = mean_ci([float(x[key]) - float(y[key]) for x, y in zip(a, b, strict=True)])
    out = {"mean": d["mean"], "ci95": d["ci95"], "n": d["n"]}
    if isinstance(a[0][key], bool):
        ab = sum(bool(x[key]) and not bool(y[key]) for x, y in zip(a, b, strict=True))
        ba = sum(bool(y[key]) and not bool(x[key]) for x, y in zip(a, b, strict=True))
        out.update({"only_first": ab, "only_second": ba,
                    "mcnemar_exact_p": float(stats.binomtest(ab, ab + ba).pvalue) if ab + ba else 1.0})
    return out


def _cell(rows: list[dict], folder: Path | None) -> dict:
    from twin.eval.stats import mean_ci, proportion_ci

    ok = sum(r["success"] for r in rows)
    c = {"success": proportion_ci(ok, len(rows)),
         "collisions": int(sum(r["collision"] for r in rows)),
         "timeouts": int(sum(r["timeout"] for r in rows)),
         "time_to_goal_s": mean_ci([r["time_to_goal_s"] for r in rows if r["success"]]),
         "return": mean_ci([r["discounted_return"] for r in rows]),
         "failed_episodes": [r["episode_id"] for r in rows if not r["success"]]}
    if folder is None:  # the kinematic world: no odometry
        return c
    odo = [r["odometry_error_m"] for r in rows]
    c["odometry_final_error_m"] = {"mean": float(np.mean(odo)), "median": float(np.median(odo)),
                                   "p95": float(np.quantile(odo, 0.95)), "max": float(np.max(odo))}
    c["odometry_max_m"] = {"mean": float(np.mean([r["odometry_max_m"] for r in rows])),
                           "max": float(np.max([r["odometry_max_m"] for r in rows]))}
    c["odometry_error_of_failures_m"] = [round(r["odometry_error_m"], 3) for r in rows if not r["success"]]
    c["perception_precision_mean"] = float(np.mean([r["perception_metrics"]["precision"] for r in rows]))
    c["perception_recall_mean"] = float(np.mean([r["perception_metrics"]["recall"] for r in rows]))
    if rows[0].get("localization") == "walls":
        le = np.array([r["localization_error_m"] for r in rows])
        lr = np.array([r["localization_rmse_m"] for r in rows])
        lm = np.array([r["localization_max_m"] for r in rows])
        orr = np.array([r["odometry_rmse_m"] for r in rows])
        # Pooled RMSE over every tick of every episode (episode RMSEs weighted by their tick counts).
        ticks = np.array([sum(r["localization_status"].values()) for r in rows], float)
        st: dict[str, int] = {}
        for r in rows:
            for k, v in r["localization_status"].items():
                st[k] = st.get(k, 0) + v
        c["localization"] = {
            "final_error_m": {"mean": float(le.mean()), "median": float(np.median(le)),
                              "p95": float(np.quantile(le, 0.95)), "max": float(le.max())},
            "rmse_m_pooled": float(np.sqrt(np.sum(lr ** 2 * ticks) / ticks.sum())),
            "episode_max_m": {"mean": float(lm.mean()), "p95": float(np.quantile(lm, 0.95)), "max": float(lm.max())},
            "yaw_rmse_rad_mean": float(np.mean([r["localization_yaw_rmse_rad"] for r in rows])),
            "odometry_rmse_m_pooled": float(np.sqrt(np.sum(orr ** 2 * ticks) / ticks.sum())),
            "odometry_yaw_rmse_rad_mean": float(np.mean([r["odometry_yaw_rmse_rad"] for r in rows])),
            "status_share": {k: v / sum(st.values()) for k, v in sorted(st.items())},
        }
    prov = folder / "provenance.json"
    if prov.exists():
        p = json.loads(prov.read_text())
        t = p.get("timing", {})
        c["timing"] = {"real_time_factor": p.get("real_time_factor"),
                       "perception_ms_per_scan": 1e3 * t["perception_s"] / (t["sim_s"] * 40),
                       "localization_us_per_update_wall": (1e6 * t["localization_s"] / t["localization_updates"]
                                                           if t.get("localization_updates") else None)}
    return c


def report(args) -> None:
    layout = {"visible": ({"walls_localised": "walls_loc", "walls_odometry": "walls_odo", "open_odometry": "open_odo"},
                          "kinematic_h5_500"),
              "invisible": ({"walls_localised": "inv_walls_loc", "walls_odometry": "inv_walls_odo"},
                            "kinematic_h5_inv_500"),
              "visible_seed1": ({"walls_localised": "s1_walls_loc", "walls_odometry": "s1_walls_odo"},
                                "kinematic_h5_s1_500"),
              # Seed 0 again, both arms from one frozen snapshot of the code (git archive of 6f1091f): the
              # cells above ran while another engineer edited the tracker in the shared checkout.
              "visible_frozen": ({"walls_localised": "frozen_walls_loc", "walls_odometry": "frozen_walls_odo"},
                                 "kinematic_h5_500")}
    out = {"seeds": {"visible": 0, "invisible": 0, "visible_seed1": 1, "visible_frozen": 0},
           "command": "twin validate --policy student_flow --humans 5 --visible|--invisible --perception "
           "lidar --wheels rollers --device-profile jetson-agx-orin --episodes 500 --seed 0 [--arena walls "
           "--arena-half-size 10 --localization | --arena walls --arena-half-size 10 --no-localization | --arena open]"
           "; kinematic: twin eval --policy student_flow --scenario circle --humans 5 [--invisible] --episodes 500 "
           "--seed 0 (and --seed 1: visible_seed1)"}
    pooled: dict[str, list] = {}
    for vis, (folders, kin_name) in layout.items():
        recs = {k: _records(RUNS / f) for k, f in folders.items() if (RUNS / f / "summary.json").exists()}
        if not recs:
            continue
        n = min(len(v) for v in recs.values())
        recs = {k: v[:n] for k, v in recs.items()}
        kin = _records(RUNS / kin_name)[:n]
        cell = {"episodes": n, "variants": {k: _cell(v, RUNS / folders[k]) for k, v in recs.items()}, "paired": {}}
        cell["variants"]["kinematic"] = _cell(kin, None)
        for a, b in (("walls_localised", "walls_odometry"), ("walls_odometry", "open_odometry"),
                     ("walls_localised", "open_odometry")):
            if a in recs and b in recs:
                cell["paired"][f"{a} - {b}"] = {k: _paired(recs[a], recs[b], k)
                                                for k in ("success", "discounted_return")}
        for name in recs:
            cell["paired"][f"kinematic - {name} (sim-to-real gap)"] = {
                k: _paired(kin, recs[name], k) for k in ("success", "discounted_return")}
        out[vis] = cell
        if vis == "visible_frozen":  # the seed-0 scenes again: not pooled with the visible cell
            continue
        for name in ("walls_localised", "walls_odometry"):
            pooled.setdefault(name, []).extend({**r, "episode_id": (vis, r["episode_id"])} for r in recs.get(name, []))
    if len(pooled.get("walls_localised", [])) == len(pooled.get("walls_odometry", [])) > 0:
        out["pooled_all_cells"] = {
            "walls_localised - walls_odometry": {k: _paired(pooled["walls_localised"], pooled["walls_odometry"], k)
                                                 for k in ("success", "discounted_return")}}
    _write("closed_loop", out)
    print(markdown(out))


def _ci(c: dict, digits: int = 3) -> str:
    return f"{c['mean']:.{digits}f} [{c['ci95'][0]:.{digits}f}, {c['ci95'][1]:.{digits}f}]"


def markdown(out: dict) -> str:
    """The closed-loop tables of localization.md."""
    names = {"kinematic": "kinematic world", "open_odometry": "twin, open arena, odometry (the default arena)",
             "walls_odometry": "twin, walls, odometry only", "walls_localised": "twin, walls, localised"}
    lines = []
    for cell in ("visible", "invisible", "visible_seed1", "visible_frozen"):
        if cell not in out:
            continue
        c = out[cell]
        label = cell.replace("_seed1", ", seed 1").replace("_frozen", ", seed 0, frozen code")
        lines += [f"**{label}** ({c['episodes']} episodes)", "",
                  "| world | success | collisions / timeouts | time to goal, s | return | failed episodes "
                  "(final odometry error, m) |", "|---|---|---|---|---|---|"]
        for key in ("kinematic", "open_odometry", "walls_odometry", "walls_localised"):
            if key not in c["variants"]:
                continue
            v = c["variants"][key]
            fails = ", ".join(f"{e}" + (f" ({o})" if v.get("odometry_error_of_failures_m") else "")
                              for e, o in zip(v["failed_episodes"], v.get("odometry_error_of_failures_m")
                                              or [None] * len(v["failed_episodes"]), strict=True)) or "none"
            lines.append(f"| {names[key]} | {_ci(v['success'])} | {v['collisions']} / {v['timeouts']} | "
                         f"{_ci(v['time_to_goal_s'], 2)} | {_ci(v['return'], 4)} | {fails} |")
        lines.append("")
    lines += ["| cell | difference (a - b) | success, paired | discordant pairs a / b, McNemar p | return, paired |",
              "|---|---|---|---|---|"]
    for cell in ("visible", "invisible", "visible_seed1", "visible_frozen"):
        for k, v in out.get(cell, {}).get("paired", {}).items():
            s = v["success"]
            label = cell.replace("_seed1", ", seed 1").replace("_frozen", ", seed 0, frozen code")
            lines.append(f"| {label} | {k} | {100 * s['mean']:+.1f} points "
                         f"[{100 * s['ci95'][0]:+.1f}, {100 * s['ci95'][1]:+.1f}] | {s['only_first']} / "
                         f"{s['only_second']}, p = {s['mcnemar_exact_p']:.3g} | {_ci(v['discounted_return'], 4)} |")
    for k, v in out.get("pooled_all_cells", {}).items():
        s = v["success"]
        lines.append(f"| all cells pooled ({s['n']} pairs) | {k} | {100 * s['mean']:+.1f} points "
                     f"[{100 * s['ci95'][0]:+.1f}, {100 * s['ci95'][1]:+.1f}] | {s['only_first']} / "
                     f"{s['only_second']}, p = {s['mcnemar_exact_p']:.3g} | {_ci(v['discounted_return'], 4)} |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    e = sub.add_parser("extent")
    e.add_argument("--episodes", type=int, default=200)
    b = sub.add_parser("bench")
    b.add_argument("--episodes", type=int, default=20)
    b.add_argument("--seed", type=int, default=1000)
    b.add_argument("--repeats", type=int, default=2)
    c = sub.add_parser("perception-cost")
    c.add_argument("--episodes", type=int, default=10)
    c.add_argument("--seed", type=int, default=1000)
    sub.add_parser("report")
    args = ap.parse_args()
    {"extent": extent, "bench": bench, "perception-cost": perception_cost, "report": report}[args.cmd](args)


if __name__ == "__main__":
    main()
