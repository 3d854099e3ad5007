"""Benchmark the MuJoCo twin: physics steps/s, real-time factor and velocity tracking per wheel model.

    python scripts/bench_twin.py --out results/twin/bench_twin.json
    python scripts/bench_twin.py --calibrate            # (re)writes assets/rover/calibration.json
    python scripts/bench_twin.py --roller-study --out results/twin/roller_study.json

Speed: a circle-crossing scenario with N ORCA pedestrians, the rover driving toward its goal,
``step`` called every 20 ms (10 physics steps of 2 ms, encoders and wheel controller at every
physics step, ORCA every 0.25 s, ground truth and contacts read every call). Reported are medians
over `--repeats` runs of `--sim-seconds` each: physics steps per wall-clock second and simulated
seconds per wall-clock second (real-time factor). One thread; keep the machine otherwise idle.

Tracking: steady-state error of forward, sideways, diagonal and rotation commands against the
kinematic ideal (twin.world.calibration), with the calibrated effective wheel radius; the
reported tracking_error is the worst of the four.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from dataclasses import replace
from pathlib import Path

import mujoco
import numpy as np

from twin.contracts import Command
from twin.crowd.scenarios import ScenarioConfig, sample_scenario
from twin.rover.encoders import EncoderConfig
from twin.world.calibration import (
    calibrate_wheel_radius,
    calibration_key,
    empty_scenario,
    tracking_errors,
    write_calibration,
)
from twin.world.maneuvers import drive_square
from twin.world.rover_model import DEFAULT_NUM_ROLLERS, ROLLER_COUNTS
from twin.world.scene import SceneConfig
from twin.world.twin_world import TwinWorld, TwinWorldConfig, calibrated_wheel_radius

STEP_S = 0.02


def machine() -> dict:
    cpu = platform.processor()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(),
        "mujoco": mujoco.__version__, "numpy": np.__version__, "platform": platform.platform(),
        "load_average_at_start": os.getloadavg()[0],
    }


def world_config(wheels: str, num_rollers: int = DEFAULT_NUM_ROLLERS, **kw) -> TwinWorldConfig:
    return TwinWorldConfig(scene=SceneConfig(wheels=wheels, num_rollers=num_rollers), step_s=STEP_S, **kw)


def time_world(config: TwinWorldConfig, pedestrians: int, sim_seconds: float, repeats: int, seed: int = 0) -> dict:
    """Median physics steps/s and real-time factor of `repeats` runs of `sim_seconds`."""
    world = TwinWorld(config)
    if pedestrians:
        scenario = sample_scenario(ScenarioConfig(kind="circle", num_humans=pedestrians), np.random.default_rng(seed))
    else:
        scenario = replace(empty_scenario(), robot_start=np.array([0.0, -4.0]), robot_goal=np.array([0.0, 4.0]))
    command = Command(vx=0.5, vy=0.0, wz=0.0)  # the reset heading points at the goal
    world.reset(scenario, seed=seed)
    world.step(command)  # compile the controller kernel outside the timing
    steps = round(sim_seconds / STEP_S)
    rates, rtfs, cpu_rates, failures = [], [], [], []
    for r in range(repeats):
        world.reset(scenario, seed=seed + r)
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(steps):
            out = world.step(command)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        if out.failure is not None:
            failures.append(out.failure.cause)
        physics_steps = steps * config.substeps
        rates.append(physics_steps / wall)
        cpu_rates.append(physics_steps / cpu)
        rtfs.append(steps * STEP_S / wall)
    return {
        "steps_per_s": statistics.median(rates), "real_time_factor": statistics.median(rtfs),
        "steps_per_s_best": max(rates), "real_time_factor_best": max(rtfs),
        "cpu_steps_per_s": statistics.median(cpu_rates), "runs": repeats, "sim_seconds_per_run": sim_seconds,
        "physics_failures": failures,
    }


def calibrate(roller_counts: list[int]) -> dict[str, float]:
    radii = {calibration_key("fast", DEFAULT_NUM_ROLLERS): calibrate_wheel_radius(world_config("fast"))}
    for n in roller_counts:
        radii[calibration_key("rollers", n)] = calibrate_wheel_radius(world_config("rollers", n))
    return radii


def tracking(wheels: str, num_rollers: int = DEFAULT_NUM_ROLLERS, wheel_radius_m: float | None = None) -> dict:
    errors = tracking_errors(world_config(wheels, num_rollers, wheel_radius_m=wheel_radius_m))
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
        nominal = tracking("rollers", n, wheel_radius_m=0.05)
        calibrated_radius = calibrate_wheel_radius(world_config("rollers", n))
        calibrated = tracking("rollers", n, wheel_radius_m=calibrated_radius)
        speed = time_world(world_config("rollers", n, wheel_radius_m=calibrated_radius), 20, sim_seconds, repeats)
        rows.append({
            "num_rollers": n, "effective_wheel_radius_m": calibrated_radius,
            "tracking_error_uncalibrated": nominal["tracking_error"], "tracking_error": calibrated["tracking_error"],
            "tracking_errors": calibrated["tracking_errors"], "steps_per_s_20_pedestrians": speed["steps_per_s"],
            "real_time_factor_20_pedestrians": speed["real_time_factor"],
            "steps_per_s_20_pedestrians_best": speed["steps_per_s_best"],
            **ripple(replace(world_config("rollers", n, wheel_radius_m=calibrated_radius), step_s=0.002)),
        })
        print(json.dumps(rows[-1]))
    return rows


def odometry_drift() -> list[dict]:
    rows = []
    for wheels in ("rollers", "fast"):
        for noise in (0.0, 5.0):
            for side in (2.5, 10.0):
                config = replace(world_config(wheels), step_s=0.01, encoder=EncoderConfig(count_noise_std=noise))
                report = drive_square(TwinWorld(config), side_m=side)
                rows.append({"wheels": wheels, "count_noise_std": noise, **report.as_dict()})
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, help="write the benchmark JSON here")
    parser.add_argument("--sim-seconds", type=float, default=4.0, help="simulated seconds per timed run")
    parser.add_argument("--repeats", type=int, default=5, help="timed runs per configuration (median reported)")
    parser.add_argument("--pedestrians", type=int, nargs="+", default=[0, 5, 20])
    parser.add_argument("--calibrate", action="store_true", help="measure and write effective wheel radii")
    parser.add_argument("--roller-study", action="store_true", help="tracking and speed for 8..20 rollers")
    parser.add_argument("--no-drift", action="store_true", help="skip the odometry drift runs")
    args = parser.parse_args()

    if args.calibrate:
        radii = calibrate(list(ROLLER_COUNTS))
        write_calibration(radii, provenance={
            "method": "twin.world.calibration.calibrate_wheel_radius: mean of forward and sideways 0.6 m/s runs",
            "command": "python scripts/bench_twin.py --calibrate",
        })
        print(json.dumps(radii, indent=2))
        if not args.out and not args.roller_study:
            return

    payload: dict = {"machine": machine(), "step_s": STEP_S, "physics_dt_s": 0.002}
    if args.roller_study:
        payload["roller_study"] = roller_study(args.sim_seconds, args.repeats)
    else:
        results = []
        for wheels in ("rollers", "fast"):
            track = tracking(wheels)
            nominal = tracking(wheels, wheel_radius_m=0.05)
            for n in args.pedestrians:
                row = {
                    "wheels": wheels, "pedestrians": n,
                    **time_world(world_config(wheels), n, args.sim_seconds, args.repeats),
                    **track, "tracking_error_uncalibrated": nominal["tracking_error"],
                    "effective_wheel_radius_m": calibrated_wheel_radius(wheels, DEFAULT_NUM_ROLLERS),
                }
                results.append(row)
                print(json.dumps({k: v for k, v in row.items() if k != "tracking_errors"}))
        payload["results"] = results
        payload["num_rollers"] = DEFAULT_NUM_ROLLERS
        if not args.no_drift:
            payload["odometry_drift"] = odometry_drift()
            for row in payload["odometry_drift"]:
                print(json.dumps(row))
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(payload, indent=2) + "\n")
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
