"""Optimal Reciprocal Collision Avoidance (ORCA), batched over independent scenes.

A float64 re-implementation of the agent-agent part of RVO2 (van den Berg et al., RVO2 2.0):
``compute_velocities`` returns the velocity RVO2's ``doStep`` would assign every agent, without
integrating positions. Neighbours are the ``max_neighbors`` nearest agents closer than
``neighbor_dist`` (strictly), inserted in distance order exactly as RVO2's ``insertAgentNeighbor``;
the ORCA half-planes are built in that order and solved by RVO2's incremental 2D linear programs
(``linearProgram1/2/3``), so even infeasible, dense crowds resolve the same way.

The kernels are compiled with numba (``cache=True``: the first call in a fresh environment pays a
few seconds of compilation; later processes load the cache). No MuJoCo import here.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

#: RVO2's RVO_EPSILON (a float there).
RVO_EPSILON = 1e-5


@njit(cache=True, inline="always")
def _det(ax, ay, bx, by):
    return ax * by - ay * bx


@njit(cache=True)
def _lp1(pt, dr, line_no, radius, optx, opty, direction_opt, res):
    """RVO2 linearProgram1: optimise on line `line_no` subject to lines before it and the speed disc."""
    dot = pt[line_no, 0] * dr[line_no, 0] + pt[line_no, 1] * dr[line_no, 1]
    disc = dot * dot + radius * radius - (pt[line_no, 0] ** 2 + pt[line_no, 1] ** 2)
    if disc < 0.0:
        return False  # the speed disc fully invalidates this line
    sq = math.sqrt(disc)
    t_left = -dot - sq
    t_right = -dot + sq
    for i in range(line_no):
        denom = _det(dr[line_no, 0], dr[line_no, 1], dr[i, 0], dr[i, 1])
        numer = _det(dr[i, 0], dr[i, 1], pt[line_no, 0] - pt[i, 0], pt[line_no, 1] - pt[i, 1])
        if abs(denom) <= RVO_EPSILON:
            if numer < 0.0:
                return False  # parallel and pointing away: infeasible
            continue
        t = numer / denom
        if denom >= 0.0:
            t_right = min(t_right, t)
        else:
            t_left = max(t_left, t)
        if t_left > t_right:
            return False
    if direction_opt:
        t = t_right if optx * dr[line_no, 0] + opty * dr[line_no, 1] > 0.0 else t_left
    else:
        t = dr[line_no, 0] * (optx - pt[line_no, 0]) + dr[line_no, 1] * (opty - pt[line_no, 1])
        if t < t_left:
            t = t_left
        elif t > t_right:
            t = t_right
    res[0] = pt[line_no, 0] + t * dr[line_no, 0]
    res[1] = pt[line_no, 1] + t * dr[line_no, 1]
    return True


@njit(cache=True)
def _lp2(pt, dr, n, radius, optx, opty, direction_opt, res):
    """RVO2 linearProgram2: returns the index of the first line that fails, or n on success."""
    if direction_opt:
        res[0] = optx * radius
        res[1] = opty * radius
    elif optx * optx + opty * opty > radius * radius:
        norm = math.sqrt(optx * optx + opty * opty)
        res[0] = optx / norm * radius
        res[1] = opty / norm * radius
    else:
        res[0] = optx
        res[1] = opty
    for i in range(n):
        if _det(dr[i, 0], dr[i, 1], pt[i, 0] - res[0], pt[i, 1] - res[1]) > 0.0:
            tx = res[0]
            ty = res[1]
            if not _lp1(pt, dr, i, radius, optx, opty, direction_opt, res):
                res[0] = tx
                res[1] = ty
                return i
    return n


@njit(cache=True)
def _lp3(pt, dr, n, begin, radius, res, ppt, pdr):
    """RVO2 linearProgram3 (no obstacle lines): minimise the largest penetration when infeasible."""
    distance = 0.0
    for i in range(begin, n):
        if _det(dr[i, 0], dr[i, 1], pt[i, 0] - res[0], pt[i, 1] - res[1]) > distance:
            m = 0
            for j in range(i):
                determinant = _det(dr[i, 0], dr[i, 1], dr[j, 0], dr[j, 1])
                if abs(determinant) <= RVO_EPSILON:
                    if dr[i, 0] * dr[j, 0] + dr[i, 1] * dr[j, 1] > 0.0:
                        continue  # same direction
                    ppt[m, 0] = 0.5 * (pt[i, 0] + pt[j, 0])
                    ppt[m, 1] = 0.5 * (pt[i, 1] + pt[j, 1])
                else:
                    s = _det(dr[j, 0], dr[j, 1], pt[i, 0] - pt[j, 0], pt[i, 1] - pt[j, 1]) / determinant
                    ppt[m, 0] = pt[i, 0] + s * dr[i, 0]
                    ppt[m, 1] = pt[i, 1] + s * dr[i, 1]
                dx = dr[j, 0] - dr[i, 0]
                dy = dr[j, 1] - dr[i, 1]
                norm = math.sqrt(dx * dx + dy * dy)
                pdr[m, 0] = dx / norm
                pdr[m, 1] = dy / norm
                m += 1
            tx = res[0]
            ty = res[1]
            # In principle cannot fail (the result is feasible by construction); on float error keep it.
            if _lp2(ppt, pdr, m, radius, -dr[i, 1], dr[i, 0], True, res) < m:
                res[0] = tx
                res[1] = ty
            distance = _det(dr[i, 0], dr[i, 1], pt[i, 0] - res[0], pt[i, 1] - res[1])


@njit(cache=True)
def orca_scene(pos, vel, pref, radii, max_speed, seen, time_step, neighbor_dist, max_neighbors,
                time_horizon, first, out, infeasible, nb_idx, nb_d2, pt, dr, ppt, pdr, res):
    """ORCA for the agents first..N-1 of one scene (N, 2); scratch buffers hold max_neighbors rows.

    `seen[j]` False hides agent j from every other agent.
    """
    n_agents = pos.shape[0]
    inv_th = 1.0 / time_horizon
    inv_ts = 1.0 / time_step
    for i in range(first, n_agents):
        px, py = pos[i, 0], pos[i, 1]
        # Neighbour search: RVO2's insertAgentNeighbor, a sorted list that keeps the nearest k.
        cnt = 0
        if max_neighbors > 0:
            range_sq = neighbor_dist * neighbor_dist
            for j in range(n_agents):
                if j == i or not seen[j]:
                    continue
                dx = px - pos[j, 0]
                dy = py - pos[j, 1]
                d2 = dx * dx + dy * dy
                if d2 < range_sq:
                    if cnt < max_neighbors:
                        cnt += 1
                    k = cnt - 1
                    while k != 0 and d2 < nb_d2[k - 1]:
                        nb_d2[k] = nb_d2[k - 1]
                        nb_idx[k] = nb_idx[k - 1]
                        k -= 1
                    nb_d2[k] = d2
                    nb_idx[k] = j
                    if cnt == max_neighbors:
                        range_sq = nb_d2[cnt - 1]
        vx, vy = vel[i, 0], vel[i, 1]
        for n in range(cnt):
            j = nb_idx[n]
            rpx = pos[j, 0] - px
            rpy = pos[j, 1] - py
            rvx = vx - vel[j, 0]
            rvy = vy - vel[j, 1]
            dist_sq = rpx * rpx + rpy * rpy
            cr = radii[i] + radii[j]
            cr_sq = cr * cr
            if dist_sq > cr_sq:
                # No collision: velocity obstacle truncated at the time horizon.
                wx = rvx - inv_th * rpx
                wy = rvy - inv_th * rpy
                w_len_sq = wx * wx + wy * wy
                dot1 = wx * rpx + wy * rpy
                if dot1 < 0.0 and dot1 * dot1 > cr_sq * w_len_sq:
                    # Project on the cut-off circle.
                    w_len = math.sqrt(w_len_sq)
                    ux, uy = wx / w_len, wy / w_len
                    dr[n, 0] = uy
                    dr[n, 1] = -ux
                    s = cr * inv_th - w_len
                    u_x, u_y = s * ux, s * uy
                else:
                    # Project on the legs.
                    leg = math.sqrt(dist_sq - cr_sq)
                    if _det(rpx, rpy, wx, wy) > 0.0:
                        dr[n, 0] = (rpx * leg - rpy * cr) / dist_sq
                        dr[n, 1] = (rpx * cr + rpy * leg) / dist_sq
                    else:
                        dr[n, 0] = -(rpx * leg + rpy * cr) / dist_sq
                        dr[n, 1] = -(-rpx * cr + rpy * leg) / dist_sq
                    dot2 = rvx * dr[n, 0] + rvy * dr[n, 1]
                    u_x = dot2 * dr[n, 0] - rvx
                    u_y = dot2 * dr[n, 1] - rvy
            else:
                # Collision: project on the cut-off circle of time step.
                wx = rvx - inv_ts * rpx
                wy = rvy - inv_ts * rpy
                w_len = math.sqrt(wx * wx + wy * wy)
                if w_len > 0.0:
                    ux, uy = wx / w_len, wy / w_len
                else:  # exactly coincident agents with equal velocity: RVO2 yields NaN here
                    ux, uy = 1.0, 0.0
                dr[n, 0] = uy
                dr[n, 1] = -ux
                s = cr * inv_ts - w_len
                u_x, u_y = s * ux, s * uy
            pt[n, 0] = vx + 0.5 * u_x
            pt[n, 1] = vy + 0.5 * u_y
        ms = max_speed[i]
        fail = _lp2(pt, dr, cnt, ms, pref[i, 0], pref[i, 1], False, res)
        infeasible[i] = fail < cnt
        if fail < cnt:
            _lp3(pt, dr, cnt, fail, ms, res, ppt, pdr)
        out[i, 0] = res[0]
        out[i, 1] = res[1]


@njit(cache=True)
def scratch(max_neighbors):
    """Scratch buffers for `orca_scene`: nb_idx, nb_d2, pt, dr, ppt, pdr, res."""
    k = max(max_neighbors, 1)
    return (np.empty(k, np.int64), np.empty(k, np.float64), np.empty((k, 2), np.float64),
            np.empty((k, 2), np.float64), np.empty((k, 2), np.float64), np.empty((k, 2), np.float64),
            np.empty(2, np.float64))


@njit(cache=True)
def _orca_batch(pos, vel, pref, radii, max_speed, seen, time_step, neighbor_dist, max_neighbors,
                time_horizon, out, infeasible):
    """ORCA for B scenes of N agents."""
    nb_idx, nb_d2, pt, dr, ppt, pdr, res = scratch(max_neighbors)
    for b in range(pos.shape[0]):
        orca_scene(pos[b], vel[b], pref[b], radii[b], max_speed[b], seen[b], time_step, neighbor_dist,
                    max_neighbors, time_horizon, 0, out[b], infeasible[b], nb_idx, nb_d2, pt, dr, ppt, pdr, res)


def _as_array(name: str, value, shape_tail: tuple[int, ...]) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    k = len(shape_tail)
    if arr.ndim not in (1 + k, 2 + k) or arr.shape[arr.ndim - k:] != shape_tail:
        tail = "".join(f", {d}" for d in shape_tail)
        raise ValueError(f"{name} must have shape (N{tail}) or (B, N{tail}), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or infinite values")
    return arr


def compute_velocities(
    positions,
    velocities,
    preferred_velocities,
    radii,
    max_speeds,
    *,
    time_step: float,
    neighbor_dist: float,
    max_neighbors: int,
    time_horizon: float,
    visible_to_others=None,
    return_infeasible: bool = False,
):
    """New ORCA velocities, as RVO2's doStep would assign them (positions are not integrated).

    Args:
        positions, velocities, preferred_velocities: (N, 2) or (B, N, 2), m and m/s, world frame.
        radii, max_speeds: (N,) or (B, N), m and m/s.
        time_step: s, used only when two agents already overlap (RVO2's collision branch).
        neighbor_dist: m; agents at or beyond it are ignored.
        max_neighbors: the nearest this many agents are considered.
        time_horizon: s, ORCA's horizon against other agents.
        visible_to_others: optional bool (N,) or (B, N); False hides that agent from all others
            (an "invisible" robot). Its own velocity is still computed.
        return_infeasible: also return a bool array (N,) / (B, N), True where the ORCA half-planes
            left no feasible velocity and RVO2's linearProgram3 chose the least-penetrating one.
            Those programs are ill-conditioned: RVO2's float32 arithmetic can land far from the
            exact answer there (see tests/crowd/test_orca.py).

    Returns:
        float64 array of the shape of `velocities`: the new velocity of every agent, m/s
        (and the infeasibility mask when `return_infeasible`).
    """
    pos = _as_array("positions", positions, (2,))
    batched = pos.ndim == 3
    vel = _as_array("velocities", velocities, (2,))
    pref = _as_array("preferred_velocities", preferred_velocities, (2,))
    rad = _as_array("radii", radii, ())
    spd = _as_array("max_speeds", max_speeds, ())
    for name, arr in (("velocities", vel), ("preferred_velocities", pref)):
        if arr.shape != pos.shape:
            raise ValueError(f"{name} has shape {arr.shape}, positions has {pos.shape}")
    for name, arr in (("radii", rad), ("max_speeds", spd)):
        if arr.shape != pos.shape[:-1]:
            raise ValueError(f"{name} has shape {arr.shape}, expected {pos.shape[:-1]} to match positions")
        if np.any(arr < 0):
            raise ValueError(f"{name} must be non-negative")
    if not (np.isfinite(time_step) and time_step > 0):
        raise ValueError(f"time_step must be positive, got {time_step}")
    if not (np.isfinite(time_horizon) and time_horizon > 0):
        raise ValueError(f"time_horizon must be positive, got {time_horizon}")
    if not (neighbor_dist >= 0):
        raise ValueError(f"neighbor_dist must be non-negative, got {neighbor_dist}")
    if int(max_neighbors) != max_neighbors or max_neighbors < 0:
        raise ValueError(f"max_neighbors must be a non-negative integer, got {max_neighbors}")
    if visible_to_others is None:
        seen = np.ones(pos.shape[:-1], dtype=np.bool_)
    else:
        seen = np.asarray(visible_to_others, dtype=np.bool_)
        if seen.shape != pos.shape[:-1]:
            raise ValueError(f"visible_to_others has shape {seen.shape}, expected {pos.shape[:-1]}")
    if not batched:
        pos, vel, pref, rad, spd, seen = (a[None] for a in (pos, vel, pref, rad, spd, seen))
    out = np.empty_like(vel)
    infeasible = np.zeros(pos.shape[:-1], dtype=np.bool_)
    _orca_batch(
        np.ascontiguousarray(pos), np.ascontiguousarray(vel), np.ascontiguousarray(pref),
        np.ascontiguousarray(rad), np.ascontiguousarray(spd), np.ascontiguousarray(seen),
        float(time_step), float(neighbor_dist), int(max_neighbors), float(time_horizon), out, infeasible,
    )
    if not batched:
        out, infeasible = out[0], infeasible[0]
    return (out, infeasible) if return_infeasible else out
