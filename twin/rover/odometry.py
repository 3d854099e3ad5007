"""Wheel-encoder odometry: the rover's pose estimate from encoder count increments.

Each update turns the count increments of the four wheels into a body displacement with the
least-squares mecanum forward kinematics and integrates it on SE(2) (midpoint heading), in the
world frame the estimate was started in.
"""

from __future__ import annotations

import math

import numpy as np

from twin.rover.encoders import EncoderConfig
from twin.rover.kinematics import MecanumGeometry, forward_kinematics


class WheelOdometry:
    """Pose estimate (x, y, yaw) in the world frame and body velocity estimate from encoders."""

    def __init__(self, geometry: MecanumGeometry, encoder: EncoderConfig):
        self.geometry = geometry
        self.encoder = encoder
        # Forward kinematics per count: rows of the least-squares inverse times radians per count, as floats.
        fk = forward_kinematics(np.eye(4), geometry).T * encoder.rad_per_count
        self._fk_rows = tuple(tuple(float(x) for x in row) for row in fk)
        self._pose = np.zeros(3)
        self._vel_robot = np.zeros(3)
        self._last_counts: np.ndarray | None = None

    def reset(self, pose_world: np.ndarray, counts: np.ndarray) -> None:
        """Start at `pose_world` (x, y, yaw) with the current encoder `counts` (4,)."""
        self._pose = np.array(pose_world, dtype=np.float64)
        self._vel_robot = np.zeros(3)
        self._last_counts = np.array(counts, dtype=np.int64)

    def update(self, counts: np.ndarray, dt_s: float) -> np.ndarray:
        """Integrate the increment since the last counts over `dt_s` seconds; returns the pose (3,)."""
        if self._last_counts is None:
            raise RuntimeError("WheelOdometry.update before reset")
        counts = np.asarray(counts, dtype=np.int64)
        c0, c1, c2, c3 = (counts - self._last_counts).tolist()
        self._last_counts = counts.copy()
        dx, dy, dyaw = (a * c0 + b * c1 + c * c2 + d * c3 for a, b, c, d in self._fk_rows)
        yaw_mid = self._pose[2] + 0.5 * dyaw
        c, s = math.cos(yaw_mid), math.sin(yaw_mid)
        self._pose[0] += c * dx - s * dy
        self._pose[1] += s * dx + c * dy
        self._pose[2] = (self._pose[2] + dyaw + math.pi) % (2.0 * math.pi) - math.pi  # wrap to [-pi, pi)
        self._vel_robot = np.array([dx / dt_s, dy / dt_s, dyaw / dt_s])
        return self._pose.copy()

    @property
    def pose_world(self) -> np.ndarray:
        """(3,) estimated x, y (m) and yaw (rad) in the world frame (a copy)."""
        return self._pose.copy()

    @property
    def velocity_robot(self) -> np.ndarray:
        """(3,) estimated vx, vy (m/s) and wz (rad/s) in the robot frame over the last update (a copy)."""
        return self._vel_robot.copy()
