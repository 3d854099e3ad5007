"""The batched kinematic training world: CrowdNav's crowd_sim, B episodes stepped together.

Holonomic disc robot (action = world-frame velocity, its norm clipped to v_pref), ORCA humans,
dt = 0.25 s. Each step, in CrowdNav's order:

1. humans choose their new velocities by ORCA from the current state (robot included as a
   neighbour only where it is visible to them);
2. collision: closest robot-human approach during the step, the humans moving at their
   *previous* velocities and the robot at the action (CrowdNav's point-to-segment test);
3. outcome, first match wins: timeout (time before the step >= time_limit - timeout_margin,
   CrowdNav's 24 s), collision (-0.25), goal reached (distance after the step < robot radius,
   +1), discomfort (closest distance d < 0.2 m: -0.1 + d/2, paper eq. 1), else 0;
4. everyone moves (also on the final step, as CrowdNav does).

Episodes: episode ``k`` of a world reset with ``seed`` draws its scenario and visibility from its
own random streams (``twin.crowd.scenarios.episode_key(seed, k, stream)``) only, so its result does
not depend on the batch size or on which slot runs it, and ``episode_scenario(config, seed, k)``
gives the MuJoCo twin the very same scene. With ``autoreset=True`` a finished slot starts the next unused episode id at
once and the observation row returned is that episode's first; the finished episode's last
observation is in ``info["final_obs"]``. With ``autoreset=False`` a finished slot is frozen
(``info["active"]`` False, reward 0, flags False) until the next ``reset``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Literal

import numpy as np
from numba import njit

from twin.contracts import NavState
from twin.crowd.humans import HumanModel
from twin.crowd.orca import orca_scene, scratch
from twin.crowd.scenarios import (
    STREAM_SCENARIO,
    STREAM_VISIBILITY,
    ScenarioConfig,
    place_crowd,
    placement_error,
    stream_key,
    uniform,
)
from twin.episode import COLLISION, SUCCESS, TIMEOUT, EpisodeRecord, EpisodeRules
from twin.navstate import build_navstate
from twin.validation import require_choice, require_int

__all__ = ["EpisodeRecord", "KinematicWorld", "WorldConfig", "WorldState"]

# Outcome codes of the step kernel (twin.episode's; 0: the episode goes on).
_TIMEOUT, _COLLISION, _SUCCESS = TIMEOUT, COLLISION, SUCCESS


@dataclass(frozen=True, kw_only=True)
class WorldConfig:
    """Configuration of the kinematic world (CrowdNav defaults)."""

    scenario: ScenarioConfig = field(default_factory=ScenarioConfig)
    #: Whether humans see (and avoid) the robot; "mixed": each episode visible with probability 0.5.
    visibility: Literal["visible", "invisible", "mixed"] = "visible"
    num_envs: int = 1
    autoreset: bool = True
    #: Timing, reward (eq. 1), outcome order and discount: the shared episode rules.
    rules: EpisodeRules = field(default_factory=EpisodeRules)
    humans: HumanModel = field(default_factory=HumanModel)
    #: Padded number of human slots in NavState (default: the scenario's number of humans).
    max_humans: int | None = None

    def __post_init__(self) -> None:
        require_choice(self, "visibility", ("visible", "invisible", "mixed"))
        require_int(self, "num_envs", minimum=1)
        if not isinstance(self.rules, EpisodeRules):
            raise ValueError(f"WorldConfig.rules must be an EpisodeRules, got {type(self.rules).__name__}")
        if self.max_humans is not None and self.max_humans < self.scenario.num_humans:
            raise ValueError(
                f"WorldConfig.max_humans={self.max_humans} is below scenario.num_humans={self.scenario.num_humans}"
            )

    @property
    def time_step_s(self) -> float:
        """The world's step, s (``rules.time_step_s``, CrowdNav's 0.25 s)."""
        return self.rules.time_step_s

    @property
    def v_pref_mps(self) -> float:
        """The robot's preferred (= maximum) speed, m/s (``rules.v_pref_mps``)."""
        return self.rules.v_pref_mps

    @property
    def step_discount(self) -> float:
        """Per-step discount gamma^(dt * v_pref), CrowdNav's convention."""
        return self.rules.step_discount

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True, kw_only=True)
class WorldState:
    """Ground truth of every slot, world frame, SI units (copies)."""

    robot_pos: np.ndarray  # (B, 2)
    robot_vel: np.ndarray  # (B, 2)
    robot_goal: np.ndarray  # (B, 2)
    human_pos: np.ndarray  # (B, N, 2)
    human_vel: np.ndarray  # (B, N, 2)
    human_goal: np.ndarray  # (B, N, 2)
    robot_visible: np.ndarray  # (B,) bool
    time_s: np.ndarray  # (B,)


class KinematicWorld:
    """B CrowdNav episodes stepped together (see the module docstring)."""

    def __init__(self, config: WorldConfig):
        self.config = config
        b, n = config.num_envs, config.scenario.num_humans
        self._n = n
        self._h = config.max_humans if config.max_humans is not None else n
        z2 = lambda *s: np.zeros(s)  # noqa: E731
        self.robot_pos, self.robot_vel, self.robot_goal = z2(b, 2), z2(b, 2), z2(b, 2)
        self.human_pos, self.human_vel, self.human_goal = z2(b, n, 2), z2(b, n, 2), z2(b, n, 2)
        self.human_radius = np.full((b, n), config.scenario.human_radius_m)
        self.robot_radius = config.scenario.robot_radius_m
        self.robot_visible = np.ones(b, dtype=bool)
        self.time_s = z2(b)
        self.steps = np.zeros(b, dtype=np.int64)
        self.episode_id = np.zeros(b, dtype=np.int64)
        self.active = np.zeros(b, dtype=bool)
        self._ret, self._disc_steps, self._min_dist, self._path = z2(b), np.zeros(b, np.int64), z2(b), z2(b)
        self._seed: int | None = None
        self._next_episode = 0

    # ----------------------------------------------------------------------------------- reset
    def reset(self, seed: int, episode_ids: Sequence[int] | None = None) -> NavState:
        """Start episodes `episode_ids` (default 0..B-1) of `seed` in the B slots; returns NavState."""
        if seed is None or int(seed) != seed:
            raise ValueError(f"reset needs an integer seed, got {seed!r}")
        b = self.config.num_envs
        ids = np.arange(b) if episode_ids is None else np.asarray(episode_ids, dtype=np.int64)
        if ids.shape != (b,):
            raise ValueError(f"episode_ids must have {b} entries (one per slot), got shape {ids.shape}")
        self._seed = int(seed)
        self._next_episode = int(ids.max()) + 1
        self._start_episodes(np.arange(b), ids)
        return self.observe()

    def _start_episodes(self, slots: np.ndarray, episode_ids: np.ndarray) -> None:
        """Begin episodes `episode_ids` in `slots`: scenario, visibility and cleared accumulators."""
        sc = self.config.scenario
        vis_mode = {"visible": 0, "invisible": 1, "mixed": 2}[self.config.visibility]
        failed = _reset_kernel(
            slots.astype(np.int64), episode_ids.astype(np.int64), np.uint64(self._seed % 2**64), vis_mode,
            sc.kind == "circle", sc.circle_radius_m, sc.square_width_m, sc.circle_jitter_m, sc.robot_radius_m,
            sc.human_radius_m, sc.spawn_clearance_m, sc.max_tries, sc.max_restarts,
            self.robot_pos, self.robot_vel, self.robot_goal, self.human_pos, self.human_vel, self.human_goal,
            self.human_radius, self.robot_visible, self.time_s, self.steps, self._ret, self._disc_steps,
            self._min_dist, self._path,
        )
        if failed >= 0:
            raise placement_error(sc)
        self.episode_id[slots] = episode_ids
        self.active[slots] = True

    # ------------------------------------------------------------------------------------ step
    def step(self, actions: np.ndarray):
        """Advance every active slot by one step with world-frame velocity `actions` (B, 2), m/s.

        Returns (obs: NavState, reward (B,), terminated (B,), truncated (B,), info) where info has
        "final_obs" (NavState before any auto-reset), "episodes" (EpisodeRecord list of episodes
        that ended this step) and "active" (slots that were stepped).
        """
        if self._seed is None:
            raise RuntimeError("call reset(seed=...) before step()")
        cfg = self.config
        b = cfg.num_envs
        act = np.asarray(actions, dtype=np.float64)
        if act.shape != (b, 2):
            raise ValueError(f"actions must have shape ({b}, 2), got {act.shape}")
        if not np.all(np.isfinite(act)):
            raise ValueError("actions contain NaN or infinite values")
        speed = np.linalg.norm(act, axis=1, keepdims=True)
        act = np.where(speed > cfg.v_pref_mps, act * (cfg.v_pref_mps / np.maximum(speed, 1e-12)), act)
        active = self.active.copy()
        hm = cfg.humans
        reward = np.zeros(b)
        outcome = np.zeros(b, np.int8)
        discomfort = np.zeros(b, np.bool_)
        _step_kernel(
            self.robot_pos, self.robot_vel, self.robot_goal, self.human_pos, self.human_vel, self.human_goal,
            self.human_radius, float(self.robot_radius), self.robot_visible, active, self.time_s, self.steps, act,
            self._ret, self._disc_steps, self._min_dist, self._path,
            cfg.time_step_s, cfg.rules.timeout_at_s, cfg.rules.discomfort_dist_m,
            cfg.rules.collision_reward, cfg.rules.success_reward, cfg.rules.discomfort_factor, cfg.step_discount,
            hm.time_step_s, hm.neighbor_dist_m, hm.max_neighbors, hm.time_horizon_s, hm.radius_padding_m,
            hm.max_speed_mps, hm.slowdown_dist_m, reward, outcome, discomfort,
        )
        success = outcome == _SUCCESS
        collision = outcome == _COLLISION
        timeout = outcome == _TIMEOUT
        terminated = collision | success
        truncated = timeout
        done = terminated | truncated
        episodes = [self._record(i, bool(success[i]), bool(collision[i]), bool(timeout[i]))
                    for i in np.nonzero(done)[0]]
        if np.any(done) and cfg.autoreset:
            done_idx = np.nonzero(done)[0]
            last = self._observe(done_idx)  # the finished episodes' final observations
            new_ids = self._next_episode + np.arange(done_idx.size)
            self._next_episode += done_idx.size
            self._start_episodes(done_idx, new_ids)
            obs = self.observe()
            final_obs = NavState(**{k: _with_rows(getattr(obs, k), done_idx, getattr(last, k)) for k in _NAV_FIELDS})
        else:
            self.active[done] = False
            obs = final_obs = self.observe()
        info = {"final_obs": final_obs, "episodes": episodes, "active": active}
        return obs, reward, terminated, truncated, info

    def _record(self, i: int, success: bool, collision: bool, timeout: bool) -> EpisodeRecord:
        steps = int(self.steps[i])
        return EpisodeRecord(
            episode_id=int(self.episode_id[i]), seed=int(self._seed), scenario=self.config.scenario.kind,
            num_humans=self._n, robot_visible=bool(self.robot_visible[i]),
            success=success, collision=collision, timeout=timeout, steps=steps,
            duration_s=float(self.time_s[i]),
            time_to_goal_s=float(self.time_s[i]) if success else float("nan"),
            discounted_return=float(self._ret[i]),
            discomfort_frequency=float(self._disc_steps[i]) / max(steps, 1),
            min_distance_m=float(self._min_dist[i]), path_length_m=float(self._path[i]),
        )

    # ----------------------------------------------------------------------------- observation
    @property
    def all_done(self) -> bool:
        """True when no slot is active (only reachable with autoreset=False)."""
        return not bool(np.any(self.active))

    def observe(self) -> NavState:
        """NavState of every slot from ground truth (robot-centric, goal-aligned, padded)."""
        return self._observe(slice(None))

    def _observe(self, rows) -> NavState:
        return build_navstate(
            self.robot_pos[rows], self.robot_vel[rows], self.robot_goal[rows], self.human_pos[rows],
            self.human_vel[rows], self.human_radius[rows], v_pref=self.config.v_pref_mps,
            robot_radius=self.robot_radius, max_humans=self._h,
        )

    def ground_truth(self) -> WorldState:
        """Copies of the world-frame state of every slot (for metrics, plots and distillation)."""
        return WorldState(
            robot_pos=self.robot_pos.copy(), robot_vel=self.robot_vel.copy(), robot_goal=self.robot_goal.copy(),
            human_pos=self.human_pos.copy(), human_vel=self.human_vel.copy(), human_goal=self.human_goal.copy(),
            robot_visible=self.robot_visible.copy(), time_s=self.time_s.copy(),
        )


_NAV_FIELDS = ("goal_dist", "v_pref", "robot_radius", "robot_vel", "goal_heading",
               "human_pos", "human_vel", "human_radius", "human_mask")


def _with_rows(full: np.ndarray, rows: np.ndarray, values: np.ndarray) -> np.ndarray:
    out = full.copy()
    out[rows] = values
    return out


@njit(cache=True)
def _step_kernel(robot_pos, robot_vel, robot_goal, human_pos, human_vel, human_goal, human_radius, robot_radius,
                 visible, active, time_s, steps, act, ret, disc_steps, min_dist, path,
                 dt, timeout_at_s, discomfort_dist, collision_reward, success_reward, discomfort_factor,
                 step_discount, orca_time_step, neighbor_dist, max_neighbors, time_horizon, radius_padding,
                 human_max_speed, slowdown_dist, reward, outcome, discomfort):
    """One CrowdNav step of every active slot, in place (see the module docstring for the order)."""
    n_scenes, n = human_pos.shape[0], human_pos.shape[1]
    a_pos = np.empty((n + 1, 2))
    a_vel = np.empty((n + 1, 2))
    a_pref = np.zeros((n + 1, 2))
    a_rad = np.empty(n + 1)
    a_speed = np.full(n + 1, human_max_speed)
    a_seen = np.ones(n + 1, np.bool_)
    new_vel = np.zeros((n + 1, 2))
    infeasible = np.zeros(n + 1, np.bool_)
    nb_idx, nb_d2, pt, dr, ppt, pdr, res = scratch(max_neighbors)
    for b in range(n_scenes):
        if not active[b]:
            continue
        ax, ay = act[b, 0], act[b, 1]
        # 1. Humans' ORCA from the current state; the robot is agent 0, seen only when visible.
        a_pos[0, 0], a_pos[0, 1] = robot_pos[b, 0], robot_pos[b, 1]
        a_vel[0, 0], a_vel[0, 1] = robot_vel[b, 0], robot_vel[b, 1]
        a_rad[0] = robot_radius + radius_padding
        a_seen[0] = visible[b]
        for i in range(n):
            a_pos[i + 1, 0], a_pos[i + 1, 1] = human_pos[b, i, 0], human_pos[b, i, 1]
            a_vel[i + 1, 0], a_vel[i + 1, 1] = human_vel[b, i, 0], human_vel[b, i, 1]
            a_rad[i + 1] = human_radius[b, i] + radius_padding
            gx = human_goal[b, i, 0] - human_pos[b, i, 0]
            gy = human_goal[b, i, 1] - human_pos[b, i, 1]
            d = math.sqrt(gx * gx + gy * gy)
            if d > slowdown_dist:
                gx, gy = gx / d, gy / d
            a_pref[i + 1, 0], a_pref[i + 1, 1] = gx, gy
        if n > 0:
            orca_scene(a_pos, a_vel, a_pref, a_rad, a_speed, a_seen, orca_time_step, neighbor_dist,
                        max_neighbors, time_horizon, 1, new_vel, infeasible, nb_idx, nb_d2, pt, dr, ppt, pdr, res)
        # 2. Closest approach during the step: humans at their previous velocities, robot at the action.
        dmin = np.inf
        for i in range(n):
            px = human_pos[b, i, 0] - robot_pos[b, 0]
            py = human_pos[b, i, 1] - robot_pos[b, 1]
            sx = (human_vel[b, i, 0] - ax) * dt
            sy = (human_vel[b, i, 1] - ay) * dt
            seg = sx * sx + sy * sy
            t = 0.0 if seg == 0.0 else min(1.0, max(0.0, -(px * sx + py * sy) / seg))
            cx, cy = px + t * sx, py + t * sy
            dist = math.sqrt(cx * cx + cy * cy) - human_radius[b, i] - robot_radius
            dmin = min(dmin, dist)
        ex, ey = robot_pos[b, 0] + ax * dt, robot_pos[b, 1] + ay * dt
        gdx, gdy = ex - robot_goal[b, 0], ey - robot_goal[b, 1]
        reached = math.sqrt(gdx * gdx + gdy * gdy) < robot_radius
        # 3. Outcome, first match wins.
        r = 0.0
        if time_s[b] >= timeout_at_s:
            outcome[b] = _TIMEOUT
        elif dmin < 0.0:
            outcome[b] = _COLLISION
            r = collision_reward
        elif reached:
            outcome[b] = _SUCCESS
            r = success_reward
        elif dmin < discomfort_dist:
            discomfort[b] = True
            r = (dmin - discomfort_dist) * discomfort_factor
        reward[b] = r
        ret[b] += step_discount ** steps[b] * r
        disc_steps[b] += 1 if discomfort[b] else 0
        min_dist[b] = min(min_dist[b], dmin)
        path[b] += math.sqrt(ax * ax + ay * ay) * dt
        # 4. Everyone moves.
        robot_pos[b, 0], robot_pos[b, 1] = ex, ey
        robot_vel[b, 0], robot_vel[b, 1] = ax, ay
        for i in range(n):
            human_pos[b, i, 0] += new_vel[i + 1, 0] * dt
            human_pos[b, i, 1] += new_vel[i + 1, 1] * dt
            human_vel[b, i, 0], human_vel[b, i, 1] = new_vel[i + 1, 0], new_vel[i + 1, 1]
        time_s[b] += dt
        steps[b] += 1


@njit(cache=True)
def _reset_kernel(slots, episode_ids, seed, vis_mode, is_circle, circle_r, square_w, jitter, robot_r, human_r,
                  clear, max_tries, max_restarts, robot_pos, robot_vel, robot_goal, human_pos, human_vel,
                  human_goal, human_radius, robot_visible, time_s, steps, ret, disc_steps, min_dist, path):
    """Place and reset the episodes of `slots`; returns the first slot that could not be placed, or -1."""
    n = human_pos.shape[1]
    starts = np.empty((n + 1, 2))
    goals = np.empty((n + 1, 2))
    state = np.empty(1, np.uint64)
    for k in range(slots.shape[0]):
        s, eid = slots[k], np.uint64(episode_ids[k])
        key = stream_key(seed, eid, np.uint64(STREAM_SCENARIO))
        if not place_crowd(key, is_circle, n, circle_r, square_w, jitter, robot_r, human_r, clear, max_tries,
                           max_restarts, starts, goals):
            return s
        state[0] = stream_key(seed, eid, np.uint64(STREAM_VISIBILITY))
        robot_visible[s] = vis_mode == 0 or (vis_mode == 2 and uniform(state) < 0.5)
        robot_pos[s, 0], robot_pos[s, 1] = starts[0, 0], starts[0, 1]
        robot_goal[s, 0], robot_goal[s, 1] = goals[0, 0], goals[0, 1]
        robot_vel[s, 0], robot_vel[s, 1] = 0.0, 0.0
        for i in range(n):
            human_pos[s, i, 0], human_pos[s, i, 1] = starts[i + 1, 0], starts[i + 1, 1]
            human_goal[s, i, 0], human_goal[s, i, 1] = goals[i + 1, 0], goals[i + 1, 1]
            human_vel[s, i, 0], human_vel[s, i, 1] = 0.0, 0.0
            human_radius[s, i] = human_r
        time_s[s] = 0.0
        steps[s] = 0
        ret[s] = 0.0
        disc_steps[s] = 0
        min_dist[s] = np.inf
        path[s] = 0.0
    return -1
