"""Closed-loop speed: real-time factor of `twin validate` and where the time goes, per simulated second.

    python scripts/bench_validate.py --out results/validate/bench_validate.json

Configurations: wheels (rollers, fast) x pedestrians (5, 20) x perception (lidar, ground-truth), one
policy (default: the shipped ``student_flow``; where its checkpoint is missing, the teacher at 4 DDIM
evaluations stands in, the student's cost per action). One core (torch one thread); each repeat runs
the same fixed-seed episodes (zero latency: the latency model changes the simulated timing, not the
compute) and the configurations are interleaved across repeats so a busy machine hurts them alike;
medians of the repeats. ``ms_per_sim_s``: wall-clock milliseconds per simulated second of physics
(mj_step + wheel controller + crowd ORCA, inside TwinWorld.step), LiDAR ray cast, perception
(detection, tracking, NavState estimate; the ground-truth NavState builder with ground truth), policy
(act()), and other (the loop itself, episode rules, perception metrics against ground truth at 10 Hz,
resets). A reference measured in the same repeat: the bare twin (TwinWorld.step with a constant command,
no loop) over the same simulated time, which shows how busy the machine was (its idle figure is in the
README's twin benchmark).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's twin and policies, not an installed copy's


def make_policy_for_bench(name: str, runtime: str = "numpy"):
    from policies.base import make_policy, policy_options

    options = {"runtime": runtime} if "runtime" in policy_options(name) else {}
    try:
        return make_policy(name, **options), name + (f" ({runtime} runtime)" if options else "")
    except (ValueError, TypeError, OSError) as err:
        print(f"{name}: {err}; the teacher at 4 DDIM evaluations stands in")
        return make_policy("teacher_qsm", nfe=4, sampler="ddim"), "teacher_qsm@ddim4 (student stand-in)"


def run_once(policy, config, episodes: int, seed: int) -> dict:
    from twin.loop import LoopTimers, make_world, run_episode

    world = make_world(config)
    # Compile the scene (cached per crowd size) and warm everything up outside the timing.
    run_episode(world, policy, config, seed=seed + 1, episode=0)
    timers = LoopTimers()
    for k in range(episodes):
        run_episode(world, policy, config, seed=seed, episode=k, timers=timers)
    d = timers.as_dict()
    sim = d["sim_s"]
    # Reference in the same run: the bare twin (TwinWorld.step at 40 Hz calls, a constant command, no loop,
    # no perception, no policy) over the same simulated time: what the physics alone gets on this machine now.
    from twin.contracts import Command
    from twin.crowd.scenarios import episode_scenario

    world.reset(episode_scenario(config.scenario, seed, 0), seed=0)
    calls = int(round(min(sim, 10.0) / config.perception_period_s))
    tr = time.perf_counter()
    for _ in range(calls):
        world.step(Command(vx=0.3, vy=0.0, wz=0.0))
    ref_rtf = calls * config.perception_period_s / (time.perf_counter() - tr)
    ms = {key: 1e3 * d[f"{key}_s"] / sim for key in ("physics", "lidar", "perception", "policy")}
    ms["other"] = 1e3 * d["total_s"] / sim - sum(ms.values())
    return {"real_time_factor": sim / d["total_s"], "ms_per_sim_s": ms, "sim_s": sim, "reference_rtf": ref_rtf}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("results/validate/bench_validate.json"))
    parser.add_argument("--policy", default="student_flow")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--episodes", type=int, default=2, help="Fixed-seed episodes per repeat.")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--pedestrians", type=int, nargs="+", default=[5, 20])
    parser.add_argument("--runtime", choices=("numpy", "torch"), default="numpy",
                        help="students' runtime (twin validate's default: numpy)")
    parser.add_argument("--wheels", nargs="+", choices=("rollers", "fast"), default=["rollers", "fast"])
    parser.add_argument("--perception", nargs="+", choices=("lidar", "ground-truth"),
                        default=["lidar", "ground-truth"])
    args = parser.parse_args()

    import torch

    from twin.crowd.scenarios import ScenarioConfig, episode_scenario
    from twin.loop import LoopConfig
    from twin.paths import check_output_file
    from twin.provenance import machine_info

    check_output_file(args.out, suffixes=(".json",))
    torch.set_num_threads(1)
    policy, label = make_policy_for_bench(args.policy, args.runtime)
    policy.batch_invariant = False  # as `twin validate` runs it: one scene per call, no row padding
    cells = [(w, n, p) for w in args.wheels for n in args.pedestrians for p in args.perception]
    configs = {}
    for w, n, p in cells:
        sc = ScenarioConfig(num_humans=n)
        # 20 humans jam CrowdNav's 4 m circle now and then: the scenes must exist (checked here, before work).
        for k in range(args.episodes):
            episode_scenario(sc, args.seed, k)
        configs[(w, n, p)] = LoopConfig(wheels=w, scenario=sc, perception=p)
    runs: dict = {c: [] for c in cells}
    t0 = time.perf_counter()
    for r in range(args.repeats):
        for c in cells:
            runs[c].append(run_once(policy, configs[c], args.episodes, args.seed))
            last = runs[c][-1]
            print(f"repeat {r + 1}/{args.repeats} {c}: {last['real_time_factor']:.1f}x  "
                  + " ".join(f"{k} {v:.1f}" for k, v in last["ms_per_sim_s"].items()), flush=True)
    results = []
    for (w, n, p), rs in runs.items():
        results.append({
            "wheels": w, "pedestrians": n, "perception": p, "policy": label,
            "real_time_factor": statistics.median(x["real_time_factor"] for x in rs),
            "ms_per_sim_s": {k: statistics.median(x["ms_per_sim_s"][k] for x in rs)
                             for k in ("physics", "lidar", "perception", "policy", "other")},
        })
    out = {
        "results": results, "machine": machine_info(),
        "method": {"repeats": args.repeats, "episodes_per_repeat": args.episodes, "seed": args.seed,
                   "simulated_s_per_repeat": {f"{w}/{n}/{p}": float(np.median([x['sim_s'] for x in rs]))
                                              for (w, n, p), rs in runs.items()},
                   "reference_bare_twin_real_time_factor": {
                       f"{w}/{n}/{p}": statistics.median(x["reference_rtf"] for x in rs)
                       for (w, n, p), rs in runs.items()},
                   "reference_note": "the bare twin (TwinWorld.step, constant command, no loop) measured in the same "
                                     "repeat; README's idle-machine figures: rollers 20 pedestrians 59x, fast 152x",
                   "perception_metrics_every": next(iter(configs.values())).perception_metrics_every,
                   "latency_profile": "zero", "torch_threads": 1, "wall_s": time.perf_counter() - t0,
                   "goals": {"rollers/20/lidar": ">= 20x", "fast/20/lidar": ">= 40x"}},
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(out, indent=2) + "\n")
    tmp.replace(args.out)
    for row in results:
        print(f"{row['wheels']:8s} {row['pedestrians']:3d} {row['perception']:13s} {row['real_time_factor']:6.1f}x  "
              + " ".join(f"{k} {v:.1f}" for k, v in row["ms_per_sim_s"].items()))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
