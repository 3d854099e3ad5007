"""Where a policy's collisions happen: time, robot speed and side of the colliding human.

``python scripts/teacher_failure_modes.py CHECKPOINT_STEM|orca KIND HUMANS VISIBILITY EPISODES``
(episodes of seed 100000, NFE 100; the colliding human is the closest one before the fatal step,
its bearing measured in the goal frame: 0 degrees straight toward the goal).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's twin and policies, not an installed copy's


def main(argv: list[str]) -> None:
    import torch

    from policies.base import make_policy
    from policies.teacher.policy import load_teacher
    from twin.crowd.kinematic import KinematicWorld, WorldConfig
    from twin.crowd.scenarios import ScenarioConfig

    if len(argv) != 5 or argv[3] not in ("visible", "invisible"):
        raise SystemExit("usage: teacher_failure_modes.py CHECKPOINT|orca KIND HUMANS VISIBILITY EPISODES")
    ckpt, kind, humans, vis, episodes = argv[0], argv[1], int(argv[2]), argv[3], int(argv[4])
    torch.set_num_threads(1)
    policy = make_policy("orca") if ckpt == "orca" else load_teacher(checkpoint=ckpt, nfe=100)
    world = KinematicWorld(WorldConfig(scenario=ScenarioConfig(kind=kind, num_humans=humans), visibility=vis,
                                       num_envs=episodes, autoreset=False))
    obs = world.reset(seed=100_000)
    gen = np.random.default_rng(0)
    hits = []  # (time s, robot speed, bearing deg, human speed, goal distance m)
    while not world.all_done:
        before = obs
        obs, _, _, _, info = world.step(policy.act(before, generator=gen))
        for rec in info["episodes"]:
            if not rec.collision:
                continue
            i, m = rec.episode_id, before.human_mask[rec.episode_id]
            gap = np.linalg.norm(before.human_pos[i][m], axis=1) - before.human_radius[i][m]
            j = int(np.argmin(gap))
            p, v = before.human_pos[i][m][j], before.human_vel[i][m][j]
            hits.append((rec.duration_s, float(np.linalg.norm(before.robot_vel[i])),
                         float(np.degrees(np.arctan2(p[1], p[0]))), float(np.linalg.norm(v)),
                         float(before.goal_dist[i])))
    h = np.array(hits)
    print(f"{ckpt} {kind}{humans} {vis}: collisions {len(h)}/{episodes}")
    if len(h):
        for col, label, fmt in ((0, "time s     ", "%.1f"), (1, "robot speed", "%.2f")):
            lo, hi = np.percentile(h[:, col], [10, 90])
            print(f"  {label} median {fmt % np.median(h[:, col])}  [p10 {fmt % lo}, p90 {fmt % hi}]")
        b = np.abs(h[:, 2])
        print(f"  human bearing |deg| ahead(<45) {(b < 45).sum()} side(45-135) {((b >= 45) & (b <= 135)).sum()} "
              f"behind(>135) {(b > 135).sum()}")
        print(f"  human speed median {np.median(h[:, 3]):.2f}; "
              f"goal dist at collision median {np.median(h[:, 4]):.1f} m")


if __name__ == "__main__":
    main(sys.argv[1:])
