"""The action space shared by every learned policy: a box the networks live in, mapped onto the speed disk.

Diffusion and flow samplers work in the box ``x in [-1, 1]^2`` (DDPM clips to it at every step).
The robot is holonomic with ``|v| <= v_pref``, a disk. How the box becomes the disk matters:

``"box_clip"`` (legacy, the first shipped teacher)
    ``v = v_pref * x`` in the goal frame, the world then clips the norm to v_pref. Every point of
    the box outside the disk is a full-speed action, and the corners are the largest such region:
    a Q-gradient that asks for speed drives the samples into the corners, i.e. a constant 45-degree
    bearing to the goal. The first teacher did exactly that (median action angle -45 degrees,
    40% of actions in a corner) and drove spiral arcs of 11-12.5 m for an 8 m crossing.

``"disk"`` (default)
    Fong's elliptical grid mapping ``u = x sqrt(1 - y^2/2)``, ``v = y sqrt(1 - x^2/2)``: a smooth
    bijection of the box onto the unit disk that sends the box boundary onto the circle, so every
    heading is reachable at full speed from the boundary and no direction is favoured. Its inverse
    turns demonstrations (world velocities) into box actions exactly.

Functions accept numpy arrays or torch tensors (..., 2) and return the same kind.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from twin.geometry import goal_from_world, world_from_goal

ACTION_SPACES = ("disk", "box_clip")
DEFAULT_ACTION_SPACE = "disk"
_SQRT2 = 2.0**0.5


def _lib(x: Any):
    if isinstance(x, np.ndarray):
        return np
    import torch

    if isinstance(x, torch.Tensor):
        return torch
    raise TypeError(f"expected a numpy array or torch tensor, got {type(x).__name__}")


def _sqrt_pos(lib, v):
    return lib.sqrt(lib.clip(v, 0.0, None))


def box_to_disk(x):
    """Elliptical grid map of box points (..., 2) in [-1, 1]^2 onto the unit disk (inputs clipped to the box)."""
    lib = _lib(x)
    x = lib.clip(x, -1.0, 1.0)
    a, b = x[..., 0], x[..., 1]
    u = a * _sqrt_pos(lib, 1.0 - 0.5 * b * b)
    v = b * _sqrt_pos(lib, 1.0 - 0.5 * a * a)
    return lib.stack([u, v], -1)


def disk_to_box(u):
    """Inverse of :func:`box_to_disk`; points outside the unit disk are first scaled onto its circle."""
    lib = _lib(u)
    norm = lib.sqrt((u * u).sum(-1, keepdims=True) if lib is np else (u * u).sum(-1, keepdim=True))
    u = u / lib.clip(norm, 1.0, None)
    p, q = u[..., 0], u[..., 1]
    d = p * p - q * q
    a = 0.5 * _sqrt_pos(lib, 2.0 + d + 2.0 * _SQRT2 * p) - 0.5 * _sqrt_pos(lib, 2.0 + d - 2.0 * _SQRT2 * p)
    b = 0.5 * _sqrt_pos(lib, 2.0 - d + 2.0 * _SQRT2 * q) - 0.5 * _sqrt_pos(lib, 2.0 - d - 2.0 * _SQRT2 * q)
    return lib.clip(lib.stack([a, b], -1), -1.0, 1.0)


def check_action_space(name: str) -> str:
    if name not in ACTION_SPACES:
        raise ValueError(f"action space must be one of {ACTION_SPACES}, got {name!r}")
    return name


def box_to_velocity(x: np.ndarray, v_pref: np.ndarray, goal_heading: np.ndarray, space: str) -> np.ndarray:
    """Box actions (B, 2) -> world-frame velocities (B, 2) in m/s, float64.

    ``"disk"``: |v| <= v_pref exactly. ``"box_clip"``: each goal-frame axis within v_pref (the world
    clips the norm).
    """
    check_action_space(space)
    x = np.asarray(x, dtype=np.float64)
    goal = box_to_disk(x) if space == "disk" else np.clip(x, -1.0, 1.0)
    v_goal = goal * np.asarray(v_pref, dtype=np.float64)[:, None]
    return world_from_goal(v_goal, np.asarray(goal_heading, dtype=np.float64))


def velocity_to_box(v_world: np.ndarray, v_pref: np.ndarray, goal_heading: np.ndarray, space: str) -> np.ndarray:
    """World-frame velocities (B, 2) -> box actions (B, 2), the inverse of :func:`box_to_velocity`
    on velocities the robot can execute (|v| <= v_pref)."""
    check_action_space(space)
    goal = goal_from_world(np.asarray(v_world, dtype=np.float64), np.asarray(goal_heading, dtype=np.float64))
    goal = goal / np.asarray(v_pref, dtype=np.float64)[:, None]
    return disk_to_box(goal) if space == "disk" else np.clip(goal, -1.0, 1.0)
