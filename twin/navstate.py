"""The one public builder of ``NavState`` from world-frame state.

Both worlds call it (the kinematic world from its ground truth, the MuJoCo twin from its ground
truth or from odometry + perception), and it is the documented way for another simulator or a
robot's own software to feed a policy::

    from twin.navstate import build_navstate
    state = build_navstate(
        robot_pos_world=[0.0, -4.0], robot_vel_world=[0.0, 0.0], goal_world=[0.0, 4.0],
        human_pos_world=[[1.0, 0.0], [-2.0, 1.0]], human_vel_world=[[0.0, -1.0], [0.5, 0.0]],
        human_radius=[0.3, 0.3], v_pref=1.0, robot_radius=0.3, max_humans=10,
    )
    velocity_world = policy.act(state, generator=np.random.default_rng(0))[0]  # m/s, world frame

Shapes: batched inputs have a leading scene axis B (robot arrays (B, 2), human arrays (B, N, 2) and
(B, N)); unbatched inputs (robot (2,), humans (N, 2) and (N,)) give a batch of one. Humans are
padded to ``max_humans`` slots (default N); a slot whose mask is False, and every padded slot,
holds zeros. The rotation into the goal frame is ``twin.geometry.goal_from_world``.
"""

from __future__ import annotations

import numpy as np

from twin.contracts import NavState
from twin.geometry import goal_from_world


def build_navstate(
    robot_pos_world,
    robot_vel_world,
    goal_world,
    human_pos_world,
    human_vel_world,
    human_radius,
    human_mask=None,
    *,
    v_pref,
    robot_radius,
    max_humans: int | None = None,
) -> NavState:
    """NavState of B scenes (see the module docstring); units m, m/s; world frame in, goal frame out."""
    unbatched = np.ndim(robot_pos_world) == 1
    b = 1 if unbatched else int(np.shape(robot_pos_world)[0])

    def batched(x, tail: tuple[int, ...], name: str, dtype=np.float64) -> np.ndarray:
        arr = np.asarray(x, dtype=dtype)
        if unbatched:
            arr = arr[None]
        if arr.ndim != 1 + len(tail) or arr.shape[0] != b or any(
                t >= 0 and s != t for s, t in zip(arr.shape[1:], tail, strict=True)):
            want = ("" if unbatched else f"({b}, ") + ", ".join("N" if t < 0 else str(t) for t in tail)
            raise ValueError(f"build_navstate: {name} has shape {np.shape(x)}, expected ({want})")
        return arr

    robot_pos = batched(robot_pos_world, (2,), "robot_pos_world")
    robot_vel = batched(robot_vel_world, (2,), "robot_vel_world")
    goal = batched(goal_world, (2,), "goal_world")
    human_pos = batched(human_pos_world, (-1, 2), "human_pos_world")
    n = human_pos.shape[1]
    human_vel = batched(human_vel_world, (n, 2), "human_vel_world")
    radius = batched(human_radius, (n,), "human_radius")
    mask = np.ones((b, n), bool) if human_mask is None else batched(human_mask, (n,), "human_mask", dtype=bool)
    h = n if max_humans is None else int(max_humans)
    if h < n:
        raise ValueError(f"build_navstate: {n} human slots exceed max_humans={h}")
    v_pref_b = np.broadcast_to(np.asarray(v_pref, np.float64), (b,)).copy()
    radius_b = np.broadcast_to(np.asarray(robot_radius, np.float64), (b,)).copy()
    arrays = (robot_pos, robot_vel, goal, human_pos, human_vel, radius, v_pref_b, radius_b)
    if not all(np.all(np.isfinite(a)) for a in arrays):
        raise ValueError("build_navstate: inputs contain NaN or infinite values")

    to_goal = goal - robot_pos
    heading = np.arctan2(to_goal[:, 1], to_goal[:, 0])
    out_pos = np.zeros((b, h, 2), np.float32)
    out_vel = np.zeros((b, h, 2), np.float32)
    out_radius = np.zeros((b, h), np.float32)
    out_mask = np.zeros((b, h), bool)
    if n:
        out_pos[:, :n] = goal_from_world(human_pos - robot_pos[:, None, :], heading[:, None])
        out_vel[:, :n] = goal_from_world(human_vel, heading[:, None])
        out_radius[:, :n] = radius
        out_mask[:, :n] = mask
        out_pos[:, :n][~mask] = 0.0
        out_vel[:, :n][~mask] = 0.0
        out_radius[:, :n][~mask] = 0.0
    return NavState(
        goal_dist=np.linalg.norm(to_goal, axis=1).astype(np.float32),
        v_pref=v_pref_b.astype(np.float32),
        robot_radius=radius_b.astype(np.float32),
        robot_vel=goal_from_world(robot_vel, heading).astype(np.float32),
        goal_heading=heading,
        human_pos=out_pos, human_vel=out_vel, human_radius=out_radius, human_mask=out_mask,
    )
