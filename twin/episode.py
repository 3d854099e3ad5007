"""CrowdNav's episode rules in one place: outcome order, the paper's reward (eq. 1), the metrics.

A plain numpy reference that every world uses or is pinned to: the kinematic world's compiled
step kernel reproduces it exactly (``tests/spine/test_episode.py``), and the MuJoCo twin's loop
scores its episodes with it. Each step, first match wins:

1. timeout: the time before the step is >= ``time_limit_s - timeout_margin_s`` (CrowdNav's 24 s);
2. collision: the closest robot-human surface distance *during* the step is < 0 (humans moving at
   their previous velocities, the robot at its action: CrowdNav's point-to-segment test), reward
   ``collision_reward`` (-0.25);
3. goal: the robot's distance to its goal after the step is < its radius, reward +1;
4. discomfort: that closest distance d is < ``discomfort_dist_m`` (0.2 m), reward
   (d - 0.2) * 0.5 = -0.1 + d/2;

else the reward is 0. The return is sum_t gamma^(t dt v_pref) r_t, as CrowdNav reports it.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from twin import constants as C
from twin.validation import require_in_range, require_non_negative, require_positive

#: Outcome codes of a step (0: the episode goes on).
ONGOING, TIMEOUT, COLLISION, SUCCESS = 0, 1, 2, 3


@dataclass(frozen=True, kw_only=True)
class EpisodeRules:
    """Timing, reward and discount of an episode (CrowdNav and paper eq. 1 defaults)."""

    time_step_s: float = C.CROWD_STEP_S
    time_limit_s: float = C.TIME_LIMIT_S
    #: CrowdNav times out at global_time >= time_limit - 1 (24 s); 0 gives a plain limit.
    timeout_margin_s: float = C.TIMEOUT_MARGIN_S
    v_pref_mps: float = C.ROBOT_V_PREF_MPS
    discomfort_dist_m: float = C.DISCOMFORT_DIST_M
    collision_reward: float = C.COLLISION_REWARD
    success_reward: float = C.SUCCESS_REWARD
    discomfort_factor: float = C.DISCOMFORT_FACTOR
    gamma: float = C.GAMMA

    def __post_init__(self) -> None:
        require_positive(self, "time_step_s", "time_limit_s", "v_pref_mps")
        require_non_negative(self, "timeout_margin_s", "discomfort_dist_m", "discomfort_factor")
        require_in_range(self, "gamma", 0.0, 1.0, low_open=True)

    @property
    def step_discount(self) -> float:
        """Per-step discount gamma^(dt * v_pref), CrowdNav's convention."""
        return C.step_discount(self.time_step_s, self.v_pref_mps, self.gamma)

    @property
    def timeout_at_s(self) -> float:
        """A step that starts at or after this time times out (1e-9 below, against float drift)."""
        return self.time_limit_s - self.timeout_margin_s - 1e-9


def closest_approach(
    robot_pos: np.ndarray, robot_vel: np.ndarray, human_pos: np.ndarray, human_vel: np.ndarray,
    human_radius: np.ndarray, robot_radius, dt: float, human_mask: np.ndarray | None = None,
) -> np.ndarray:
    """Smallest robot-human surface distance during a step of `dt` s, m (B,); +inf without humans.

    Positions at the start of the step (B, 2) and (B, N, 2), both moving at constant velocities
    (B, 2) and (B, N, 2) (world frame, m and m/s); radii (B, N) and scalar or (B,).
    """
    p = human_pos - robot_pos[:, None, :]
    sv = (human_vel - robot_vel[:, None, :]) * dt
    seg = np.sum(sv * sv, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.where(seg == 0.0, 0.0, np.clip(-np.sum(p * sv, axis=-1) / np.where(seg == 0.0, 1.0, seg), 0.0, 1.0))
    closest = p + t[..., None] * sv
    d = np.sqrt(np.sum(closest * closest, axis=-1)) - human_radius - np.asarray(robot_radius, float).reshape(-1, 1)
    if human_mask is not None:
        d = np.where(human_mask, d, np.inf)
    return d.min(axis=1) if d.shape[1] else np.full(d.shape[0], np.inf)


def step_outcome(
    rules: EpisodeRules, time_s: np.ndarray, dmin_m: np.ndarray, goal_dist_after_m: np.ndarray, robot_radius,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(outcome (B,) int8, reward (B,), discomfort (B,) bool) of one step, in CrowdNav's order.

    `time_s` is the time before the step, `dmin_m` the closest approach during it
    (:func:`closest_approach`), `goal_dist_after_m` the robot-goal distance after it.
    """
    time_s, dmin_m = np.asarray(time_s, float), np.asarray(dmin_m, float)
    reached = np.asarray(goal_dist_after_m, float) < np.asarray(robot_radius, float)
    timeout = time_s >= rules.timeout_at_s
    collision = ~timeout & (dmin_m < 0.0)
    success = ~timeout & ~collision & reached
    discomfort = ~timeout & ~collision & ~success & (dmin_m < rules.discomfort_dist_m)
    outcome = np.select([timeout, collision, success], [TIMEOUT, COLLISION, SUCCESS], ONGOING).astype(np.int8)
    reward = np.where(collision, rules.collision_reward, 0.0)
    reward = np.where(success, rules.success_reward, reward)
    reward = np.where(discomfort, (dmin_m - rules.discomfort_dist_m) * rules.discomfort_factor, reward)
    return outcome, reward, discomfort


@dataclass(frozen=True, kw_only=True)
class EpisodeRecord:
    """Metrics of one finished episode (both worlds; the twin adds its own in its records)."""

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

    def to_dict(self) -> dict:
        return asdict(self)


class EpisodeAccumulator:
    """Per-slot running metrics of B episodes: feed every step, read a record when one ends."""

    def __init__(self, rules: EpisodeRules, batch: int):
        self.rules = rules
        self.steps = np.zeros(batch, np.int64)
        self.time_s = np.zeros(batch)
        self.ret = np.zeros(batch)
        self.discomfort_steps = np.zeros(batch, np.int64)
        self.min_dist = np.full(batch, np.inf)
        self.path = np.zeros(batch)

    def reset(self, slots) -> None:
        for arr, v in ((self.steps, 0), (self.time_s, 0.0), (self.ret, 0.0), (self.discomfort_steps, 0),
                       (self.min_dist, np.inf), (self.path, 0.0)):
            arr[slots] = v

    def add(self, slots, reward: np.ndarray, discomfort: np.ndarray, dmin_m: np.ndarray,
            step_length_m: np.ndarray, step_s: float | None = None) -> None:
        """Account one step of the episodes in `slots` (values aligned with `slots`)."""
        self.ret[slots] += self.rules.step_discount ** self.steps[slots] * reward
        self.discomfort_steps[slots] += np.asarray(discomfort, np.int64)
        self.min_dist[slots] = np.minimum(self.min_dist[slots], dmin_m)
        self.path[slots] += step_length_m
        self.time_s[slots] += self.rules.time_step_s if step_s is None else step_s
        self.steps[slots] += 1

    def record(self, slot: int, *, outcome: int, episode_id: int, seed: int, scenario: str, num_humans: int,
               robot_visible: bool) -> EpisodeRecord:
        steps = int(self.steps[slot])
        success = outcome == SUCCESS
        return EpisodeRecord(
            episode_id=int(episode_id), seed=int(seed), scenario=scenario, num_humans=int(num_humans),
            robot_visible=bool(robot_visible), success=success, collision=outcome == COLLISION,
            timeout=outcome == TIMEOUT, steps=steps, duration_s=float(self.time_s[slot]),
            time_to_goal_s=float(self.time_s[slot]) if success else float("nan"),
            discounted_return=float(self.ret[slot]),
            discomfort_frequency=float(self.discomfort_steps[slot]) / max(steps, 1),
            min_distance_m=float(self.min_dist[slot]), path_length_m=float(self.path[slot]),
        )
