"""SE(2) helpers: angle wrapping and rotations between the world, goal-aligned and robot frames."""

from __future__ import annotations

import numpy as np


def wrap_angle(angle_rad: np.ndarray | float) -> np.ndarray | float:
    """Wrap angles to [-pi, pi)."""
    return (np.asarray(angle_rad) + np.pi) % (2.0 * np.pi) - np.pi


def rotate(vec: np.ndarray, angle_rad: np.ndarray) -> np.ndarray:
    """Rotate 2D vectors (..., 2) counter-clockwise by angle_rad, broadcast over leading axes.

    `angle_rad` has the shape of `vec` without its last axis, or any shape that broadcasts to it.
    """
    c = np.cos(angle_rad)[..., None]
    s = np.sin(angle_rad)[..., None]
    x = vec[..., 0:1]
    y = vec[..., 1:2]
    return np.concatenate([c * x - s * y, s * x + c * y], axis=-1)


def goal_from_world(vec_world: np.ndarray, goal_heading_world_rad: np.ndarray) -> np.ndarray:
    """Express world-frame vectors in the goal-aligned frame (x toward the goal)."""
    return rotate(vec_world, -goal_heading_world_rad)


def world_from_goal(vec_goal: np.ndarray, goal_heading_world_rad: np.ndarray) -> np.ndarray:
    """Express goal-aligned vectors in the world frame."""
    return rotate(vec_goal, goal_heading_world_rad)


def robot_from_world(vec_world: np.ndarray, yaw_world_rad: np.ndarray | float) -> np.ndarray:
    """Express world-frame vectors in a body frame whose x axis has heading `yaw_world_rad` (robot frame)."""
    return rotate(vec_world, -np.asarray(yaw_world_rad))


def world_from_robot(vec_robot: np.ndarray, yaw_world_rad: np.ndarray | float) -> np.ndarray:
    """Express body-frame vectors (x forward, y left) in the world frame."""
    return rotate(vec_robot, np.asarray(yaw_world_rad))
