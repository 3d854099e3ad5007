"""The data passed between stages: LaserScan, Detections, Tracks, NavState (the only thing a policy sees), Command.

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
from typing import Any, Protocol, runtime_checkable

import numpy as np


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


@dataclass(frozen=True, kw_only=True)
class LaserScan:
    """One 2D LiDAR scan, fields as ROS ``sensor_msgs/LaserScan`` (SI units, sensor frame = robot frame).

    Beam ``i`` points at ``angle_min + i * angle_increment`` (rad, counter-clockwise from the robot's
    x axis) and was taken at ``stamp + i * time_increment`` (s). ``ranges`` (float32, m): a value
    outside ``[range_min, range_max)`` is not a measurement (no return: ``range_max`` or ``inf``
    per the sensor's setting; a dropped beam: ``nan``).
    """

    stamp: float
    angle_min: float
    angle_increment: float
    time_increment: float
    scan_time: float
    range_min: float
    range_max: float
    ranges: np.ndarray

    @property
    def angle_max(self) -> float:
        return self.angle_min + (len(self.ranges) - 1) * self.angle_increment

    def angles(self) -> np.ndarray:
        """(n,) float64 beam angles (rad)."""
        return self.angle_min + self.angle_increment * np.arange(len(self.ranges))

    def valid(self) -> np.ndarray:
        """(n,) bool: beams holding a measurement."""
        r = self.ranges
        with np.errstate(invalid="ignore"):
            return (r >= self.range_min) & (r < self.range_max)


@dataclass(frozen=True, kw_only=True)
class Detections:
    """Person candidates of one scan, robot frame (x forward, y left), K of them."""

    stamp: float
    pos_robot: np.ndarray  # (K, 2) float64 m, estimated person centre
    radius: np.ndarray  # (K,) m, fitted radius
    width: np.ndarray  # (K,) m, extent of the segment's end points
    num_points: np.ndarray  # (K,) int, beams in the segment
    partial: np.ndarray  # (K,) bool, silhouette cut by a nearer object or the field of view's edge

    def __len__(self) -> int:
        return int(self.pos_robot.shape[0])


@dataclass(frozen=True, kw_only=True)
class Tracks:
    """Tracked people at ``stamp``, world frame, T of them (tentative and confirmed)."""

    stamp: float
    ids: np.ndarray  # (T,) int64, unique over a tracker's life
    pos_world: np.ndarray  # (T, 2) m
    vel_world: np.ndarray  # (T, 2) m/s
    cov: np.ndarray  # (T, 4, 4) state covariance of (x, y, vx, vy)
    confirmed: np.ndarray  # (T,) bool
    age_s: np.ndarray  # (T,) time since birth
    coast_s: np.ndarray  # (T,) time since the last matched detection (0 when matched now)

    def __len__(self) -> int:
        return int(self.ids.shape[0])


@runtime_checkable
class Policy(Protocol):
    """What every policy offers the evaluation, the twin's loop and the sweeps.

    A policy maps a batched ``NavState`` to world-frame velocity commands (B, 2) in m/s.
    Stochastic policies take their randomness from `generator` (a ``np.random.Generator``, a
    ``torch.Generator``, an int seed, or per-row streams keyed by (seed, episode, step) such as
    ``twin.noise.EpisodeNoise``) or from caller-supplied `noise`, so a test that passes fixed noise
    gets an exact answer.
    """

    #: Registry name, e.g. "orca" or "teacher_qsm".
    name: str
    #: Network function evaluations per action (0 for analytic policies).
    nfe: int

    def act(self, state: NavState, *, generator: Any = None, noise: np.ndarray | None = None) -> np.ndarray:
        """World-frame velocities (B, 2), m/s, for the B scenes of `state`."""
        ...
