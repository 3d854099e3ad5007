"""The NavState the policy sees, from odometry and confirmed tracks (or from ground truth, on request).

API::

    estimator = NavStateEstimator(EstimatorConfig())           # source="perception" by default
    state = estimator.navstate(odometry_pose_world, odometry_vel_robot, goal_world, tracks=tracks)
    # EstimatorConfig(source="ground_truth") takes the true state instead (ground_truth=GroundTruthState(...)),
    # so a run can separate perception error from physics error.

Both paths go through the public builder ``twin.navstate.build_navstate``, so the layout is the
one the policies were trained on. On the perception path only confirmed tracks enter: a person
the sensor never saw (or lost for longer than the tracker coasts) is absent, as on a robot. Every
human gets ``human_radius_m`` (CrowdNav's 0.3 m, what the policies were trained with), not the
detector's noisy radius fit. With more tracks than ``max_humans`` the nearest are kept.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from twin.constants import HUMAN_RADIUS_M, ROBOT_RADIUS_M, ROBOT_V_PREF_MPS
from twin.contracts import NavState, Tracks
from twin.navstate import build_navstate
from twin.validation import require_choice, require_positive


@dataclass(frozen=True, kw_only=True)
class EstimatorConfig:
    """Where the NavState comes from and the robot/human constants it carries."""

    source: str = "perception"  # or "ground_truth"
    human_radius_m: float = HUMAN_RADIUS_M
    robot_radius_m: float = ROBOT_RADIUS_M
    v_pref_m_s: float = ROBOT_V_PREF_MPS
    #: Human slots of the NavState (None: as many as there are humans).
    max_humans: int | None = None

    def __post_init__(self) -> None:
        require_choice(self, "source", ("perception", "ground_truth"))
        require_positive(self, "human_radius_m", "robot_radius_m", "v_pref_m_s")
        if self.max_humans is not None and not (isinstance(self.max_humans, int) and self.max_humans >= 0):
            raise ValueError(f"EstimatorConfig.max_humans must be None or an int >= 0, got {self.max_humans!r}")


@dataclass(frozen=True, kw_only=True)
class GroundTruthState:
    """The true world-frame state, for the ground-truth switch (and for metrics), never for perception."""

    robot_pose_world: np.ndarray  # (3,)
    robot_vel_world: np.ndarray  # (2,) or (3,)
    human_pos_world: np.ndarray  # (N, 2)
    human_vel_world: np.ndarray  # (N, 2)


def estimate_navstate(
    robot_pose_world: np.ndarray, robot_vel_robot: np.ndarray, goal_world: np.ndarray, tracks: Tracks,
    config: EstimatorConfig = EstimatorConfig(),
) -> NavState:
    """NavState (batch of one) from the robot's own pose and body velocity and the confirmed tracks."""
    pose = np.asarray(robot_pose_world, dtype=np.float64)
    vel_r = np.asarray(robot_vel_robot, dtype=np.float64)[:2]
    c, s = np.cos(pose[2]), np.sin(pose[2])
    vel_w = np.array([c * vel_r[0] - s * vel_r[1], s * vel_r[0] + c * vel_r[1]])
    keep = np.flatnonzero(tracks.confirmed)
    pos, vel = tracks.pos_world.reshape(-1, 2)[keep], tracks.vel_world.reshape(-1, 2)[keep]
    return _build(pose[:2], vel_w, goal_world, pos, vel, config)


def truth_navstate(truth: GroundTruthState, goal_world: np.ndarray, config: EstimatorConfig = EstimatorConfig()
                   ) -> NavState:
    """NavState (batch of one) from the true state: every human, exact positions and velocities."""
    return _build(np.asarray(truth.robot_pose_world, np.float64)[:2],
                  np.asarray(truth.robot_vel_world, np.float64)[:2], goal_world,
                  np.asarray(truth.human_pos_world, np.float64).reshape(-1, 2),
                  np.asarray(truth.human_vel_world, np.float64).reshape(-1, 2), config)


def _build(robot_pos, robot_vel, goal, human_pos, human_vel, config: EstimatorConfig) -> NavState:
    h = config.max_humans
    if h is not None and len(human_pos) > h:
        nearest = np.argsort(np.hypot(*(human_pos - robot_pos).T), kind="stable")[:h]
        human_pos, human_vel = human_pos[nearest], human_vel[nearest]
    return build_navstate(
        robot_pos, robot_vel, np.asarray(goal, np.float64), human_pos, human_vel,
        np.full(len(human_pos), config.human_radius_m), v_pref=config.v_pref_m_s,
        robot_radius=config.robot_radius_m, max_humans=h,
    )


class NavStateEstimator:
    """Chooses the NavState source by ``EstimatorConfig.source`` (see the module docstring)."""

    def __init__(self, config: EstimatorConfig = EstimatorConfig()):
        self.config = config

    def navstate(
        self, robot_pose_world: np.ndarray, robot_vel_robot: np.ndarray, goal_world: np.ndarray, *,
        tracks: Tracks | None = None, ground_truth: GroundTruthState | None = None,
    ) -> NavState:
        if self.config.source == "ground_truth":
            if ground_truth is None:
                raise ValueError("NavStateEstimator(source='ground_truth').navstate needs ground_truth=")
            return truth_navstate(ground_truth, goal_world, self.config)
        if tracks is None:
            raise ValueError("NavStateEstimator(source='perception').navstate needs tracks=")
        return estimate_navstate(robot_pose_world, robot_vel_robot, goal_world, tracks, self.config)
