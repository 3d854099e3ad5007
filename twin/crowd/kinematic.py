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

Episodes: episode ``k`` of a world reset with ``seed`` draws its scenario and visibility from
``np.random.default_rng([seed, k])`` only, so its result does not depend on the batch size or on
which slot runs it. With ``autoreset=True`` a finished slot starts the next unused episode id at
once and the observation row returned is that episode's first; the finished episode's last
observation is in ``info["final_obs"]``. With ``autoreset=False`` a finished slot is frozen
(``info["active"]`` False, reward 0, flags False) until the next ``reset``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Literal

import numpy as np

from twin.contracts import NavState
from twin.crowd.humans import HumanModel, human_velocities
from twin.crowd.scenarios import ScenarioConfig, sample_scenario


@dataclass(frozen=True, kw_only=True)
class WorldConfig:
    """Configuration of the kinematic world (CrowdNav defaults)."""

    scenario: ScenarioConfig = field(default_factory=ScenarioConfig)
    #: Whether humans see (and avoid) the robot; "mixed": each episode visible with probability 0.5.
    visibility: Literal["visible", "invisible", "mixed"] = "visible"
    num_envs: int = 1
    autoreset: bool = True
    time_step_s: float = 0.25
    time_limit_s: float = 25.0
    #: CrowdNav times out at global_time >= time_limit - 1 (24 s); set 0 for a plain 25 s limit.
    timeout_margin_s: float = 1.0
    v_pref_mps: float = 1.0
    discomfort_dist_m: float = 0.2
    collision_reward: float = -0.25
    success_reward: float = 1.0
    #: Discomfort reward is (d - discomfort_dist) * factor, i.e. -0.1 + d/2 with the defaults (eq. 1).
    discomfort_factor: float = 0.5
    gamma: float = 0.9
    humans: HumanModel = field(default_factory=HumanModel)
    #: Padded number of human slots in NavState (default: the scenario's number of humans).
    max_humans: int | None = None

    def __post_init__(self) -> None:
        if self.visibility not in ("visible", "invisible", "mixed"):
            raise ValueError(f"WorldConfig.visibility must be visible/invisible/mixed, got {self.visibility!r}")
        if int(self.num_envs) != self.num_envs or self.num_envs < 1:
            raise ValueError(f"WorldConfig.num_envs must be a positive integer, got {self.num_envs}")
        for name in ("time_step_s", "time_limit_s", "v_pref_mps"):
            if not getattr(self, name) > 0:
                raise ValueError(f"WorldConfig.{name} must be positive, got {getattr(self, name)}")
        if not 0 < self.gamma <= 1:
            raise ValueError(f"WorldConfig.gamma must be in (0, 1], got {self.gamma}")
        if self.max_humans is not None and self.max_humans < self.scenario.num_humans:
            raise ValueError(
                f"WorldConfig.max_humans={self.max_humans} is below scenario.num_humans={self.scenario.num_humans}"
            )

    @property
    def step_discount(self) -> float:
        """Per-step discount gamma^(dt * v_pref), CrowdNav's convention."""
        return self.gamma ** (self.time_step_s * self.v_pref_mps)

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True, kw_only=True)
class EpisodeRecord:
    """Metrics of one finished episode."""

    episode_id: int
    seed: int
    scenario: str
    num_humans: int
    robot_visible: bool
    success: bool
    collision: bool
    timeout: bool
    steps: int
    #: Time at the end of the episode, s.
    duration_s: float
    #: Time to reach the goal, s (NaN unless success).
    time_to_goal_s: float
    #: sum_t gamma^(t dt v_pref) r_t, CrowdNav's reported return.
    discounted_return: float
    #: Share of steps whose closest robot-human distance was below discomfort_dist (no collision).
    discomfort_frequency: float
    #: Smallest robot-human surface distance over the episode, m (negative at a collision).
    min_distance_m: float
    path_length_m: float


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
        for slot, eid in enumerate(ids):
            self._start_episode(slot, int(eid))
        return self.observe()

    def _start_episode(self, slot: int, episode_id: int) -> None:
        rng = np.random.default_rng([self._seed, episode_id])
        sc = sample_scenario(self.config.scenario, rng)
        vis = self.config.visibility
        self.robot_visible[slot] = vis == "visible" or (vis == "mixed" and rng.random() < 0.5)
        self.robot_pos[slot], self.robot_goal[slot] = sc.robot_start, sc.robot_goal
        self.robot_vel[slot] = 0.0
        self.human_pos[slot], self.human_goal[slot] = sc.human_start, sc.human_goal
        self.human_vel[slot] = 0.0
        self.human_radius[slot] = sc.human_radius
        self.time_s[slot] = 0.0
        self.steps[slot] = 0
        self.episode_id[slot] = episode_id
        self.active[slot] = True
        self._ret[slot] = 0.0
        self._disc_steps[slot] = 0
        self._min_dist[slot] = np.inf
        self._path[slot] = 0.0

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
        dt = cfg.time_step_s

        new_human_vel = self.human_vel
        if self._n:
            new_human_vel = human_velocities(
                cfg.humans, self.robot_pos, self.robot_vel, self.human_pos, self.human_vel, self.human_goal,
                self.robot_visible, self.human_radius, self.robot_radius,
            )
            # Closest approach during the step: humans at their previous velocities, robot at `act`.
            rel = self.human_pos - self.robot_pos[:, None, :]
            disp = (self.human_vel - act[:, None, :]) * dt
            seg_sq = np.sum(disp * disp, axis=-1)
            t = np.clip(-np.sum(rel * disp, axis=-1) / np.maximum(seg_sq, 1e-300), 0.0, 1.0)
            closest = rel + t[..., None] * disp
            dist = np.sqrt(np.sum(closest * closest, axis=-1)) - self.human_radius - self.robot_radius
            dmin = dist.min(axis=1)
        else:
            dmin = np.full(b, np.inf)
        end_pos = self.robot_pos + act * dt
        reached = np.linalg.norm(end_pos - self.robot_goal, axis=1) < self.robot_radius

        timeout = self.time_s >= cfg.time_limit_s - cfg.timeout_margin_s - 1e-9
        collision = ~timeout & (dmin < 0.0)
        success = ~timeout & ~collision & reached
        discomfort = ~timeout & ~collision & ~success & (dmin < cfg.discomfort_dist_m)
        reward = np.zeros(b)
        reward[collision] = cfg.collision_reward
        reward[success] = cfg.success_reward
        reward[discomfort] = (dmin[discomfort] - cfg.discomfort_dist_m) * cfg.discomfort_factor
        reward[~active] = 0.0
        terminated = (collision | success) & active
        truncated = timeout & active

        # Per-episode accumulators, then motion (CrowdNav moves everyone even on the final step).
        self._ret += np.where(active, cfg.step_discount ** self.steps * reward, 0.0)
        self._disc_steps += (discomfort & active)
        self._min_dist = np.where(active, np.minimum(self._min_dist, dmin), self._min_dist)
        self._path += np.where(active, np.linalg.norm(act, axis=1) * dt, 0.0)
        a2 = active[:, None]
        self.robot_pos = np.where(a2, end_pos, self.robot_pos)
        self.robot_vel = np.where(a2, act, self.robot_vel)
        if self._n:
            a3 = active[:, None, None]
            self.human_pos = np.where(a3, self.human_pos + new_human_vel * dt, self.human_pos)
            self.human_vel = np.where(a3, new_human_vel, self.human_vel)
        self.time_s = np.where(active, self.time_s + dt, self.time_s)
        self.steps += active

        done = terminated | truncated
        episodes = [self._record(i, bool(success[i]), bool(collision[i]), bool(timeout[i]))
                    for i in np.nonzero(done)[0]]
        final_obs = self.observe()
        if np.any(done):
            if cfg.autoreset:
                for i in np.nonzero(done)[0]:
                    self._start_episode(int(i), self._next_episode)
                    self._next_episode += 1
                obs = self.observe()
            else:
                self.active[done] = False
                obs = final_obs
        else:
            obs = final_obs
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
        b, n, h = self.config.num_envs, self._n, self._h
        to_goal = self.robot_goal - self.robot_pos
        heading = np.arctan2(to_goal[:, 1], to_goal[:, 0])
        c, s = np.cos(heading), np.sin(heading)

        def rot(v):  # world -> goal frame, v (..., 2) with leading axis B
            shape = (b,) + (1,) * (v.ndim - 2)
            cc, ss = c.reshape(shape), s.reshape(shape)
            return np.stack([cc * v[..., 0] + ss * v[..., 1], -ss * v[..., 0] + cc * v[..., 1]], axis=-1)

        human_pos = np.zeros((b, h, 2), np.float32)
        human_vel = np.zeros((b, h, 2), np.float32)
        human_radius = np.zeros((b, h), np.float32)
        mask = np.zeros((b, h), bool)
        if n:
            human_pos[:, :n] = rot(self.human_pos - self.robot_pos[:, None, :])
            human_vel[:, :n] = rot(self.human_vel)
            human_radius[:, :n] = self.human_radius
            mask[:, :n] = True
        return NavState(
            goal_dist=np.linalg.norm(to_goal, axis=1).astype(np.float32),
            v_pref=np.full(b, self.config.v_pref_mps, np.float32),
            robot_radius=np.full(b, self.robot_radius, np.float32),
            robot_vel=rot(self.robot_vel).astype(np.float32),
            goal_heading=heading,
            human_pos=human_pos, human_vel=human_vel, human_radius=human_radius, human_mask=mask,
        )

    def ground_truth(self) -> WorldState:
        """Copies of the world-frame state of every slot (for metrics, plots and distillation)."""
        return WorldState(
            robot_pos=self.robot_pos.copy(), robot_vel=self.robot_vel.copy(), robot_goal=self.robot_goal.copy(),
            human_pos=self.human_pos.copy(), human_vel=self.human_vel.copy(), human_goal=self.human_goal.copy(),
            robot_visible=self.robot_visible.copy(), time_s=self.time_s.copy(),
        )
