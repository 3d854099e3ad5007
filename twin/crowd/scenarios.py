"""Scenario generation: CrowdNav's circle crossing and square crossing, seeded and bounded.

Rules follow CrowdNav (vita-epfl/CrowdNav, ``generate_circle_crossing_human`` and
``generate_square_crossing_human``):

* The robot starts at (0, -circle_radius) with its goal at (0, +circle_radius).
* Circle crossing: a human starts on the circle at a uniform angle, each coordinate jittered by
  U(-0.5, 0.5) m (CrowdNav scales the jitter by the human's v_pref = 1), and walks to the antipode
  of its jittered start. A start is rejected when it is closer than r + r' + discomfort_dist to the
  start *or* goal of any agent placed before it, the robot included.
* Square crossing: a human starts on a random half of a square of side ``square_width_m`` and goes
  to a random point of the other half; starts are checked against earlier starts, goals against
  earlier goals.

CrowdNav rejects forever (and hangs once the circle is jammed); here each human gets ``max_tries``
draws, a jammed crowd is redrawn from scratch up to ``max_restarts`` times, and then a
``CrowdPlacementError`` (a ``ValueError``) says what to change (fewer humans, a larger circle).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numba import njit

from twin import constants as C
from twin.validation import require_choice, require_int, require_non_negative, require_positive


@dataclass(frozen=True, kw_only=True)
class ScenarioConfig:
    """One family of start/goal configurations."""

    kind: Literal["circle", "square"] = "circle"
    num_humans: int = 5
    #: Circle crossing radius (CrowdNav: 4 m); also sets the robot's start (0, -r) and goal (0, r).
    circle_radius_m: float = 4.0
    #: Square crossing side (the paper: 20 m; CrowdNav's default config: 10 m).
    square_width_m: float = 20.0
    human_radius_m: float = C.HUMAN_RADIUS_M
    robot_radius_m: float = C.ROBOT_RADIUS_M
    #: Extra clearance between spawned agents (CrowdNav's discomfort_dist).
    spawn_clearance_m: float = C.DISCOMFORT_DIST_M
    #: Start-position jitter amplitude of circle crossing, m (U(-j/2, j/2) per coordinate).
    circle_jitter_m: float = 1.0
    #: Draws per human before the placement counts as jammed.
    max_tries: int = 2000
    #: Whole-crowd redraws after a jam before giving up with a clear error.
    max_restarts: int = 20

    def __post_init__(self) -> None:
        require_choice(self, "kind", ("circle", "square"))
        require_int(self, "num_humans", minimum=0)
        require_positive(self, "circle_radius_m", "square_width_m", "human_radius_m", "robot_radius_m")
        require_non_negative(self, "spawn_clearance_m", "circle_jitter_m")
        require_int(self, "max_tries", minimum=1)
        require_int(self, "max_restarts", minimum=0)


@dataclass(frozen=True, kw_only=True)
class Scenario:
    """Start and goal positions of one episode, world frame, metres."""

    robot_start: np.ndarray  # (2,)
    robot_goal: np.ndarray  # (2,)
    robot_radius: float
    human_start: np.ndarray  # (N, 2)
    human_goal: np.ndarray  # (N, 2)
    human_radius: np.ndarray  # (N,)


class CrowdPlacementError(ValueError):
    """The requested crowd could not be placed within the allowed number of draws."""


def sample_scenario(config: ScenarioConfig, rng: np.random.Generator) -> Scenario:
    """Draw one episode's starts and goals with CrowdNav's rules, keyed by one draw from `rng`."""
    return _scenario_from_key(config, int(rng.integers(0, 2**63)))


def episode_scenario(config: ScenarioConfig, seed: int, episode_id: int) -> Scenario:
    """The scenario of episode `episode_id` of `seed`: the same scene in every world that asks."""
    return _scenario_from_key(config, episode_key(seed, episode_id, STREAM_SCENARIO))


#: Purposes of the per-episode random streams (see `episode_key`).
STREAM_SCENARIO, STREAM_VISIBILITY = 0, 1


def episode_key(seed: int, episode_id: int, stream: int) -> int:
    """64-bit key of the random stream `stream` of episode `episode_id` of `seed` (SplitMix64 hashing)."""
    return int(stream_key(np.uint64(seed % 2**64), np.uint64(episode_id % 2**64), np.uint64(stream)))


def _scenario_from_key(config: ScenarioConfig, key: int) -> Scenario:
    n = config.num_humans
    starts = np.empty((n + 1, 2))
    goals = np.empty((n + 1, 2))
    ok = place_crowd(np.uint64(key), config.kind == "circle", n, config.circle_radius_m, config.square_width_m,
                     config.circle_jitter_m, config.robot_radius_m, config.human_radius_m, config.spawn_clearance_m,
                     config.max_tries, config.max_restarts, starts, goals)
    if not ok:
        raise placement_error(config)
    return Scenario(
        robot_start=starts[0].copy(), robot_goal=goals[0].copy(), robot_radius=config.robot_radius_m,
        human_start=starts[1:].copy(), human_goal=goals[1:].copy(), human_radius=np.full(n, config.human_radius_m),
    )


def placement_error(config: ScenarioConfig) -> CrowdPlacementError:
    advice = (
        f"use fewer humans or a larger circle (circle_radius_m={config.circle_radius_m}; CrowdNav's 4 m "
        f"circle jams near 20-24 humans), or lower spawn_clearance_m={config.spawn_clearance_m}"
        if config.kind == "circle"
        else f"use fewer humans or a larger square (square_width_m={config.square_width_m})"
    )
    return CrowdPlacementError(
        f"could not place {config.num_humans} humans in {config.kind} crossing: "
        f"{config.max_restarts + 1} attempts of {config.max_tries} draws per human all jammed; {advice}"
    )


# ---------------------------------------------------------------------------------------------
# Compiled core. Randomness: a SplitMix64 stream per episode (state in a 1-element uint64 array),
# so a batch of episodes can be placed in one compiled call and each episode's draws depend only
# on its key, never on the slot or batch it runs in.

GOLDEN64 = np.uint64(0x9E3779B97F4A7C15)


@njit(cache=True)
def mix64(z):
    """SplitMix64's finaliser: the bit mixer of every per-episode stream (scenes, visibility, policy noise)."""
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


@njit(cache=True)
def stream_key(seed, episode_id, stream):
    return mix64(mix64(mix64(seed + GOLDEN64) ^ (episode_id + GOLDEN64)) ^ (stream + GOLDEN64))


@njit(cache=True)
def uniform(state):
    """Next U[0, 1) double of the SplitMix64 stream in `state` (uint64 array of one element)."""
    state[0] += GOLDEN64
    return float(mix64(state[0]) >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@njit(cache=True)
def _clear_of(x, y, pts, count, robot_r, human_r, clear):
    """True when (x, y) keeps r_j + human_r + clear from each of the first `count` points."""
    for j in range(count):
        limit = (robot_r if j == 0 else human_r) + human_r + clear
        dx = x - pts[j, 0]
        dy = y - pts[j, 1]
        if dx * dx + dy * dy < limit * limit:
            return False
    return True


@njit(cache=True)
def place_crowd(key, is_circle, n, r, w, jitter, robot_r, human_r, clear, max_tries, max_restarts, starts, goals):
    """Fill starts/goals (n+1, 2), row 0 the robot, from the stream `key`; False when every attempt jams."""
    state = np.empty(1, np.uint64)
    state[0] = key
    for _ in range(max_restarts + 1):
        if _place_once(state, is_circle, n, r, w, jitter, robot_r, human_r, clear, max_tries, starts, goals):
            return True
    return False


@njit(cache=True)
def _place_once(state, is_circle, n, r, w, jitter, robot_r, human_r, clear, max_tries, starts, goals):
    """Sequential CrowdNav placement, draw for draw in CrowdNav's order; False when it jams."""
    starts[0, 0], starts[0, 1] = 0.0, -r
    goals[0, 0], goals[0, 1] = 0.0, r
    for i in range(1, n + 1):
        if is_circle:
            found = False
            for _ in range(max_tries):
                angle = uniform(state) * 2.0 * np.pi
                px = r * np.cos(angle) + (uniform(state) - 0.5) * jitter
                py = r * np.sin(angle) + (uniform(state) - 0.5) * jitter
                if _clear_of(px, py, starts, i, robot_r, human_r, clear) and _clear_of(
                        px, py, goals, i, robot_r, human_r, clear):
                    found = True
                    break
            if not found:
                return False
            starts[i, 0], starts[i, 1] = px, py
            goals[i, 0], goals[i, 1] = -px, -py
        else:
            sign = -1.0 if uniform(state) > 0.5 else 1.0
            # Start on one half of the square, goal on the other, each clear of earlier ones.
            if not (_draw_on_half(state, sign, w, starts, i, robot_r, human_r, clear, max_tries)
                    and _draw_on_half(state, -sign, w, goals, i, robot_r, human_r, clear, max_tries)):
                return False
    return True


@njit(cache=True)
def _draw_on_half(state, side, w, pts, i, robot_r, human_r, clear, max_tries):
    """Draw pts[i] on the `side` (+1/-1) half of the square, clear of pts[:i]; False when none fits."""
    for _ in range(max_tries):
        x = uniform(state) * w * 0.5 * side
        y = (uniform(state) - 0.5) * w
        if _clear_of(x, y, pts, i, robot_r, human_r, clear):
            pts[i, 0], pts[i, 1] = x, y
            return True
    return False
