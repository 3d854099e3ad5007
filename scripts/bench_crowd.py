"""Benchmark the crowd stack: batched ORCA vs RVO2, kinematic world vs a CrowdNav-style loop.

Prints a table and writes JSON (machine, versions, medians of repeated runs, and the pyrvo
references measured in the same run). One core: numba kernels are single-threaded and torch is
not used.

    python scripts/bench_crowd.py --out results/crowd/bench_crowd.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's twin and policies, not an installed copy's

from twin.constants import CROWD_STEP_S
from twin.crowd.humans import preferred_velocity
from twin.crowd.kinematic import KinematicWorld, WorldConfig
from twin.crowd.orca import compute_velocities
from twin.crowd.scenarios import ScenarioConfig, sample_scenario
from twin.eval.runner import machine_info

DT = CROWD_STEP_S
KW = dict(time_step=DT, neighbor_dist=10.0, max_neighbors=10, time_horizon=5.0)


def median_time(fn, repeats: int, inner: int) -> float:
    """Median over `repeats` of the mean time of `inner` calls, s."""
    fn()  # warm-up (and numba compilation)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(inner):
            fn()
        times.append((time.perf_counter() - t0) / inner)
    return float(np.median(times))


def crowd_state(n, rng, batch=None):
    """Agents of a circle-crossing scene in mid-flight (positions spread, velocities set)."""
    shape = (n,) if batch is None else (batch, n)
    ang = rng.uniform(0, 2 * np.pi, shape)
    rad = rng.uniform(0.5, 4.5, shape)
    pos = np.stack([rad * np.cos(ang), rad * np.sin(ang)], axis=-1)
    vel = rng.uniform(-1, 1, shape + (2,))
    pref = preferred_velocity(pos, -pos)
    return pos, vel, pref, np.full(shape, 0.31), np.ones(shape)


NATIVE_SRC = Path(__file__).parent / "native" / "rvo2_dostep_bench.cpp"


def build_native_rvo2() -> Path | None:
    """Compile the C++ doStep timer against the libRVO (2.0.3, release) that the pyrvo wheel ships."""
    import shutil
    import site
    import subprocess
    import tempfile

    prefix = next((Path(p) for p in site.getsitepackages() if (Path(p) / "include/RVO/RVO.h").exists()), None)
    if prefix is None or shutil.which("g++") is None:
        return None
    exe = Path(tempfile.mkdtemp()) / "rvo2_dostep_bench"
    cmd = ["g++", "-O3", "-std=c++17", str(NATIVE_SRC), f"-I{prefix / 'include'}", f"-L{prefix / 'lib64'}", "-lRVO",
           f"-Wl,-rpath,{prefix / 'lib64'}", "-o", str(exe)]
    return exe if subprocess.run(cmd, capture_output=True).returncode == 0 else None


def native_rvo2_us(exe: Path | None, batch, repeats) -> float:
    """Median native RVO2 doStep time per scene (us) on the scenes of `batch`, or NaN without a build."""
    import subprocess

    if exe is None:
        return float("nan")
    pos, vel, pref, rad, spd = batch
    b, n = rad.shape
    rows = [f"{b} {n} {repeats}"] + [
        " ".join(f"{v:.9g}" for v in (*pos[k, i], *vel[k, i], *pref[k, i], rad[k, i], spd[k, i]))
        for k in range(b) for i in range(n)
    ]
    out = subprocess.run([str(exe)], input="\n".join(rows), capture_output=True, text=True, check=True)
    return float(out.stdout.strip())


def bench_orca(n, repeats, native_exe=None):
    import pyrvo

    rng = np.random.default_rng(n)
    single = crowd_state(n, rng)
    batch = crowd_state(n, rng, batch=256)
    t_single = median_time(lambda: compute_velocities(*single, **KW), repeats, 200)
    t_batch = median_time(lambda: compute_velocities(*batch, **KW), repeats, 5) / 256

    sim = pyrvo.RVOSimulator()
    sim.set_time_step(DT)
    for i in range(n):
        sim.add_agent(tuple(single[0][i]), 10.0, 10, 5.0, 5.0, 0.31, 1.0, tuple(single[1][i]))
        sim.set_agent_pref_velocity(i, tuple(single[2][i]))

    def rvo_step():  # reset to the same state so every doStep solves the same scene
        for i in range(n):
            sim.set_agent_position(i, tuple(single[0][i]))
            sim.set_agent_velocity(i, tuple(single[1][i]))
        sim.do_step()

    def rvo_reset_only():
        for i in range(n):
            sim.set_agent_position(i, tuple(single[0][i]))
            sim.set_agent_velocity(i, tuple(single[1][i]))

    t_rvo = median_time(rvo_step, repeats, 200) - median_time(rvo_reset_only, repeats, 200)
    native = native_rvo2_us(native_exe, batch, repeats)
    return {"agents": n, "ours_single_us": t_single * 1e6, "ours_batched_us_per_scene": t_batch * 1e6,
            "pyrvo_dostep_us": t_rvo * 1e6, "native_rvo2_dostep_us_per_scene": native,
            "batched_speedup_vs_native_rvo2": native / (t_batch * 1e6)}


class CrowdNavStyleEnv:
    """A CrowdNav-like env loop in pure Python (one RVO2 simulator per human, reused as CrowdNav does)."""

    def __init__(self, n, seed):
        import pyrvo

        self.pyrvo = pyrvo
        self.n = n
        self.rng = np.random.default_rng(seed)
        self.sims = [None] * n
        self.reset()

    def reset(self):
        sc = sample_scenario(ScenarioConfig(num_humans=self.n), self.rng)
        self.robot = [*sc.robot_start, 0.0, 0.0, *sc.robot_goal]
        self.humans = [[*sc.human_start[i], 0.0, 0.0, *sc.human_goal[i]] for i in range(self.n)]
        self.time = 0.0

    def _human_action(self, i):
        h = self.humans[i]
        others = [self.humans[j] for j in range(self.n) if j != i] + [self.robot]
        sim = self.sims[i]
        if sim is None:
            sim = self.pyrvo.RVOSimulator()
            sim.set_time_step(DT)
            sim.add_agent((h[0], h[1]), 10.0, 10, 5.0, 5.0, 0.31, 1.0, (h[2], h[3]))
            for o in others:
                sim.add_agent((o[0], o[1]), 10.0, 10, 5.0, 5.0, 0.31, 1.0, (o[2], o[3]))
            self.sims[i] = sim
        else:
            sim.set_agent_position(0, (h[0], h[1]))
            sim.set_agent_velocity(0, (h[2], h[3]))
            for k, o in enumerate(others):
                sim.set_agent_position(k + 1, (o[0], o[1]))
                sim.set_agent_velocity(k + 1, (o[2], o[3]))
        dx, dy = h[4] - h[0], h[5] - h[1]
        d = (dx * dx + dy * dy) ** 0.5
        sim.set_agent_pref_velocity(0, (dx / d, dy / d) if d > 1 else (dx, dy))
        for k in range(len(others)):
            sim.set_agent_pref_velocity(k + 1, (0.0, 0.0))
        sim.do_step()
        v = sim.get_agent_velocity(0)
        return v.x, v.y

    def step(self, ax, ay):
        actions = [self._human_action(i) for i in range(self.n)]
        r = self.robot
        dmin = float("inf")
        for h in self.humans:
            px, py = h[0] - r[0], h[1] - r[1]
            vx, vy = h[2] - ax, h[3] - ay
            ex, ey = px + vx * DT, py + vy * DT
            sx, sy = ex - px, ey - py
            u = 0.0 if sx == sy == 0 else max(0.0, min(1.0, -(px * sx + py * sy) / (sx * sx + sy * sy)))
            cx, cy = px + u * sx, py + u * sy
            dmin = min(dmin, (cx * cx + cy * cy) ** 0.5 - 0.6)
        ex, ey = r[0] + ax * DT, r[1] + ay * DT
        reached = ((ex - r[4]) ** 2 + (ey - r[5]) ** 2) ** 0.5 < 0.3
        done = self.time >= 24 or dmin < 0 or reached
        r[0], r[1], r[2], r[3] = ex, ey, ax, ay
        for h, (vx, vy) in zip(self.humans, actions, strict=True):
            h[0] += vx * DT
            h[1] += vy * DT
            h[2], h[3] = vx, vy
        self.time += DT
        if done:
            self.reset()


def bench_world(n, repeats, batch=256):
    world = KinematicWorld(WorldConfig(scenario=ScenarioConfig(num_humans=n), num_envs=batch,
                                       visibility="visible"))
    world.reset(seed=0)
    action = np.zeros((batch, 2))
    action[:, 1] = 1.0  # straight at the goal: the scenes start at (0,-4) with goals at (0,4)
    t_batch = median_time(lambda: world.step(action), repeats, 20)
    obs_time = median_time(world.observe, repeats, 20)
    ref = CrowdNavStyleEnv(n, seed=0)
    t_ref = median_time(lambda: ref.step(0.0, 1.0), repeats, 50)
    return {"humans": n, "batch": batch, "ours_steps_per_s": batch / t_batch,
            "ours_observe_share": obs_time / t_batch,
            "crowdnav_style_pyrvo_steps_per_s": 1.0 / t_ref,
            "speedup_vs_crowdnav_style": (batch / t_batch) * t_ref,
            "speedup_vs_crowdnav_optimised_reference": (batch / t_batch) / {5: 11_200, 20: 1_460}.get(n, np.nan)}


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("results/crowd/bench_crowd.json"))
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args()
    native_exe = build_native_rvo2()
    orca = [bench_orca(n, args.repeats, native_exe) for n in (5, 10, 20, 30)]
    world = [bench_world(n, args.repeats) for n in (5, 20)]
    print(f"{'N':>3} {'ours single us':>15} {'ours batched us/scene':>22} {'pyrvo doStep us':>16} "
          f"{'native RVO2 doStep us':>22}")
    for r in orca:
        print(f"{r['agents']:>3} {r['ours_single_us']:>15.2f} {r['ours_batched_us_per_scene']:>22.2f} "
              f"{r['pyrvo_dostep_us']:>16.2f} {r['native_rvo2_dostep_us_per_scene']:>22.2f}")
    print(f"{'humans':>6} {'ours steps/s':>13} {'CrowdNav-style steps/s':>23} {'speedup':>8}")
    for r in world:
        print(f"{r['humans']:>6} {r['ours_steps_per_s']:>13.0f} {r['crowdnav_style_pyrvo_steps_per_s']:>23.0f} "
              f"{r['speedup_vs_crowdnav_style']:>8.1f}")
    result = {
        "machine": machine_info(),
        "method": "median of repeated runs; ORCA: one doStep-equivalent on fixed mid-flight circle-crossing "
                  "scenes (pyrvo time excludes its set-state calls; native: scripts/native/rvo2_dostep_bench.cpp "
                  "built with g++ -O3 against the pyrvo wheel's libRVO 2.0.3 release build, timed in C++ over the "
                  "same 256 scenes as ours, set-state time subtracted); world: KinematicWorld.step with B=256 "
                  "slots vs a pure-Python CrowdNav-style loop with one pyrvo simulator per human",
        "design_reference": {"rvo2_O3_dostep_us": {"5": 0.5, "10": 2.4, "20": 10, "30": 19},
                             "crowdnav_env_steps_per_s": {"5": 7600, "20": 335},
                             "crowdnav_optimised_rvo2_steps_per_s": {"5": 11200, "20": 1460}},
        "orca": orca,
        "world": world,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
