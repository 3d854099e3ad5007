"""The action space shared by every learned policy, and the projection samplers apply at every step.

A policy's native action is the goal-frame velocity divided by v_pref (x toward the goal). The
robot is holonomic with ``|v| <= v_pref``: a disk. Diffusion samplers keep their running sample
inside the action domain after every step (the QSM reference code clips to a box), and what that
projection looks like decides where a strong Q-gradient piles the samples up:

``"disk"`` (default)
    The unit disk itself, projected radially (``x / max(1, |x|)``). The projection commutes with
    rotations: a Q-gradient pushing outward leaves the sample on the full-speed circle, and its
    tangential part moves it to the best heading. No heading is special.

``"box_clip"`` (legacy, the first shipped teacher)
    The box ``[-1, 1]^2`` clamped per axis; the world then clips the speed to v_pref. A clamped
    corner absorbs every push inside a 90-degree cone, so an outward Q-gradient parks samples in
    the corners: the first teacher drove at a constant 45-degree bearing to its goal (median
    action angle -45 degrees, 40% of its actions in a corner) and took spiral arcs of 11-12.5 m
    for an 8 m crossing. Mapping the box onto the disk (an elliptical grid map) does not help: the
    corners stay sticky, and such a run collapsed within 5 online minutes into driving away from
    the goal at -135 degrees (``runs/teacher_ellgrid_collapsed``; see README).

Functions accept numpy arrays or torch tensors (..., 2) and return the same kind.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from twin.geometry import goal_from_world, world_from_goal

ACTION_SPACES = ("disk", "box_clip")
DEFAULT_ACTION_SPACE = "disk"


def check_action_space(name: str) -> str:
    if name not in ACTION_SPACES:
        raise ValueError(f"action space must be one of {ACTION_SPACES}, got {name!r}")
    return name


def project(x: Any, space: str) -> Any:
    """Nearest point of the action domain: radial projection onto the unit disk, or per-axis clamp."""
    check_action_space(space)
    if isinstance(x, np.ndarray):
        if space == "box_clip":
            return np.clip(x, -1.0, 1.0)
        return x / np.maximum(np.linalg.norm(x, axis=-1, keepdims=True), 1.0)
    import torch

    if not isinstance(x, torch.Tensor):
        raise TypeError(f"expected a numpy array or torch tensor, got {type(x).__name__}")
    if space == "box_clip":
        return x.clamp(-1.0, 1.0)
    return x / x.norm(dim=-1, keepdim=True).clamp_min(1.0)


def to_velocity(x: np.ndarray, v_pref: np.ndarray, goal_heading: np.ndarray, space: str) -> np.ndarray:
    """Actions (B, 2) -> world-frame velocities (B, 2) in m/s, float64.

    ``"disk"``: |v| <= v_pref exactly. ``"box_clip"``: each goal-frame axis within v_pref (the world
    clips the norm).
    """
    goal = project(np.asarray(x, dtype=np.float64), space)
    v_goal = goal * np.asarray(v_pref, dtype=np.float64)[:, None]
    return world_from_goal(v_goal, np.asarray(goal_heading, dtype=np.float64))


def from_velocity(v_world: np.ndarray, v_pref: np.ndarray, goal_heading: np.ndarray, space: str) -> np.ndarray:
    """World-frame velocities (B, 2) -> actions (B, 2): the inverse of :func:`to_velocity` for
    velocities in the domain, the projection of the others."""
    goal = goal_from_world(np.asarray(v_world, dtype=np.float64), np.asarray(goal_heading, dtype=np.float64))
    return project(goal / np.asarray(v_pref, dtype=np.float64)[:, None], space)
