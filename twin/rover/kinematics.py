"""Mecanum inverse and forward kinematics of a four-wheel base (X roller pattern, seen from above).

Frames: ``robot`` is x forward, y left, z up, origin at the geometric centre of the four wheel
contacts. Wheel order everywhere is ``WHEEL_NAMES``: front_left, front_right, rear_left, rear_right.
A positive wheel speed rolls that wheel forward (+x). Wheel speeds are rad/s, body velocities
(vx, vy) m/s and yaw rate wz rad/s.

Each wheel's roller axis at the ground contact points along (1, s_i)/sqrt(2) in the robot frame,
with s = (-1, +1, +1, -1). The wheel constrains the contact velocity along that axis, which gives

    w_i = (v_i . (1, s_i)) / r   with v_i = (vx - wz * y_i, vy + wz * x_i) the wheel-centre velocity,

    w_fl = (vx - vy - (lx + ly) wz) / r      w_fr = (vx + vy + (lx + ly) wz) / r
    w_rl = (vx + vy - (lx + ly) wz) / r      w_rr = (vx - vy + (lx + ly) wz) / r
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

WHEEL_NAMES = ("front_left", "front_right", "rear_left", "rear_right")
#: Sign s_i of the roller axis (1, s_i)/sqrt(2) at the contact of each wheel, in WHEEL_NAMES order.
ROLLER_SIGNS = np.array([-1.0, 1.0, 1.0, -1.0])
#: Sign of the lx/ly position of each wheel centre, in WHEEL_NAMES order.
WHEEL_X_SIGNS = np.array([1.0, 1.0, -1.0, -1.0])
WHEEL_Y_SIGNS = np.array([1.0, -1.0, 1.0, -1.0])


@dataclass(frozen=True, kw_only=True)
class MecanumGeometry:
    """Geometry the kinematics needs: wheel radius and wheel-centre offsets (m)."""

    wheel_radius_m: float = 0.05
    half_wheelbase_m: float = 0.17
    half_track_m: float = 0.18

    def __post_init__(self) -> None:
        for name in ("wheel_radius_m", "half_wheelbase_m", "half_track_m"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0.0):
                raise ValueError(f"MecanumGeometry.{name} must be a positive finite number, got {value!r}")

    @property
    def wheel_positions_robot(self) -> np.ndarray:
        """(4, 2) wheel-centre positions in the robot frame (m), WHEEL_NAMES order."""
        return np.stack([WHEEL_X_SIGNS * self.half_wheelbase_m, WHEEL_Y_SIGNS * self.half_track_m], axis=1)

    @property
    def yaw_lever_m(self) -> float:
        """lx + ly: wheel speed per unit yaw rate is yaw_lever_m / wheel_radius_m."""
        return self.half_wheelbase_m + self.half_track_m

    def with_yaw_lever(self, yaw_lever_m: float) -> MecanumGeometry:
        """The same base with lx and ly scaled so that lx + ly = `yaw_lever_m` (an effective, calibrated value)."""
        scale = yaw_lever_m / self.yaw_lever_m
        return MecanumGeometry(
            wheel_radius_m=self.wheel_radius_m, half_wheelbase_m=self.half_wheelbase_m * scale,
            half_track_m=self.half_track_m * scale,
        )

    def with_wheel_radius(self, wheel_radius_m: float) -> MecanumGeometry:
        """The same base with another (e.g. calibrated, effective) wheel radius."""
        return MecanumGeometry(
            wheel_radius_m=wheel_radius_m, half_wheelbase_m=self.half_wheelbase_m, half_track_m=self.half_track_m
        )


def wheel_matrix(geometry: MecanumGeometry) -> np.ndarray:
    """(4, 3) matrix J with wheel_speeds = J @ (vx, vy, wz)."""
    pos = geometry.wheel_positions_robot
    s = ROLLER_SIGNS
    yaw = -pos[:, 1] + s * pos[:, 0]
    return np.stack([np.ones(4), s, yaw], axis=1) / geometry.wheel_radius_m


def inverse_kinematics(body_velocity: np.ndarray, geometry: MecanumGeometry) -> np.ndarray:
    """Wheel speeds (..., 4) rad/s for body velocities (..., 3) = (vx, vy, wz) in the robot frame."""
    return np.asarray(body_velocity, dtype=np.float64) @ wheel_matrix(geometry).T


def forward_kinematics(wheel_speeds: np.ndarray, geometry: MecanumGeometry) -> np.ndarray:
    """Least-squares body velocity (..., 3) = (vx, vy, wz) for wheel speeds (..., 4) rad/s.

    The four wheels over-determine the three body velocities; inconsistent wheel speeds (slip,
    noise) are resolved in the least-squares sense, which is the exact inverse on consistent ones.
    """
    return np.asarray(wheel_speeds, dtype=np.float64) @ _pinv(geometry).T


@lru_cache(maxsize=32)
def _pinv(geometry: MecanumGeometry) -> np.ndarray:
    pinv = np.linalg.pinv(wheel_matrix(geometry))
    pinv.setflags(write=False)
    return pinv
