"""Velocity tracking of the twin rover against the kinematic ideal, and calibration of the kinematics.

A rolling mecanum wheel does not roll on its nominal radius: roller spheres sink into the floor
(soft contacts) and the contact point moves between rollers. Calibration drives straight ahead and
sideways, measures the steady body speed and scales the radius the kinematics uses so that
commanded and achieved speeds agree; then it turns in place and fits the effective yaw lever
lx + ly the same way (the UMBmark idea: radius and wheelbase). Tracking error of a command is

    |v_measured - v_commanded| / |v_commanded|   with v = (vx, vy, wz * footprint radius)

so a yaw rate counts as the rim speed of the 0.3 m footprint.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from twin.contracts import Command
from twin.crowd.scenarios import Scenario
from twin.world.calibration_store import CALIBRATION_FILE, WHEEL_RADIUS, YAW_LEVER, CalibrationStore, calibration_key
from twin.world.twin_world import TwinWorld, TwinWorldConfig

#: Commands of the tracking test (forward, sideways, diagonal, rotation), body frame.
TRACKING_COMMANDS: dict[str, Command] = {
    "forward": Command(vx=0.6, vy=0.0, wz=0.0),
    "sideways": Command(vx=0.0, vy=0.6, wz=0.0),
    "diagonal": Command(vx=0.45, vy=0.45, wz=0.0),
    "rotation": Command(vx=0.0, vy=0.0, wz=1.5),
}


def empty_scenario(robot_radius: float = 0.3) -> Scenario:
    """The rover alone at the origin, facing +x (goal 10 m ahead)."""
    return Scenario(
        robot_start=np.zeros(2), robot_goal=np.array([10.0, 0.0]), robot_radius=robot_radius,
        human_start=np.zeros((0, 2)), human_goal=np.zeros((0, 2)), human_radius=np.zeros(0),
    )


def steady_velocity(
    world: TwinWorld, command: Command, settle_s: float = 1.0, measure_s: float = 1.0, seed: int = 0
) -> np.ndarray:
    """Mean true body velocity (vx, vy, wz) in the robot frame over `measure_s` after `settle_s`.

    The mean over a whole window averages the roller ripple; it equals displacement / time.
    """
    world.reset(empty_scenario(), seed=seed)
    dt = world.config.step_s
    for _ in range(round(settle_s / dt)):
        out = world.step(command)
        if out.failure is not None:
            raise RuntimeError(f"physics failure while settling: {out.failure.cause}")
    samples = []
    for _ in range(round(measure_s / dt)):
        out = world.step(command)
        if out.failure is not None:
            raise RuntimeError(f"physics failure while measuring: {out.failure.cause}")
        samples.append(out.truth.robot_vel_robot)
    return np.mean(samples, axis=0)


def tracking_error(measured: np.ndarray, command: Command, footprint_radius_m: float = 0.3) -> float:
    """Relative error of a measured body velocity against the command (see module docstring)."""
    scale = np.array([1.0, 1.0, footprint_radius_m])
    want = np.array([command.vx, command.vy, command.wz]) * scale
    return float(np.linalg.norm(np.asarray(measured) * scale - want) / np.linalg.norm(want))


def tracking_errors(config: TwinWorldConfig, commands: dict[str, Command] = TRACKING_COMMANDS) -> dict[str, float]:
    """Steady-state tracking error of each command."""
    world = TwinWorld(config)
    footprint = config.scene.design.footprint_radius_m
    return {name: tracking_error(steady_velocity(world, cmd), cmd, footprint) for name, cmd in commands.items()}


def calibrate_wheel_radius(config: TwinWorldConfig, speed_mps: float = 0.6) -> float:
    """Effective wheel radius (m): the radius that makes the straight-ahead speed match the command.

    Uses the forward and the sideways run (both equally weighted): the rollers carry the load
    differently in the two, and one radius must serve both.
    """
    nominal = config.scene.design.wheel_radius_m
    lever = config.scene.design.mecanum_geometry().yaw_lever_m
    world = TwinWorld(replace(config, wheel_radius_m=nominal, yaw_lever_m=lever))
    forward = steady_velocity(world, Command(vx=speed_mps, vy=0.0))[0] / speed_mps
    sideways = steady_velocity(world, Command(vx=0.0, vy=speed_mps))[1] / speed_mps
    return float(nominal * 0.5 * (forward + sideways))


def calibrate_yaw_lever(config: TwinWorldConfig, wheel_radius_m: float, yaw_rate_rad_s: float = 1.5) -> float:
    """Effective lx + ly (m) that makes the turn-in-place rate match the command, given the radius."""
    nominal = config.scene.design.mecanum_geometry().yaw_lever_m
    world = TwinWorld(replace(config, wheel_radius_m=wheel_radius_m, yaw_lever_m=nominal))
    measured = steady_velocity(world, Command(vx=0.0, vy=0.0, wz=yaw_rate_rad_s))[2]
    return float(nominal * yaw_rate_rad_s / measured)


def calibrate(config: TwinWorldConfig) -> tuple[float, float]:
    """(effective wheel radius, effective yaw lever) in m, for this wheel model and roller count."""
    radius = calibrate_wheel_radius(config)
    return radius, calibrate_yaw_lever(config, radius)


def write_calibration(
    radii: dict[str, float], levers: dict[str, float], path: Path = CALIBRATION_FILE, provenance: dict | None = None,
    replace_all: bool = False,
) -> None:
    """Merge effective radii and yaw levers (keys from `calibration_key`) into the calibration file
    (or, with `replace_all`, write only these)."""
    CalibrationStore(path).put({WHEEL_RADIUS: radii, YAW_LEVER: levers}, provenance, replace_all)


__all__ = [
    "TRACKING_COMMANDS", "calibrate", "calibrate_wheel_radius", "calibrate_yaw_lever", "calibration_key",
    "empty_scenario", "steady_velocity", "tracking_error", "tracking_errors", "write_calibration",
]
