"""Analytic baselines: straight to the goal, and CrowdNav's ORCA robot."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from twin.contracts import NavState
from twin.crowd.humans import HumanModel, preferred_velocity
from twin.crowd.orca import compute_velocities
from twin.geometry import world_from_goal


def _to_goal_pref(state: NavState) -> np.ndarray:
    """CrowdNav's preferred velocity in the goal frame: unit vector, raw offset within 1 m."""
    offset = np.stack([state.goal_dist, np.zeros_like(state.goal_dist)], axis=1).astype(np.float64)
    return preferred_velocity(np.zeros_like(offset), offset)


@dataclass
class StraightPolicy:
    """Drive straight at the goal at v_pref, ignoring everyone (CrowdNav's `linear` policy)."""

    name: str = "straight"
    nfe: int = 0

    def act(self, state: NavState, *, generator=None, noise=None) -> np.ndarray:
        vel_goal = np.stack([state.v_pref, np.zeros_like(state.v_pref)], axis=1).astype(np.float64)
        return world_from_goal(vel_goal, state.goal_heading)


@dataclass
class OrcaPolicy:
    """CrowdNav's ORCA robot: one ORCA step with the robot as agent 0 (radius r + 0.01), preferred
    velocity toward its goal, and the observed humans as agents with preferred velocity 0."""

    name: str = "orca"
    nfe: int = 0
    model: HumanModel = HumanModel()
    safety_space_m: float = 0.0

    def act(self, state: NavState, *, generator=None, noise=None) -> np.ndarray:
        b, h = state.batch_size, state.max_humans
        pos = np.zeros((b, h + 1, 2))
        vel = np.zeros((b, h + 1, 2))
        pref = np.zeros((b, h + 1, 2))
        radii = np.zeros((b, h + 1))
        pos[:, 1:] = state.human_pos
        vel[:, 0] = state.robot_vel
        vel[:, 1:] = state.human_vel
        pref[:, 0] = _to_goal_pref(state)
        pad = self.model.radius_padding_m + self.safety_space_m
        radii[:, 0] = state.robot_radius + pad
        radii[:, 1:] = np.where(state.human_mask, state.human_radius + pad, 0.0)
        speeds = np.repeat(state.v_pref[:, None].astype(np.float64), h + 1, axis=1)
        seen = np.concatenate([np.ones((b, 1), bool), state.human_mask], axis=1)
        new = compute_velocities(pos, vel, pref, radii, speeds, visible_to_others=seen, **self.model.orca_kwargs())
        return world_from_goal(new[:, 0], state.goal_heading)
