"""The data passed between stages: NavState (the only thing a policy sees), Command.

Every array is batched: B is the number of scenes, H the padded number of humans. Arrays are
float32 unless noted; units are SI (m, m/s, rad).

Frames
------
``goal`` frame: origin at the robot, x axis pointing from the robot to its goal, z up (CrowdNav's
``rotate()``). ``world`` frame: the scene's fixed frame. ``goal_heading_world_rad`` turns one into
the other (see ``twin.geometry.world_from_goal``).

NavState fields
---------------
================  ===========  ======  ===========================================================
field             shape        unit    meaning
================  ===========  ======  ===========================================================
goal_dist         (B,)         m       distance from the robot centre to its goal
v_pref            (B,)         m/s     robot preferred (= maximum) speed
robot_radius      (B,)         m       robot footprint radius
robot_vel         (B, 2)       m/s     robot velocity, goal frame
goal_heading      (B,)         rad     heading of the goal direction in the world frame (float64)
human_pos         (B, H, 2)    m       human centre relative to the robot, goal frame
human_vel         (B, H, 2)    m/s     human velocity, goal frame
human_radius      (B, H)       m       human radius
human_mask        (B, H)       bool    True where the slot holds a real (observed) human
================  ===========  ======  ===========================================================

Padded slots (mask False) hold zeros and must be ignored by consumers. The kinematic world
fills NavState from ground truth; the MuJoCo twin fills it from odometry and LiDAR perception.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Width of the per-human joint feature vector of ``NavState.joint_features`` (CrowdNav/SARL layout).
JOINT_FEATURES = 13
#: Width of the robot-only feature vector of ``NavState.robot_features``.
ROBOT_FEATURES = 6


@dataclass(frozen=True, kw_only=True)
class NavState:
    """Robot-centric, goal-aligned navigation state of B scenes (see the module docstring)."""

    goal_dist: np.ndarray
    v_pref: np.ndarray
    robot_radius: np.ndarray
    robot_vel: np.ndarray
    goal_heading: np.ndarray
    human_pos: np.ndarray
    human_vel: np.ndarray
    human_radius: np.ndarray
    human_mask: np.ndarray

    def __post_init__(self) -> None:
        b = self.goal_dist.shape[0]
        h = self.human_pos.shape[1] if self.human_pos.ndim == 3 else -1
        expected = {
            "goal_dist": (b,), "v_pref": (b,), "robot_radius": (b,), "robot_vel": (b, 2),
            "goal_heading": (b,), "human_pos": (b, h, 2), "human_vel": (b, h, 2),
            "human_radius": (b, h), "human_mask": (b, h),
        }
        for name, shape in expected.items():
            got = getattr(self, name).shape
            if got != shape:
                raise ValueError(f"NavState.{name} has shape {got}, expected {shape}")
        if self.human_mask.dtype != np.bool_:
            raise ValueError(f"NavState.human_mask must be bool, got {self.human_mask.dtype}")

    @property
    def batch_size(self) -> int:
        return int(self.goal_dist.shape[0])

    @property
    def max_humans(self) -> int:
        return int(self.human_pos.shape[1])

    def robot_features(self) -> np.ndarray:
        """(B, 6) float32: [goal_dist, v_pref, robot_vel_x, robot_vel_y, robot_radius, theta=0]."""
        return np.concatenate(
            [
                self.goal_dist[:, None], self.v_pref[:, None], self.robot_vel,
                self.robot_radius[:, None], np.zeros_like(self.goal_dist)[:, None],
            ],
            axis=1,
        ).astype(np.float32)

    def joint_features(self) -> np.ndarray:
        """(B, H, 13) float32, CrowdNav's rotated joint state per human.

        [goal_dist, v_pref, theta, robot_radius, robot_vx, robot_vy, px, py, vx, vy, human_radius,
        distance robot-human, radius sum]; padded slots are zero.
        """
        b, h = self.batch_size, self.max_humans
        rob = np.broadcast_to(
            np.stack(
                [self.goal_dist, self.v_pref, np.zeros_like(self.goal_dist), self.robot_radius,
                 self.robot_vel[:, 0], self.robot_vel[:, 1]],
                axis=1,
            )[:, None, :],
            (b, h, 6),
        )
        da = np.linalg.norm(self.human_pos, axis=-1)
        hum = np.concatenate(
            [self.human_pos, self.human_vel, self.human_radius[..., None], da[..., None],
             (self.human_radius + self.robot_radius[:, None])[..., None]],
            axis=-1,
        )
        out = np.concatenate([rob, hum], axis=-1).astype(np.float32)
        out[~self.human_mask] = 0.0
        return out

    def select(self, index: np.ndarray) -> NavState:
        """The sub-batch at `index` (a boolean mask or integer indices), as copies."""
        return NavState(**{name: np.array(getattr(self, name)[index]) for name in _FIELDS})


_FIELDS = (
    "goal_dist", "v_pref", "robot_radius", "robot_vel", "goal_heading",
    "human_pos", "human_vel", "human_radius", "human_mask",
)


@dataclass(frozen=True, kw_only=True)
class Command:
    """Body-frame velocity command for a mecanum base: vx forward, vy left (m/s), wz yaw rate (rad/s)."""

    vx: float
    vy: float
    wz: float = 0.0
