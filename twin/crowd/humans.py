"""The pedestrian model: CrowdNav's ORCA humans (parameters, preferred velocity, one crowd step)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from twin import constants as C
from twin.crowd.orca import compute_velocities
from twin.validation import require_int, require_non_negative, require_positive


@dataclass(frozen=True, kw_only=True)
class HumanModel:
    """CrowdNav's ORCA human (crowd_sim/envs/policy/orca.py at 20d6780)."""

    neighbor_dist_m: float = 10.0
    max_neighbors: int = 10
    time_horizon_s: float = 5.0
    #: ORCA's time step (collision branch only); CrowdNav passes the env step.
    time_step_s: float = C.CROWD_STEP_S
    #: CrowdNav adds 0.01 m to every radius inside ORCA (and a safety space, 0 by default).
    radius_padding_m: float = 0.01
    max_speed_mps: float = C.HUMAN_V_PREF_MPS
    #: Within this distance of its goal a human's preferred velocity is the raw offset.
    slowdown_dist_m: float = 1.0

    def __post_init__(self) -> None:
        require_positive(self, "neighbor_dist_m", "time_horizon_s", "time_step_s", "max_speed_mps", "slowdown_dist_m")
        require_int(self, "max_neighbors", minimum=0)
        require_non_negative(self, "radius_padding_m")

    def orca_kwargs(self) -> dict:
        return dict(time_step=self.time_step_s, neighbor_dist=self.neighbor_dist_m,
                    max_neighbors=self.max_neighbors, time_horizon=self.time_horizon_s)


def preferred_velocity(pos: np.ndarray, goal: np.ndarray, slowdown_dist_m: float = 1.0) -> np.ndarray:
    """Unit vector toward the goal, or the raw offset when closer than `slowdown_dist_m` (CrowdNav).

    CrowdNav normalises only when the distance exceeds 1 m, i.e. it assumes v_pref = 1 m/s.
    """
    offset = goal - pos
    dist = np.linalg.norm(offset, axis=-1, keepdims=True)
    return np.where(dist > slowdown_dist_m, offset / np.maximum(dist, 1e-12), offset)


def human_velocities(
    model: HumanModel,
    robot_pos: np.ndarray,
    robot_vel: np.ndarray,
    human_pos: np.ndarray,
    human_vel: np.ndarray,
    human_goal: np.ndarray,
    robot_visible,
    human_radius: np.ndarray,
    robot_radius,
) -> np.ndarray:
    """New velocities of every human after one crowd step, m/s, world frame.

    Shapes: robot_* (2,) with human_* (N, 2)/(N,), or batched (B, 2) with (B, N, 2)/(B, N);
    `robot_visible` and `robot_radius` are scalars or (B,). The robot enters ORCA as one more agent
    (its velocity as observed, preferred velocity irrelevant) that the humans see only where
    `robot_visible`. CrowdNav solves one ORCA per human in which the others have preferred
    velocity 0; a human's own solution does not depend on its neighbours' preferred velocities,
    so a single shared ORCA step gives the same result.
    """
    batched = np.ndim(human_pos) == 3
    if not batched:
        robot_pos, robot_vel, human_pos, human_vel, human_goal, human_radius = (
            np.asarray(a)[None] for a in (robot_pos, robot_vel, human_pos, human_vel, human_goal, human_radius)
        )
    b, n = human_pos.shape[:2]
    pos = np.concatenate([robot_pos[:, None, :], human_pos], axis=1)
    vel = np.concatenate([robot_vel[:, None, :], human_vel], axis=1)
    pref = np.concatenate(
        [np.zeros((b, 1, 2)), preferred_velocity(human_pos, human_goal, model.slowdown_dist_m)], axis=1
    )
    radii = np.concatenate(
        [np.broadcast_to(np.asarray(robot_radius, float), (b,))[:, None], human_radius], axis=1
    ) + model.radius_padding_m
    speeds = np.full((b, n + 1), model.max_speed_mps)
    seen = np.ones((b, n + 1), dtype=bool)
    seen[:, 0] = np.broadcast_to(np.asarray(robot_visible, bool), (b,))
    new = compute_velocities(pos, vel, pref, radii, speeds, visible_to_others=seen, **model.orca_kwargs())
    out = new[:, 1:]
    return out if batched else out[0]
