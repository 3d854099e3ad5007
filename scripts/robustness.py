"""Robustness report: which factor breaks a policy, one factor at a time and in pairs, through the closed loop.

    nice -n 5 python scripts/robustness.py --episodes 30 --out results/robustness   # resumable
    python scripts/robustness.py --collect --out results/robustness                 # table + figure only

Factors (levels around the nominal rover; every other factor stays nominal):

==================  ==========================================  =========  ================================
factor              what changes                                nominal    how
==================  ==========================================  =========  ================================
``friction``        wheel-floor friction, x nominal (mu 1.0)    1          ``RoverDesign.floor_friction``
``mass``            every rover body's mass and inertia, x      1          ``RoverDesign.mass_scale``
``torque``          motor torque limit, x nominal (1.5 N m)     1          ``RoverDesign.motor_torque_limit_nm``
                                                                           (actuator range and the PI clip)
``range_noise_mm``  LiDAR Gaussian range noise, mm              20         ``LidarNoise.range_std_m``
``dropout_pct``     LiDAR per-beam dropout, %                   0.5        ``LidarNoise.dropout_prob``
``latency_s``       a fixed action latency, s                   Jetson     ``LatencyModel('fixed')``; the
                                                                           nominal is the Jetson AGX Orin
                                                                           profile, plotted at its mean
``humans``          crowd size                                  5          ``ScenarioConfig.num_humans``
==================  ==========================================  =========  ================================

Pairs (``--pairs a:b``) cross the harsher non-nominal levels of two factors (``PAIR_LEVELS``).
Every point is a resumable run folder under ``--work`` (episodes 0..E-1 of ``--seed``, the same
scenes at every point: paired comparisons); a restarted run skips finished episodes and points.
``<out>/robustness.csv`` gets a row per finished point as it finishes; ``<out>/breakpoints.csv``
and ``<out>/robustness.png`` are written at the end (and by ``--collect``). The break point of a
factor is the level, walking from nominal toward the harsher side, at which success first falls
5 points (``--drop``) or more below the policy's nominal success, linearly interpolated between
the last level above the threshold and the first at or below it.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's twin and policies, not an installed copy's

#: factor -> levels tried (the nominal first), the nominal level, axis label.
FACTORS = {
    "friction": ((1.0, 0.5, 0.3), 1.0, "wheel friction (x nominal)"),
    "mass": ((1.0, 1.5, 2.0), 1.0, "rover mass (x nominal)"),
    "torque": ((1.0, 0.5, 0.3), 1.0, "motor torque limit (x nominal)"),
    "range_noise_mm": ((20.0, 0.0, 60.0), 20.0, "LiDAR range noise (mm)"),
    "dropout_pct": ((0.5, 0.0, 5.0), 0.5, "LiDAR dropout (%)"),
    "latency_s": ((None, 0.0, 0.1, 0.25, 0.4), None, "action latency (s; nominal: Jetson profile)"),
    "humans": ((5, 10, 20), 5, "humans"),
}
#: The harsher side of each factor: +1 when a larger level is harsher, -1 when a smaller one is.
HARSHER = {"friction": -1, "mass": 1, "torque": -1, "range_noise_mm": 1, "dropout_pct": 1, "latency_s": 1,
           "humans": 1}
#: The levels a pair crosses (the harsher non-nominal ones).
PAIR_LEVELS = {"friction": (0.5, 0.3), "mass": (1.5, 2.0), "torque": (0.5, 0.3), "range_noise_mm": (60.0,),
               "dropout_pct": (5.0,), "latency_s": (0.25, 0.4), "humans": (10, 20)}
DEFAULT_PAIRS = ("latency_s:friction", "range_noise_mm:humans")
POLICIES = ("teacher_qsm", "student_flow")
CSV_COLUMNS = (
    "policy", "nfe", "point", "factor_a", "level_a", "factor_b", "level_b", "friction", "mass", "torque",
    "range_noise_mm", "dropout_pct", "latency_s", "humans", "visibility", "wheels", "perception", "episodes",
    "success", "success_ci_low", "success_ci_high", "collision", "timeout", "physics_failures", "return",
    "return_ci_low", "return_ci_high", "time_to_goal_s", "latency_mean_s", "deadline_miss_rate",
    "velocity_tracking_rmse_m_s",
)


class BadInput(ValueError):
    """Bad command-line input: printed as one line, exit status 2, before any work."""


# ------------------------------------------------------------------------------------------------- points


def nominal() -> dict:
    return {f: nom for f, (_, nom, _) in FACTORS.items()}


def point_key(overrides: dict) -> str:
    if not overrides:
        return "nominal"
    return "+".join(f"{f}={'jetson' if v is None else f'{v:g}'}" for f, v in overrides.items())


def points(factors: list[str], pairs: list[tuple[str, str]]) -> list[dict]:
    """The points to run, nominal first, then each factor's levels, then the pairs (overrides of nominal)."""
    out: list[dict] = [{}]
    for f in factors:
        levels, nom, _ = FACTORS[f]
        out += [{f: v} for v in levels if v != nom]
    for a, b in pairs:
        out += [{a: va, b: vb} for va in PAIR_LEVELS[a] for vb in PAIR_LEVELS[b]]
    seen, unique = set(), []
    for p in out:
        if point_key(p) not in seen:
            seen.add(point_key(p))
            unique.append(p)
    return unique


def parse_pairs(items: list[str]) -> list[tuple[str, str]]:
    pairs = []
    for item in items:
        a, sep, b = item.partition(":")
        if not sep or a not in FACTORS or b not in FACTORS or a == b:
            raise BadInput(f"--pairs: {item!r} is not 'factor:factor' of two different factors from {sorted(FACTORS)}")
        pairs.append((a, b))
    return pairs


def parse_levels(items: list[str]) -> None:
    """--levels factor=a,b,c replaces the non-nominal levels tried (the nominal is always run; pairs keep
    PAIR_LEVELS, so widening a factor's range re-uses every finished pair point)."""
    for item in items:
        f, sep, vals = item.partition("=")
        if not sep or f not in FACTORS:
            raise BadInput(f"--levels: {item!r} is not 'factor=a,b,...' with a factor from {sorted(FACTORS)}")
        try:
            levels = tuple(float(v) for v in vals.split(",") if v)
        except ValueError:
            raise BadInput(f"--levels: {item!r} has a level that is not a number") from None
        if not levels or any(not math.isfinite(v) or v < 0 for v in levels):
            raise BadInput(f"--levels: {item!r} needs finite levels >= 0")
        if f == "humans":
            levels = tuple(int(v) for v in levels)
        _, nom, label = FACTORS[f]
        FACTORS[f] = ((nom, *[v for v in levels if v != nom]), nom, label)


# -------------------------------------------------------------------------------------------------- cells


def loop_config(settings: dict, args):
    from twin.crowd.scenarios import ScenarioConfig
    from twin.latency import LatencyModel
    from twin.loop import LoopConfig

    lat = settings["latency_s"]
    latency = LatencyModel(profile=args.profile) if lat is None else LatencyModel(profile="fixed", fixed_s=lat)
    return LoopConfig(scenario=ScenarioConfig(kind=args.scenario, num_humans=int(settings["humans"]),
                                              circle_radius_m=args.circle_radius_m),
                      robot_visible=args.visible, wheels=args.wheels, perception=args.perception, latency=latency)


def make_world(config, settings: dict):
    """The TwinWorld of `config` with the point's rover: friction, torque limit and mass scale in its design."""
    from twin.world.rover_model import RoverDesign
    from twin.world.twin_world import TwinWorld

    base = RoverDesign()
    design = replace(base, floor_friction=base.floor_friction * settings["friction"],
                     motor_torque_limit_nm=base.motor_torque_limit_nm * settings["torque"],
                     mass_scale=float(settings["mass"]))
    wc = config.world_config()
    return TwinWorld(replace(wc, scene=replace(wc.scene, design=design)))


def make_estimator(config, settings: dict):
    from twin.loop import make_estimator as loop_estimator
    from twin.sensors.lidar import LidarNoise

    est = loop_estimator(config)
    if config.perception == "lidar":
        noise = replace(LidarNoise(), range_std_m=settings["range_noise_mm"] / 1000.0,
                        dropout_prob=settings["dropout_pct"] / 100.0)
        est.lidar_config = replace(est.lidar_config, noise=noise)
    return est


def run_point(policy, overrides: dict, args) -> dict:
    """Run (or resume) one point of one policy; returns its CSV row."""
    from twin.eval.run_folder import open_run_folder
    from twin.loop import LoopTimers, record_from_dict, run_episode, summarize_twin
    from twin.provenance import machine_info, provenance

    settings = {**nominal(), **overrides}
    config = loop_config(settings, args)
    folder = args.work / policy.name / point_key(overrides)
    summary_path = folder / "summary.json"
    if summary_path.exists():
        summary = json.loads(summary_path.read_text())
        if summary.get("episodes") == args.episodes:
            return make_row(policy.name, policy.nfe, overrides, settings, args, summary)
    meta = {"script": "robustness", "policy": policy.name, "nfe": policy.nfe, "episodes": args.episodes,
            "seed": args.seed, "settings": settings, "loop_config": config.to_dict()}
    timers = LoopTimers()
    with open_run_folder(folder, meta, resume=True) as run:
        todo = [k for k in range(args.episodes) if k not in run.done]
        if todo:
            world, est = make_world(config, settings), make_estimator(config, settings)
            for k in todo:
                run.append([run_episode(world, policy, config, seed=args.seed, episode=k, estimator=est,
                                        timers=timers)])
        records = [record_from_dict(d) for d in run.sorted_records()]
        summary = summarize_twin(records, config.policy_period_s)
        run.finish(summary, provenance={**provenance(), "machine": machine_info(), "timing": timers.as_dict(),
                                        "episodes_run": len(todo)})
    return make_row(policy.name, policy.nfe, overrides, settings, args, summary)


def make_row(name: str, nfe: int, overrides: dict, settings: dict, args, s: dict) -> dict:
    items = list(overrides.items())
    (fa, la), (fb, lb) = (items + [("", ""), ("", "")])[:2]
    succ = s["success_rate"]
    ret = s["mean_return"]
    row = {"policy": name, "nfe": nfe, "point": point_key(overrides), "factor_a": fa,
           "level_a": "jetson" if la is None else la, "factor_b": fb, "level_b": "jetson" if lb is None else lb,
           **{f: ("jetson" if v is None else v) for f, v in settings.items()},
           "visibility": "visible" if args.visible else "invisible", "wheels": args.wheels,
           "perception": args.perception, "episodes": s["episodes"], "success": succ["mean"],
           "success_ci_low": succ["ci95"][0], "success_ci_high": succ["ci95"][1],
           "collision": s["collision_rate"]["mean"], "timeout": s["timeout_rate"]["mean"],
           "physics_failures": s.get("physics_failures", 0), "return": ret["mean"], "return_ci_low": ret["ci95"][0],
           "return_ci_high": ret["ci95"][1], "time_to_goal_s": s["mean_time_to_goal_s"]["mean"],
           "latency_mean_s": s["latency_mean_s"]["mean"], "deadline_miss_rate": s["deadline_miss_rate"]["mean"],
           "velocity_tracking_rmse_m_s": s["velocity_tracking_rmse_m_s"]["mean"]}
    return {k: (round(v, 4) if isinstance(v, float) else v) for k, v in row.items()}


# ---------------------------------------------------------------------------------------------- analysis


def _level(row: dict, factor: str) -> float:
    """The x value of `row` for `factor` (the Jetson nominal sits at its measured mean latency)."""
    v = row[factor]
    return float(row["latency_mean_s"]) if v == "jetson" else float(v)


def single_factor_curve(rows: list[dict], policy: str, factor: str) -> list[tuple[float, dict]]:
    """(level, row) of the nominal and of `factor`'s own points, sorted by level."""
    own = [r for r in rows if r["policy"] == policy and
           (r["point"] == "nominal" or (r["factor_a"] == factor and r["factor_b"] == ""))]
    return sorted(((_level(r, factor), r) for r in own), key=lambda t: t[0])


def break_point(rows: list[dict], policy: str, factor: str, drop: float) -> dict:
    """Where success first falls `drop` or more below nominal, walking from nominal to the harsher side."""
    curve = single_factor_curve(rows, policy, factor)
    nom = [(x, r) for x, r in curve if r["point"] == "nominal"]
    out = {"policy": policy, "factor": factor, "nominal_success": None, "threshold": None, "break_level": None,
           "break_point": "not run", "harshest_level": None, "harshest_success": None}
    if not nom or len(curve) < 2:
        return out
    x0, r0 = nom[0]
    s0 = float(r0["success"])
    sign = HARSHER[factor]
    path = [(x0, s0)] + sorted(((x, float(r["success"])) for x, r in curve if r["point"] != "nominal"
                                and sign * (x - x0) > 0), key=lambda t: sign * t[0])
    out.update(nominal_success=s0, threshold=round(s0 - drop, 4), harshest_level=path[-1][0],
               harshest_success=path[-1][1])
    if len(path) < 2:
        out["break_point"] = "no level harsher than nominal"
        return out
    thr = s0 - drop + 1e-9
    for (xa, sa), (xb, sb) in itertools.pairwise(path):
        if sb <= thr:
            x = xb if sa == sb else xa + (sa - thr) * (xb - xa) / (sa - sb)
            out.update(break_level=round(x, 4), break_point=f"{x:.3g}")
            return out
    out["break_point"] = "not within the range tried"
    return out


def write_outputs(rows: list[dict], out: Path, drop: float) -> list[dict]:
    from twin.provenance import write_csv

    write_csv(out / "robustness.csv", rows, fieldnames=CSV_COLUMNS)
    pols = [p for p in POLICIES if any(r["policy"] == p for r in rows)] + sorted(
        {r["policy"] for r in rows} - set(POLICIES))
    bps = [break_point(rows, p, f, drop) for p in pols for f in FACTORS]
    write_csv(out / "breakpoints.csv", bps)
    if rows:
        plot(rows, bps, out / "robustness.png", drop)
    return bps


def plot(rows: list[dict], bps: list[dict], path: Path, drop: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pols = sorted({r["policy"] for r in rows}, key=lambda n: (n != "teacher_qsm", n != "student_flow", n))
    factors = list(FACTORS)
    fig, axes = plt.subplots(2, len(factors), figsize=(2.9 * len(factors), 5.6), squeeze=False)
    colors = dict(zip(pols, ("tab:blue", "tab:orange", "tab:green", "tab:red"), strict=False))
    for j, f in enumerate(factors):
        ax, axr = axes[0][j], axes[1][j]
        for p in pols:
            curve = single_factor_curve(rows, p, f)
            if len(curve) < 2:
                continue
            xs = np.array([x for x, _ in curve])
            ys = np.array([float(r["success"]) for _, r in curve])
            lo = ys - np.array([float(r["success_ci_low"]) for _, r in curve])
            hi = np.array([float(r["success_ci_high"]) for _, r in curve]) - ys
            fixed = np.array([r["point"] != "nominal" or f != "latency_s" for _, r in curve])
            c = colors[p]
            ax.errorbar(xs[fixed], ys[fixed], yerr=[lo[fixed], hi[fixed]], marker="o", ms=4, capsize=2, color=c,
                        label=p)
            nom = [(x, r) for x, r in curve if r["point"] == "nominal"][0]
            ax.plot([nom[0]], [float(nom[1]["success"])], marker="*", ms=11, color=c, ls="none")
            ax.axhline(float(nom[1]["success"]) - drop, color=c, ls=":", lw=1)
            bp = [b for b in bps if b["policy"] == p and b["factor"] == f][0]
            if bp["break_level"] is not None:
                ax.axvline(bp["break_level"], color=c, ls="--", lw=1)
            rets = np.array([float(r["return"]) for _, r in curve])
            axr.plot(xs[fixed], rets[fixed], marker="o", ms=4, color=c)
            axr.plot([nom[0]], [float(nom[1]["return"])], marker="*", ms=11, color=c, ls="none")
        ax.set_ylim(-0.02, 1.05)
        ax.set_title(f.replace("_", " "), fontsize=10)
        axr.set_xlabel(FACTORS[f][2], fontsize=8)
        for a in (ax, axr):
            a.grid(alpha=0.3)
            a.tick_params(labelsize=8)
    axes[0][0].set_ylabel("success (95% Wilson)")
    axes[1][0].set_ylabel("mean discounted return")
    axes[0][0].legend(fontsize=7, loc="lower left")
    n = sorted({int(r["episodes"]) for r in rows})
    r0 = rows[0]
    fig.suptitle(f"Robustness through the closed loop ({r0['wheels']} wheels, {r0['perception']}, robot "
                 f"{r0['visibility']}; episodes per point: {', '.join(map(str, n))}). Star: nominal; dotted: "
                 f"nominal - {drop * 100:.0f} points; dashed: break point", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# --------------------------------------------------------------------------------------------------- main


def load_policies(names: list[str]) -> list:
    from policies.base import make_policy

    out = []
    for name in names:
        policy = make_policy(name, nfe=100) if name == "teacher_qsm" else make_policy(name)
        policy.batch_invariant = False  # one scene per act() in the loop (see the lead's note on B=1 timing)
        out.append(policy)
    return out


def parse(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--policies", nargs="+", default=list(POLICIES))
    p.add_argument("--factors", nargs="+", default=list(FACTORS), help=f"From {list(FACTORS)}.")
    p.add_argument("--pairs", nargs="*", default=list(DEFAULT_PAIRS), help="factor:factor, crossed at PAIR_LEVELS.")
    p.add_argument("--levels", nargs="*", default=[], metavar="FACTOR=A,B", help="Replace a factor's levels.")
    p.add_argument("--nominal-humans", type=int, default=5, help="Crowd size of the nominal point.")
    p.add_argument("--episodes", type=int, default=30)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--wheels", default="fast", choices=["fast", "rollers"])
    p.add_argument("--perception", default="lidar", choices=["lidar", "ground-truth"])
    p.add_argument("--profile", default="jetson-agx-orin", help="Nominal latency profile (twin.latency).")
    p.add_argument("--scenario", default="circle", choices=["circle", "square"])
    p.add_argument("--circle-radius-m", type=float, default=4.0, help="Circle crossing radius (CrowdNav: 4 m).")
    p.add_argument("--visible", action="store_true", help="Robot visible to the crowd (default invisible).")
    p.add_argument("--drop", type=float, default=0.05, help="Success drop below nominal that counts as a break.")
    p.add_argument("--work", type=Path, default=Path("runs/robustness"))
    p.add_argument("--out", type=Path, default=Path("results/robustness"))
    p.add_argument("--collect", action="store_true", help="Run nothing: tabulate and plot the finished points.")
    return p.parse_args(argv)


def check(args) -> None:
    """Every input check, before any work (BadInput: one line, exit status 2)."""
    from twin.paths import OutputPathError, check_output_dir

    bad = [f for f in args.factors if f not in FACTORS]
    if bad:
        raise BadInput(f"--factors: unknown factor(s) {bad}; choose from {list(FACTORS)}")
    unknown = [n for n in args.policies if n not in POLICIES]
    if unknown:
        raise BadInput(f"--policies: {unknown} not supported here; choose from {list(POLICIES)}")
    if args.episodes < 1:
        raise BadInput(f"--episodes must be >= 1, got {args.episodes}")
    if not 0 < args.drop < 1:
        raise BadInput(f"--drop must be in (0, 1), got {args.drop}")
    if args.nominal_humans < 0:
        raise BadInput(f"--nominal-humans must be >= 0, got {args.nominal_humans}")
    levels, _, label = FACTORS["humans"]
    FACTORS["humans"] = ((args.nominal_humans, *[v for v in levels if v != args.nominal_humans]),
                         args.nominal_humans, label)
    parse_levels(args.levels)
    args.pairs = parse_pairs(args.pairs)
    if args.perception == "ground-truth":
        noisy = [f for f in args.factors if f in ("range_noise_mm", "dropout_pct")]
        noisy += [f for pair in args.pairs for f in pair if f in ("range_noise_mm", "dropout_pct")]
        if noisy:
            raise BadInput(f"LiDAR factors {sorted(set(noisy))} need --perception lidar")
    from twin.latency import LatencyModel

    try:
        LatencyModel(profile=args.profile)
    except ValueError as err:
        raise BadInput(f"--profile: {err}") from None
    from twin.loop import check_scenes

    try:
        for humans in {int(p.get("humans", args.nominal_humans)) for p in points(args.factors, args.pairs)}:
            check_scenes(loop_config({**nominal(), "humans": humans}, args), args.seed, range(args.episodes))
    except ValueError as err:
        raise BadInput(str(err).splitlines()[0]) from None
    try:
        check_output_dir(args.out)
        if not args.collect:
            check_output_dir(args.work)
    except OutputPathError as err:
        raise BadInput(str(err)) from None


def main(argv: list[str] | None = None) -> int:
    saved = dict(FACTORS), dict(PAIR_LEVELS)
    try:
        return _main(argv)
    finally:  # --levels and --nominal-humans edit the tables; a second in-process call starts clean
        FACTORS.clear(), FACTORS.update(saved[0]), PAIR_LEVELS.clear(), PAIR_LEVELS.update(saved[1])


def _main(argv: list[str] | None) -> int:
    args = parse(argv)
    try:
        check(args)
    except BadInput as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    import torch

    torch.set_num_threads(1)
    args.out.mkdir(parents=True, exist_ok=True)
    todo = points(args.factors, args.pairs)
    if args.collect:
        import csv

        path = args.out / "robustness.csv"
        rows = list(csv.DictReader(open(path))) if path.exists() else []
        bps = write_outputs(rows, args.out, args.drop)
        print_table(bps)
        return 0
    from rich.progress import Progress

    policies = load_policies(args.policies)
    rows = []
    t0 = time.perf_counter()
    with Progress() as prog:
        task = prog.add_task("robustness points", total=len(todo) * len(policies))
        # Point-major: both policies at a point before the next, so a cut-short run still compares them.
        for overrides in todo:
            for policy in policies:
                row = run_point(policy, overrides, args)
                rows.append(row)
                from twin.provenance import write_csv

                write_csv(args.out / "robustness.csv", rows, fieldnames=CSV_COLUMNS)
                prog.console.print(f"{time.perf_counter() - t0:6.0f}s {policy.name:13s} {row['point']:32s} "
                                   f"success {row['success']:.3f}  return {row['return']:.3f}")
                prog.advance(task)
    bps = write_outputs(rows, args.out, args.drop)
    print_table(bps)
    return 0


def print_table(bps: list[dict]) -> None:
    for b in bps:
        print(f"{b['policy']:13s} {b['factor']:15s} nominal {b['nominal_success']}  break {b['break_point']}  "
              f"(harshest {b['harshest_level']}: {b['harshest_success']})")


if __name__ == "__main__":
    sys.exit(main())
