"""Per-action latency of the teacher and the students at batch 1 on one CPU thread.

    python scripts/bench_latency.py --out results/distill/latency.json

Every policy acts on the same recorded states (a circle-crossing rollout with 5 humans, cycled),
through its public ``act`` (NavState in, world-frame m/s out: the state is encoded once per
action for every policy), after a warm-up. Each repeat times ``--actions`` calls per policy with
the policies interleaved repeat by repeat, so load on the shared machine hits all of them alike;
the JSON reports the median over repeats of the mean, p99 and max (and every repeat). Batch
padding for batch invariance (``policies.batch_invariance``) is switched off: at batch 1 it would
compute 16 rows. Students are timed in their default torch runtime (``policies``) and in the NumPy
runtime (``numpy_runtime``, ``make_policy(name, runtime="numpy")``); ``student_flow_onnx`` is
``student_flow`` exported to ONNX and run by ONNX Runtime with intra_op_num_threads=1 and
inter_op_num_threads=1 (``policies/students/onnx_export.py``).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

#: (JSON name, registry name, options)
POLICIES = (
    ("teacher_qsm", "teacher_qsm", {"nfe": 100, "sampler": "ddpm"}),
    ("teacher_qsm_ddim3", "teacher_qsm", {"nfe": 3, "sampler": "ddim"}),
    ("student_flow", "student_flow", {}),
    ("rectified_flow", "rectified_flow", {}),
    ("consistency", "consistency", {}),
    ("bc_gaussian", "bc_gaussian", {}),
    # student_flow's exported graph in ONNX Runtime (one intra-op and one inter-op thread).
    ("student_flow_onnx", "student_flow_onnx", {}),
)
#: Registry names without a NumPy runtime.
NO_NUMPY = ("teacher_qsm", "student_flow_onnx")


def recorded_states(count: int, seed: int):
    """`count` batch-1 NavStates from a few fixed-seed circle-crossing episodes (ORCA-free straight driving)."""
    from twin.crowd.kinematic import KinematicWorld, WorldConfig
    from twin.crowd.scenarios import ScenarioConfig

    world = KinematicWorld(WorldConfig(scenario=ScenarioConfig(kind="circle", num_humans=5), num_envs=1))
    obs = world.reset(seed=seed)
    states = []
    while len(states) < count:
        states.append(obs)
        to_goal = obs.goal_dist[:, None] * np.stack([np.cos(obs.goal_heading), np.sin(obs.goal_heading)], axis=1)
        obs, *_ = world.step(0.8 * to_goal / np.maximum(np.linalg.norm(to_goal, axis=1, keepdims=True), 1e-9))
    return states


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--actions", type=int, default=2000)
    p.add_argument("--warmup", type=int, default=200)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--no-numpy", action="store_true", help="skip the students' NumPy runtime")
    p.add_argument("--policies", nargs="+", default=[n for n, _, _ in POLICIES], choices=[n for n, _, _ in POLICIES])
    args = p.parse_args(argv)
    if args.actions < 100 or args.warmup < 0 or args.repeats < 1:
        p.error("--actions must be >= 100, --warmup >= 0, --repeats >= 1")
    if args.out.exists() and args.out.is_dir():
        p.error(f"--out {args.out} is a folder")
    import torch

    from policies.base import make_policy
    from twin.eval.runner import machine_info

    torch.set_num_threads(1)
    states = recorded_states(64, seed=0)
    policies = {}
    for name, reg, opts in POLICIES:
        if name in args.policies:
            pol = make_policy(reg, **opts)
            if hasattr(pol, "batch_invariant"):
                pol.batch_invariant = False
            policies[name] = pol
            if reg not in NO_NUMPY and not args.no_numpy:
                policies[f"{name}[numpy]"] = make_policy(reg, runtime="numpy", **opts)
    gen = np.random.default_rng(0)
    for pol in policies.values():
        for i in range(args.warmup):
            pol.act(states[i % len(states)], generator=gen)
    times: dict[str, list[np.ndarray]] = {n: [] for n in policies}
    for rep in range(args.repeats):
        for name, pol in policies.items():
            t = np.empty(args.actions)
            for i in range(args.actions):
                s = states[i % len(states)]
                t0 = time.perf_counter()
                pol.act(s, generator=gen)
                t[i] = time.perf_counter() - t0
            times[name].append(t * 1e3)
            print(f"repeat {rep} {name:18s} mean {t.mean() * 1e3:.3f} ms  p99 {np.percentile(t, 99) * 1e3:.3f} ms  "
                  f"max {t.max() * 1e3:.3f} ms", flush=True)
    out = {"policies": {}, "settings": {"batch": 1, "torch_threads": 1,
                                        "onnxruntime_threads": {"intra_op": 1, "inter_op": 1},
                                        "actions_per_repeat": args.actions,
                                        "warmup": args.warmup, "repeats": args.repeats,
                                        "statistic": "median over repeats of each repeat's mean / p99 / max",
                                        "batch_invariant_padding": False,
                                        "states": "64 recorded circle-crossing states, 5 humans, cycled"},
           "command": "python " + " ".join(["scripts/bench_latency.py", *sys.argv[1:]])}
    out["numpy_runtime"] = {}
    for name, reps in times.items():
        base = name.removesuffix("[numpy]")
        reg, opts = next((r, o) for n, r, o in POLICIES if n == base)
        block = out["numpy_runtime"] if name.endswith("[numpy]") else out["policies"]
        block[base] = {
            "mean_ms": float(np.median([r.mean() for r in reps])),
            "p50_ms": float(np.median([np.median(r) for r in reps])),
            "share_over_1ms": float(np.median([np.mean(r > 1.0) for r in reps])),
            "p99_ms": float(np.median([np.percentile(r, 99) for r in reps])),
            "max_ms": float(np.median([r.max() for r in reps])),
            "nfe": int(policies[name].nfe), "registry": reg,
            "options": {**opts, **({"runtime": "numpy"} if name.endswith("[numpy]") else {})},
            "repeats": [{"mean_ms": float(r.mean()), "p50_ms": float(np.median(r)),
                         "p99_ms": float(np.percentile(r, 99)), "max_ms": float(r.max())} for r in reps]}
    if "teacher_qsm" in out["policies"]:
        ref = out["policies"]["teacher_qsm"]["mean_ms"]
        out["speedup_vs_teacher_qsm_mean"] = {
            **{n: ref / v["mean_ms"] for n, v in out["policies"].items()},
            **{f"{n}[numpy]": ref / v["mean_ms"] for n, v in out["numpy_runtime"].items()}}
    out["machine"] = machine_info()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2) + "\n")
    for block in ("policies", "numpy_runtime"):
        print(block, json.dumps({k: {kk: round(vv, 3) for kk, vv in v.items() if kk.endswith("_ms")}
                                 for k, v in out[block].items()}, indent=1))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
