"""Scripted rover maneuvers in the twin: the closed-loop square path that measures odometry drift.

The square is driven like a differential robot would (forward along each side, turn in place at
each corner) so that both translation and yaw errors of the odometry accumulate. The path
follower steers on ground truth; the odometry runs alongside and is compared with it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from twin.contracts import Command
from twin.geometry import wrap_angle
from twin.world.calibration import empty_scenario
from twin.world.twin_world import TwinWorld


@dataclass(frozen=True, kw_only=True)
class DriftReport:
    """Odometry error after a closed square path (m, rad)."""

    side_m: float
    path_length_m: float
    sim_time_s: float
    final_position_error_m: float
    max_position_error_m: float
    final_yaw_error_rad: float
    truth_closure_error_m: float  # how far the rover itself ended from its start

    @property
    def drift_percent_of_path(self) -> float:
        return 100.0 * self.final_position_error_m / self.path_length_m

    def as_dict(self) -> dict:
        out = dict(self.__dict__)
        out["drift_percent_of_path"] = self.drift_percent_of_path
        return out


class _Ramp:
    """Acceleration-limited commands, as a base controller would send them (m/s^2, rad/s^2)."""

    def __init__(self, dt_s: float, accel_mps2: float, yaw_accel_rad_s2: float):
        self.limits = np.array([accel_mps2, accel_mps2, yaw_accel_rad_s2]) * dt_s
        self.last = np.zeros(3)

    def __call__(self, vx: float, vy: float, wz: float) -> Command:
        self.last = self.last + np.clip(np.array([vx, vy, wz]) - self.last, -self.limits, self.limits)
        return Command(vx=float(self.last[0]), vy=float(self.last[1]), wz=float(self.last[2]))


def drive_square(
    world: TwinWorld,
    side_m: float = 2.5,
    speed_mps: float = 0.6,
    yaw_rate_rad_s: float = 1.0,
    accel_mps2: float = 1.0,
    yaw_accel_rad_s2: float = 3.0,
    seed: int = 0,
) -> DriftReport:
    """Drive a counter-clockwise square of `side_m` from the origin and report odometry drift.

    Commands are acceleration limited (`accel_mps2`, `yaw_accel_rad_s2`); harder steps saturate
    the motors, the wheels slip and the odometry drifts more (try accel_mps2=100).
    """
    out = world.reset(empty_scenario(), seed=seed)
    ramp = _Ramp(world.config.step_s, accel_mps2, yaw_accel_rad_s2)
    corners = np.array([[side_m, 0.0], [side_m, side_m], [0.0, side_m], [0.0, 0.0]])
    errors = []
    for corner in corners:
        # Turn toward the corner, then drive to it with heading and cross-track correction.
        while True:
            x, y, yaw = out.truth.robot_pose_world
            heading_err = float(wrap_angle(math.atan2(corner[1] - y, corner[0] - x) - yaw))
            if abs(heading_err) < 0.01:
                break
            out = _step(world, ramp(0.0, 0.0, float(np.clip(3.0 * heading_err, -1, 1)) * yaw_rate_rad_s))
            errors.append(_pos_err(out))
        while True:
            x, y, yaw = out.truth.robot_pose_world
            offset = corner - np.array([x, y])
            dist = float(np.linalg.norm(offset))
            if dist < 0.01:
                break
            c, s = math.cos(yaw), math.sin(yaw)
            along, across = c * offset[0] + s * offset[1], -s * offset[0] + c * offset[1]
            # Proportional approach (gain 2/s) capped at the cruise speed.
            v = 2.0 * np.array([along, across])
            v = v * min(1.0, speed_mps / max(float(np.linalg.norm(v)), 1e-9))
            heading_err = float(wrap_angle(math.atan2(offset[1], offset[0]) - yaw)) if dist > 0.1 else 0.0
            out = _step(world, ramp(float(v[0]), float(v[1]), 2.0 * heading_err))
            errors.append(_pos_err(out))
    truth = out.truth.robot_pose_world
    return DriftReport(
        side_m=side_m, path_length_m=4.0 * side_m, sim_time_s=out.truth.time_s,
        final_position_error_m=_pos_err(out), max_position_error_m=float(max(errors)),
        final_yaw_error_rad=float(abs(wrap_angle(out.odometry_pose_world[2] - truth[2]))),
        truth_closure_error_m=float(np.linalg.norm(truth[:2])),
    )


def _step(world: TwinWorld, command: Command):
    out = world.step(command)
    if out.failure is not None:
        raise RuntimeError(f"physics failure on the square path: {out.failure.cause}")
    if out.truth.time_s > 600.0:
        raise RuntimeError("the square path did not close within 600 s of simulated time")
    return out


def _pos_err(out) -> float:
    return float(np.linalg.norm(out.odometry_pose_world[:2] - out.truth.robot_pose_world[:2]))
