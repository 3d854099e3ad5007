"""Benchmark the MuJoCo twin: physics steps/s, real-time factor and velocity tracking per wheel model.

    python scripts/bench_twin.py --out results/twin/bench_twin.json
    python scripts/bench_twin.py --calibrate            # (re)writes assets/rover/calibration.json
    python scripts/bench_twin.py --roller-study --out results/twin/roller_study.json
    python scripts/bench_twin.py --timestep-study --out results/twin/timestep_study.json

Speed: a circle-crossing scenario with N ORCA pedestrians, the rover driving toward its goal,
``step`` called every 20 ms (physics at each wheel model's default step, 2.5 ms rollers and
5 ms fast, with the encoders and wheel controller at every physics step, ORCA every 0.25 s,
ground truth and contacts read every call). The same run also times both models at a 2 ms step
(``reference_2ms``), the step of the first release. Reported are medians
over `--repeats` runs of `--sim-seconds` each: physics steps per wall-clock second and simulated
seconds per wall-clock second (real-time factor). One thread; keep the machine otherwise idle.

Tracking: steady-state error of forward, sideways, diagonal and rotation commands against the
kinematic ideal (twin.world.calibration), with the calibrated effective wheel radius; the
reported tracking_error is the worst of the four.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from dataclasses import replace
from functools import cache
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's twin and policies, not an installed copy's

from twin.contracts import Command
from twin.crowd.scenarios import Scenario, ScenarioConfig, sample_scenario
from twin.eval.runner import machine_info
from twin.rover.encoders import EncoderConfig
from twin.world.calibration import (
    calibrate,
    calibration_key,
    empty_scenario,
    tracking_errors,
    write_calibration,
)
from twin.world.maneuvers import drive_square
from twin.world.rover_model import DEFAULT_NUM_ROLLERS, DEFAULT_PHYSICS_DT_S, ROLLER_COUNTS
from twin.world.scene import SceneConfig
from twin.world.twin_world import TwinWorld, TwinWorldConfig, calibrated_wheel_radius, calibrated_yaw_lever

STEP_S = 0.02


def world_config(
    wheels: str, num_rollers: int = DEFAULT_NUM_ROLLERS, physics_dt_s: float | None = None, **kw
) -> TwinWorldConfig:
    scene = SceneConfig(wheels=wheels, num_rollers=num_rollers, physics_dt_s=physics_dt_s)
    return TwinWorldConfig(scene=scene, step_s=STEP_S, **kw)


class TimedWorld:
    """One benchmark configuration: a world, its scenario, and the timings of its runs."""

    def __init__(self, config: TwinWorldConfig, pedestrians: int, seed: int = 0):
        self.config, self.seed = config, seed
        self.world = TwinWorld(config)
        if pedestrians:
            rng = np.random.default_rng(seed)
            self.scenario = sample_scenario(ScenarioConfig(kind="circle", num_humans=pedestrians), rng)
        else:
            start, goal = np.array([0.0, -4.0]), np.array([0.0, 4.0])
            self.scenario = replace(empty_scenario(), robot_start=start, robot_goal=goal)
        self.command = Command(vx=0.5, vy=0.0, wz=0.0)  # the reset heading points at the goal
        self.world.reset(self.scenario, seed=seed)
        self.world.step(self.command)  # compile the physics loop outside the timing
        self.rates, self.rtfs, self.cpu_rates, self.failures = [], [], [], []

    def run(self, sim_seconds: float) -> None:
        steps = round(sim_seconds / STEP_S)
        self.world.reset(self.scenario, seed=self.seed + len(self.rates))
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(steps):
            out = self.world.step(self.command)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        if out.failure is not None:
            self.failures.append(out.failure.cause)
        physics_steps = steps * self.config.substeps
        self.rates.append(physics_steps / wall)
        self.cpu_rates.append(physics_steps / cpu)
        self.rtfs.append(steps * STEP_S / wall)

    def summary(self, sim_seconds: float) -> dict:
        return {
            "steps_per_s": statistics.median(self.rates), "real_time_factor": statistics.median(self.rtfs),
            "steps_per_s_best": max(self.rates), "real_time_factor_best": max(self.rtfs),
            "cpu_steps_per_s": statistics.median(self.cpu_rates), "runs": len(self.rates),
            "sim_seconds_per_run": sim_seconds, "physics_failures": self.failures,
        }


def time_worlds(configs: list[tuple[TwinWorldConfig, int]], sim_seconds: float, repeats: int) -> list[dict]:
    """Median (and best) physics steps/s and real-time factor per configuration.

    Runs are interleaved across configurations (run r of every configuration, then run r + 1) so
    that a passing load on the machine spreads over all of them instead of skewing one.
    """
    timed = [TimedWorld(config, n) for config, n in configs]
    for _ in range(repeats):
        for t in timed:
            t.run(sim_seconds)
    return [t.summary(sim_seconds) for t in timed]


def time_world(config: TwinWorldConfig, pedestrians: int, sim_seconds: float, repeats: int) -> dict:
    return time_worlds([(config, pedestrians)], sim_seconds, repeats)[0]


def calibrate_all(roller_counts: list[int]) -> tuple[dict[str, float], dict[str, float]]:
    """Effective wheel radii and yaw levers of the fast model and every roller count at their default
    physics step, and of both default models at the 2 ms reference step."""
    radii, levers = {}, {}
    entries = [("fast", DEFAULT_NUM_ROLLERS, None)] + [("rollers", n, None) for n in roller_counts]
    entries += [("fast", DEFAULT_NUM_ROLLERS, REFERENCE_DT_S), ("rollers", DEFAULT_NUM_ROLLERS, REFERENCE_DT_S)]
    for wheels, n, dt in entries:
        key = calibration_key(wheels, n, dt)
        radii[key], levers[key] = calibrate(world_config(wheels, n, dt))
    return radii, levers


REFERENCE_DT_S = 0.002


NOMINAL = {"wheel_radius_m": 0.05, "yaw_lever_m": 0.35}


def tracking(wheels: str, num_rollers: int = DEFAULT_NUM_ROLLERS, physics_dt_s: float | None = None, **kw) -> dict:
    """Worst and per-command tracking error; `kw` may fix wheel_radius_m / yaw_lever_m (else calibrated)."""
    errors = tracking_errors(world_config(wheels, num_rollers, physics_dt_s, **kw))
    return {"tracking_error": max(errors.values()), "tracking_errors": errors}


def ripple(config: TwinWorldConfig, speed_mps: float = 0.6) -> dict:
    """Ride quality straight ahead: speed ripple (std / mean) and chassis height peak-to-peak (mm)."""
    world = TwinWorld(config)
    world.reset(empty_scenario(), seed=0)
    command = Command(vx=speed_mps, vy=0.0)
    speeds, heights = [], []
    for _ in range(round(2.0 / config.step_s)):
        out = world.step(command)
        if out.truth.time_s > 1.0:
            speeds.append(out.truth.robot_vel_robot[0])
            heights.append(float(world.data.qpos[2]))
    return {"speed_ripple": float(np.std(speeds) / np.mean(speeds)),
            "height_ripple_mm": 1000.0 * float(np.ptp(heights))}


def roller_study(sim_seconds: float, repeats: int) -> list[dict]:
    rows = []
    for n in ROLLER_COUNTS:
        nominal = tracking("rollers", n, **NOMINAL)
        radius, lever = calibrate(world_config("rollers", n))
        calibrated = tracking("rollers", n, wheel_radius_m=radius, yaw_lever_m=lever)
        rows.append({
            "num_rollers": n, "effective_wheel_radius_m": radius, "effective_yaw_lever_m": lever,
            "tracking_error_uncalibrated": nominal["tracking_error"], "tracking_error": calibrated["tracking_error"],
            "tracking_errors": calibrated["tracking_errors"],
            **ripple(replace(world_config("rollers", n, wheel_radius_m=radius, yaw_lever_m=lever), step_s=0.01)),
        })
    configs = [
        (world_config("rollers", row["num_rollers"], wheel_radius_m=row["effective_wheel_radius_m"],
                      yaw_lever_m=row["effective_yaw_lever_m"]), 20)
        for row in rows
    ]
    for row, speed in zip(rows, time_worlds(configs, sim_seconds, repeats), strict=True):
        row.update({
            "steps_per_s_20_pedestrians": speed["steps_per_s"],
            "real_time_factor_20_pedestrians": speed["real_time_factor"],
            "steps_per_s_20_pedestrians_best": speed["steps_per_s_best"],
        })
        print(json.dumps({k: v for k, v in row.items() if k != "tracking_errors"}))
    return rows


@cache
def tracking_at(wheels: str, dt: float, nominal: bool = False) -> dict:
    """`tracking` at physics step dt with the calibrated (or nominal) kinematics, once per configuration."""
    return tracking(wheels, physics_dt_s=dt, **(NOMINAL if nominal else {}))


def bench_row(wheels: str, pedestrians: int, dt: float, timing: dict) -> dict:
    row = {
        "wheels": wheels, "pedestrians": pedestrians, "physics_dt_s": dt, **timing, **tracking_at(wheels, dt),
        "tracking_error_uncalibrated": tracking_at(wheels, dt, nominal=True)["tracking_error"],
        "effective_wheel_radius_m": calibrated_wheel_radius(wheels, DEFAULT_NUM_ROLLERS, dt),
        "effective_yaw_lever_m": calibrated_yaw_lever(wheels, DEFAULT_NUM_ROLLERS, dt),
    }
    print(json.dumps({k: v for k, v in row.items() if k != "tracking_errors"}))
    return row


#: Physics steps of the timestep study; the first is the reference.
STUDY_DTS_S = (0.0005, 0.001, 0.002, 0.0025, 0.005)
#: A scripted drive (body command, seconds) that exercises every wheel direction and a stop.
STUDY_MANEUVER = (
    (Command(vx=0.8, vy=0.0, wz=0.0), 1.5), (Command(vx=0.45, vy=0.45, wz=0.0), 1.0),
    (Command(vx=0.0, vy=-0.6, wz=0.0), 1.0), (Command(vx=0.0, vy=0.0, wz=1.5), 1.0),
    (Command(vx=0.6, vy=0.0, wz=0.8), 1.5), (Command(vx=0.0, vy=0.0, wz=0.0), 0.5),
)
STUDY_SAMPLE_S = 0.05


def study_trajectory(wheels: str, dt: float) -> np.ndarray:
    """Rover poses (K, 3) every 50 ms along STUDY_MANEUVER, nominal kinematics (no calibration),
    noiseless encoders, so that only the physics step differs between runs."""
    world = TwinWorld(replace(world_config(wheels, physics_dt_s=dt, **NOMINAL), step_s=STUDY_SAMPLE_S))
    world.reset(empty_scenario(), seed=0)
    poses = []
    for command, seconds in STUDY_MANEUVER:
        for _ in range(round(seconds / STUDY_SAMPLE_S)):
            out = world.step(command)
            if out.failure is not None:
                raise RuntimeError(f"{wheels} at {dt} s: {out.failure.cause}")
            poses.append(out.truth.robot_pose_world)
    return np.array(poses)


def study_push(wheels: str, dt: float) -> dict:
    """An invisible, standing rover hit head-on by a pedestrian: the push and its peak contact force."""
    scenario = Scenario(
        robot_start=np.zeros(2), robot_goal=np.array([0.0, 5.0]), robot_radius=0.3,
        human_start=np.array([[3.0, 0.0]]), human_goal=np.array([-3.0, 0.0]), human_radius=np.array([0.3]),
    )
    world = TwinWorld(replace(world_config(wheels, physics_dt_s=dt, **NOMINAL), step_s=STUDY_SAMPLE_S,
                              robot_visible=False))
    world.reset(scenario, seed=0)
    peak = 0.0
    for _ in range(round(4.0 / STUDY_SAMPLE_S)):
        out = world.step(Command(vx=0.0, vy=0.0))
        if out.failure is not None:
            raise RuntimeError(f"{wheels} at {dt} s: {out.failure.cause}")
        peak = max([peak] + [c.normal_force_n for c in out.contacts if c.kind == "rover_pedestrian"])
    return {"push_displacement_m": float(np.linalg.norm(out.truth.robot_pose_world[:2])),
            "peak_contact_force_n": peak}


def timestep_study(sim_seconds: float, repeats: int) -> list[dict]:
    """Trajectory deviation from the 0.5 ms reference and speed with 20 pedestrians, per model and step."""
    rows = []
    for wheels in ("rollers", "fast"):
        trajectories = {dt: study_trajectory(wheels, dt) for dt in STUDY_DTS_S}
        ref = trajectories[STUDY_DTS_S[0]]
        speeds = time_worlds([(world_config(wheels, physics_dt_s=dt), 20) for dt in STUDY_DTS_S], sim_seconds, repeats)
        for dt, speed in zip(STUDY_DTS_S, speeds, strict=True):
            dev = np.linalg.norm(trajectories[dt][:, :2] - ref[:, :2], axis=1)
            yaw = np.abs(np.angle(np.exp(1j * (trajectories[dt][:, 2] - ref[:, 2]))))
            row = {
                "wheels": wheels, "physics_dt_s": dt, "default": dt == DEFAULT_PHYSICS_DT_S[wheels],
                "path_length_m": float(np.sum(np.linalg.norm(np.diff(ref[:, :2], axis=0), axis=1))),
                "max_position_deviation_m": float(dev.max()), "final_position_deviation_m": float(dev[-1]),
                "max_yaw_deviation_rad": float(yaw.max()),
                **study_push(wheels, dt),
                "steps_per_s_20_pedestrians": speed["steps_per_s"],
                "real_time_factor_20_pedestrians": speed["real_time_factor"],
                "physics_failures": speed["physics_failures"],
            }
            rows.append(row)
            print(json.dumps(row))
    return rows


def odometry_drift(seeds: int = 5, count_noise_std: float = 2.0) -> list[dict]:
    """Square-path odometry drift per wheel model and side, over `seeds` encoder-noise seeds."""
    rows = []
    for wheels in ("rollers", "fast"):
        for side in (2.5, 10.0):
            config = replace(world_config(wheels), step_s=0.01, encoder=EncoderConfig(count_noise_std=count_noise_std))
            world = TwinWorld(config)
            reports = [drive_square(world, side_m=side, seed=seed) for seed in range(seeds)]
            pos = [r.final_position_error_m for r in reports]
            yaw = [r.final_yaw_error_rad for r in reports]
            rows.append({
                "wheels": wheels, "side_m": side, "path_length_m": 4.0 * side, "count_noise_std": count_noise_std,
                "runs": seeds, "final_position_error_m_median": statistics.median(pos),
                "final_position_error_m_max": max(pos), "final_yaw_error_rad_median": statistics.median(yaw),
                "final_yaw_error_rad_max": max(yaw),
                "drift_percent_of_path_median": 100.0 * statistics.median(pos) / (4.0 * side),
                "runs_detail": [r.as_dict() for r in reports],
            })
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, help="write the benchmark JSON here")
    parser.add_argument("--sim-seconds", type=float, default=4.0, help="simulated seconds per timed run")
    parser.add_argument("--repeats", type=int, default=5, help="timed runs per configuration (median reported)")
    parser.add_argument("--pedestrians", type=int, nargs="+", default=[0, 5, 20])
    parser.add_argument("--calibrate", action="store_true", help="measure and write effective wheel radii")
    parser.add_argument("--roller-study", action="store_true", help="tracking and speed for 8..20 rollers")
    parser.add_argument("--timestep-study", action="store_true",
                        help="trajectory deviation and speed against the physics step")
    parser.add_argument("--no-drift", action="store_true", help="skip the odometry drift runs")
    args = parser.parse_args()

    if args.calibrate:
        radii, levers = calibrate_all(list(ROLLER_COUNTS))
        write_calibration(radii, levers, replace_all=True, provenance={
            "method": "twin.world.calibration.calibrate: wheel radius from the mean of forward and sideways "
                      "0.6 m/s runs, then yaw lever lx + ly from a 1.5 rad/s turn in place",
            "command": "python scripts/bench_twin.py --calibrate",
        })
        print(json.dumps({"effective_wheel_radius_m": radii, "effective_yaw_lever_m": levers}, indent=2))
        if not args.out and not args.roller_study:
            return

    payload: dict = {"machine": machine_info(), "step_s": STEP_S}
    if args.timestep_study:
        payload["reference_dt_s"] = STUDY_DTS_S[0]
        payload["maneuver"] = [{"command": [c.vx, c.vy, c.wz], "seconds": t} for c, t in STUDY_MANEUVER]
        payload["timestep_study"] = timestep_study(args.sim_seconds, args.repeats)
    elif args.roller_study:
        payload["roller_study"] = roller_study(args.sim_seconds, args.repeats)
    else:
        keys = [(wheels, n) for wheels in ("rollers", "fast") for n in args.pedestrians]
        references = [(wheels, 20) for wheels in ("rollers", "fast")]
        timings = time_worlds(
            [(world_config(wheels), n) for wheels, n in keys]
            + [(world_config(wheels, physics_dt_s=REFERENCE_DT_S), n) for wheels, n in references],
            args.sim_seconds, args.repeats,
        )
        results = []
        for (wheels, n), timing in zip(keys, timings, strict=False):
            results.append(bench_row(wheels, n, DEFAULT_PHYSICS_DT_S[wheels], timing))
        payload["results"] = results
        payload["num_rollers"] = DEFAULT_NUM_ROLLERS
        # The step of the first release, measured in the same run (its own calibration).
        payload["reference_2ms"] = [
            bench_row(wheels, n, REFERENCE_DT_S, timing)
            for (wheels, n), timing in zip(references, timings[len(keys):], strict=True)
        ]
        if not args.no_drift:
            payload["odometry_drift"] = odometry_drift()
            for row in payload["odometry_drift"]:
                print(json.dumps({k: v for k, v in row.items() if k != "runs_detail"}))
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(payload, indent=2) + "\n")
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
