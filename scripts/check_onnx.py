"""ONNX Runtime vs PyTorch for ``student_flow`` on 1,000 kinematic-world states with the same noise.

    python scripts/check_onnx.py --out results/distill/onnx_check.json

The states come from seeded kinematic-world rollouts driven by ``student_flow`` itself (circle 5,
circle 10, square 20 humans, and circle 5 padded to 10 slots; 25 scenes x 10 steps each). Both
runtimes get the same standard-normal noise (seeded) and are compared on the normalised goal-frame
action (before ``to_velocity``) batch by batch, and on the first 100 states one at a time (batch 1).
Prints and saves the max and mean absolute difference; exits 1 when the max exceeds ``--tol``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

#: (scenario kind, humans, padded slots)
CROWDS = (("circle", 5, None), ("circle", 10, None), ("square", 20, None), ("circle", 5, 10))


def rollout_states(policy, kind: str, humans: int, max_humans: int | None, *, envs: int, steps: int, seed: int):
    """`steps` batched NavStates (envs scenes each) from a seeded rollout driven by `policy`."""
    from twin.crowd.kinematic import KinematicWorld, WorldConfig
    from twin.crowd.scenarios import ScenarioConfig

    world = KinematicWorld(WorldConfig(scenario=ScenarioConfig(kind=kind, num_humans=humans), num_envs=envs,
                                       max_humans=max_humans))
    obs = world.reset(seed=seed)
    gen = np.random.default_rng(seed)
    out = []
    for _ in range(steps):
        out.append(obs)
        obs, *_ = world.step(policy.act(obs, generator=gen))
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=None, help="JSON report (optional)")
    p.add_argument("--envs", type=int, default=25)
    p.add_argument("--steps", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--tol", type=float, default=1e-5)
    args = p.parse_args(argv)
    if args.envs < 1 or args.steps < 1 or args.tol <= 0:
        p.error("--envs and --steps must be >= 1 and --tol > 0")
    import torch

    from policies.base import make_policy
    from twin.provenance import provenance, write_json

    torch.set_num_threads(1)
    ref = make_policy("student_flow")
    onnx = make_policy("student_flow_onnx")
    diffs, single, count = [], [], 0
    gen = np.random.default_rng(args.seed + 1)
    for ci, (kind, humans, slots) in enumerate(CROWDS):
        for state in rollout_states(ref, kind, humans, slots, envs=args.envs, steps=args.steps, seed=args.seed + ci):
            noise = gen.standard_normal(ref.noise_shape(state.batch_size)).astype(np.float32)
            a_t = ref.act_normalised(state, torch.from_numpy(noise))
            a_o = onnx.act_normalised(state, noise)
            diffs.append(np.abs(a_t - a_o).ravel())
            for b in range(state.batch_size):
                if len(single) < 100:
                    s1 = state.select(np.array([b]))
                    single.append(np.abs(ref.act_normalised(s1, torch.from_numpy(noise[b:b + 1]))
                                         - onnx.act_normalised(s1, noise[b:b + 1])).max())
            count += state.batch_size
    d = np.concatenate(diffs)
    report = {"states": count, "crowds": [list(map(str, c)) for c in CROWDS], "max_abs_diff": float(d.max()),
              "mean_abs_diff": float(d.mean()), "batch1_states": len(single),
              "batch1_max_abs_diff": float(max(single)), "tolerance": args.tol,
              "quantity": "normalised goal-frame action (before to_velocity), same noise",
              "onnx_file": onnx.onnx_path.name, "onnx_bytes": onnx.onnx_path.stat().st_size,
              "command": "python " + " ".join(["scripts/check_onnx.py", *sys.argv[1:]]), **provenance()}
    print(f"{count} states: max |onnx - torch| = {d.max():.3e} (mean {d.mean():.3e}); batch 1 on {len(single)}: "
          f"max {max(single):.3e}; tolerance {args.tol:g}")
    if args.out is not None:
        write_json(args.out, report)
        print(f"wrote {args.out}")
    return 0 if d.max() <= args.tol and max(single) <= args.tol else 1


if __name__ == "__main__":
    raise SystemExit(main())
