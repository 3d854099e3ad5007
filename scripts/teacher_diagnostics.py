"""Look inside a teacher: where its actions point, and what its critic believes about the first action.

    python scripts/teacher_diagnostics.py --run runs/teacher_ema --out results/teacher/diagnostics

Two panels, written as PNG + JSON:

1. **Actions along episodes.** Circle crossing, 5 visible humans, 64 episodes from seed 0 at NFE 100:
   the heading of each action relative to the goal direction and its speed (fraction of v_pref),
   against time. A healthy policy heads at the goal when nothing is in the way; the first teacher
   sat at -45 degrees (its box corners) for whole episodes.
2. **The critic at the start.** For the same 64 start states, min(Q1, Q2) of a full-speed first
   action against its heading. One 0.25 s step barely changes what follows, so an accurate critic
   is nearly flat in the heading; a steep curve peaked at the policy's own heading means the critic
   learned the behaviour's action distribution, not the task (the QSM feedback loop).

Needs a run folder with ``resume.json``/``.safetensors`` (the critic); the actor is taken from
``--actor`` (a teacher checkpoint stem) or from the run's best periodic evaluation.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's twin and policies, not an installed copy's

from policies.action_space import project
from policies.checkpoint import load_checkpoint, unpack
from policies.nets import state_tensors
from policies.teacher.model import TeacherConfig, TwinCritic
from policies.teacher.policy import load_teacher
from twin.constants import CROWD_STEP_S
from twin.crowd.kinematic import KinematicWorld, WorldConfig
from twin.crowd.scenarios import ScenarioConfig

EPISODES = 64
STEPS = 60


def world(seed: int) -> tuple[KinematicWorld, object]:
    w = KinematicWorld(WorldConfig(scenario=ScenarioConfig(kind="circle", num_humans=5), visibility="visible",
                                   num_envs=EPISODES, autoreset=False))
    return w, w.reset(seed=seed)


def action_trace(policy, seed: int) -> dict:
    w, obs = world(seed)
    g = torch.Generator().manual_seed(seed)
    heading, speed = [], []
    for _ in range(STEPS):
        noise = torch.randn((EPISODES, policy.nfe, 2), generator=g)
        x = project(policy.act_normalised(obs, noise).astype(np.float64), policy.action_space)
        heading.append(np.degrees(np.arctan2(x[:, 1], x[:, 0])))
        speed.append(np.linalg.norm(x, axis=1))
        obs, *_ = w.step(policy.act(obs, noise=noise.numpy()))  # finished episodes stay frozen
    return {"heading_deg": np.array(heading), "speed": np.array(speed)}


def critic_curve(critic: TwinCritic, seed: int) -> dict:
    _, obs = world(seed)
    s = state_tensors(obs)
    angles = np.arange(-180, 181, 10)
    q = []
    with torch.no_grad():
        for a in np.radians(angles):
            act = torch.tensor(np.tile([np.cos(a), np.sin(a)], (EPISODES, 1)), dtype=torch.float32)
            q1, q2 = critic(s, act)
            q.append(torch.minimum(q1, q2).numpy())
    return {"heading_deg": angles, "q": np.array(q)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", type=Path, required=True, help="training run folder (resume.* with the critic)")
    parser.add_argument("--actor", type=Path, help="teacher checkpoint stem (default: RUN/teacher_best)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, required=True, help="output stem: writes OUT.png and OUT.json")
    args = parser.parse_args()
    torch.set_num_threads(1)

    policy = load_teacher(checkpoint=args.actor or args.run / "teacher_best", nfe=100)
    tensors, meta = load_checkpoint(args.run / "resume")
    critic = TwinCritic(TeacherConfig.from_dict(meta["args"]["teacher"]))
    critic.load_state_dict(unpack(meta["tree"], tensors)["critic"])

    trace = action_trace(policy, args.seed)
    curve = critic_curve(critic, args.seed)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    t = np.arange(STEPS) * CROWD_STEP_S
    for ax, key, label in ((axes[0], "heading_deg", "action heading from the goal direction (deg)"),
                           (axes[1], "speed", "action speed / v_pref")):
        lo, med, hi = np.quantile(trace[key], [0.1, 0.5, 0.9], axis=1)
        ax.fill_between(t, lo, hi, alpha=0.3, label="10-90% of 64 episodes")
        ax.plot(t, med, label="median")
        ax.set_xlabel("time (s)")
        ax.set_ylabel(label, fontsize=8)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    q = curve["q"]
    axes[2].plot(curve["heading_deg"], q.mean(axis=1), "-o", ms=3, label="mean over 64 start states")
    axes[2].fill_between(curve["heading_deg"], *np.quantile(q, [0.1, 0.9], axis=1), alpha=0.3)
    axes[2].axvline(float(np.median(trace["heading_deg"][0])), color="k", ls=":", label="policy's first heading")
    axes[2].set_xlabel("heading of a full-speed first action (deg)")
    axes[2].set_ylabel("critic min(Q1, Q2)", fontsize=8)
    axes[2].grid(alpha=0.3)
    axes[2].legend(fontsize=7)
    fig.suptitle(f"teacher diagnostics: {args.actor or args.run / 'teacher_best'}, critic of {args.run}", fontsize=9)
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out.with_suffix(".png"), dpi=110)
    summary = {
        "run": str(args.run), "actor": str(args.actor or args.run / "teacher_best"), "seed": args.seed,
        "first_action_heading_deg_quantiles_10_50_90": np.quantile(trace["heading_deg"][0], [0.1, 0.5, 0.9]).tolist(),
        "median_heading_deg_per_second": np.median(trace["heading_deg"], axis=1)[::4].tolist(),
        "median_speed_per_second": np.median(trace["speed"], axis=1)[::4].tolist(),
        "critic_heading_deg": curve["heading_deg"].tolist(),
        "critic_mean_q": q.mean(axis=1).tolist(),
        "critic_q_range_over_headings": float(q.mean(axis=1).max() - q.mean(axis=1).min()),
        "critic_best_heading_deg": float(curve["heading_deg"][int(np.argmax(q.mean(axis=1)))]),
    }
    args.out.with_suffix(".json").write_text(json.dumps(summary, indent=2) + "\n")
    print(json.dumps({k: v for k, v in summary.items() if not k.startswith("critic_heading")}, indent=1))


if __name__ == "__main__":
    main()
