"""Plot robot and human trajectories of a few fixed-seed kinematic-world episodes (paper fig. 3 style).

    python scripts/plot_trajectories.py --policy teacher_qsm --nfe 100 --episodes 6 \
        --out results/teacher/trajectories_circle5_visible.png
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's twin and policies, not an installed copy's

from policies.base import make_policy  # noqa: E402
from twin.crowd.kinematic import KinematicWorld, WorldConfig  # noqa: E402
from twin.crowd.scenarios import ScenarioConfig  # noqa: E402


def rollout(policy, config: WorldConfig, seed: int, episodes: int):
    """World-frame paths of `episodes` episodes (robot (T, 2), humans (T, N, 2)) and their records."""
    world = KinematicWorld(WorldConfig(**{**config.__dict__, "num_envs": episodes, "autoreset": False}))
    obs = world.reset(seed=seed)
    robot, humans = [world.robot_pos.copy()], [world.human_pos.copy()]
    alive = [world.active.copy()]
    records = {}
    gen = np.random.default_rng([seed, 0, 1])
    while not world.all_done:
        obs, *_, info = world.step(policy.act(obs, generator=gen))
        robot.append(world.robot_pos.copy())
        humans.append(world.human_pos.copy())
        alive.append(world.active.copy())
        records.update({r.episode_id: r for r in info["episodes"]})
    return np.array(robot), np.array(humans), np.array(alive), records


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--policy", default="teacher_qsm")
    parser.add_argument("--nfe", type=int, default=None)
    parser.add_argument("--scenario", default="circle")
    parser.add_argument("--humans", type=int, default=5)
    parser.add_argument("--invisible", action="store_true")
    parser.add_argument("--episodes", type=int, default=6)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    policy = make_policy(args.policy, **({} if args.nfe is None else {"nfe": args.nfe}))
    config = WorldConfig(scenario=ScenarioConfig(kind=args.scenario, num_humans=args.humans),
                         visibility="invisible" if args.invisible else "visible")
    robot, humans, alive, records = rollout(policy, config, args.seed, args.episodes)
    cols = min(args.episodes, 3)
    rows = int(np.ceil(args.episodes / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 4 * rows), squeeze=False)
    for e, ax in enumerate(axes.flat):
        if e >= args.episodes:
            ax.axis("off")
            continue
        steps = int(alive[:, e].sum()) + 1
        for h in range(humans.shape[2]):
            ax.plot(humans[:steps, e, h, 0], humans[:steps, e, h, 1], color="tab:orange", lw=0.8, alpha=0.7)
            ax.add_patch(plt.Circle(humans[steps - 1, e, h], 0.3, color="tab:orange", alpha=0.3))
        ax.plot(robot[:steps, e, 0], robot[:steps, e, 1], color="tab:blue", lw=1.5, marker=".", ms=3)
        ax.add_patch(plt.Circle(robot[steps - 1, e], 0.3, color="tab:blue", alpha=0.4))
        ax.plot([0], [4], marker="*", color="k", ms=10)
        r = records[e]
        outcome = "success" if r.success else "collision" if r.collision else "timeout"
        ax.set_title(f"episode {e}: {outcome}, {r.duration_s:.2f} s, path {r.path_length_m:.1f} m", fontsize=9)
        ax.set_aspect("equal")
        lim = 6 if args.scenario == "circle" else 11
        ax.set_xlim(-lim, lim)
        ax.set_ylim(-lim, lim)
        ax.grid(alpha=0.3)
    vis = "invisible" if args.invisible else "visible"
    fig.suptitle(f"{args.policy} (NFE {getattr(policy, 'nfe', 0)}), {args.scenario} {args.humans} humans, {vis}, "
                 f"seed {args.seed}: robot blue, humans orange")
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
