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


@dataclass(frozen=True, kw_only=True)
class ScenarioConfig:
    """One family of start/goal configurations."""

    kind: Literal["circle", "square"] = "circle"
    num_humans: int = 5
    #: Circle crossing radius (CrowdNav: 4 m); also sets the robot's start (0, -r) and goal (0, r).
    circle_radius_m: float = 4.0
    #: Square crossing side (the paper: 20 m; CrowdNav's default config: 10 m).
    square_width_m: float = 20.0
    human_radius_m: float = 0.3
    robot_radius_m: float = 0.3
    #: Extra clearance between spawned agents (CrowdNav's discomfort_dist).
    spawn_clearance_m: float = 0.2
    #: Start-position jitter amplitude of circle crossing, m (U(-j/2, j/2) per coordinate).
    circle_jitter_m: float = 1.0
    #: Draws per human before the placement counts as jammed.
    max_tries: int = 2000
    #: Whole-crowd redraws after a jam before giving up with a clear error.
    max_restarts: int = 20

    def __post_init__(self) -> None:
        if self.kind not in ("circle", "square"):
            raise ValueError(f"ScenarioConfig.kind must be 'circle' or 'square', got {self.kind!r}")
        if int(self.num_humans) != self.num_humans or self.num_humans < 0:
            raise ValueError(f"ScenarioConfig.num_humans must be a non-negative integer, got {self.num_humans}")
        for name in ("circle_radius_m", "square_width_m", "human_radius_m", "robot_radius_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"ScenarioConfig.{name} must be positive, got {getattr(self, name)}")
        if self.spawn_clearance_m < 0 or self.circle_jitter_m < 0:
            raise ValueError("ScenarioConfig.spawn_clearance_m and circle_jitter_m must be non-negative")
        if self.max_tries < 1 or self.max_restarts < 0:
            raise ValueError(f"ScenarioConfig.max_tries must be >= 1 and max_restarts >= 0, "
                             f"got {self.max_tries} and {self.max_restarts}")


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
    """Draw one episode's starts and goals with CrowdNav's rules (see the module docstring).

    Where sequential placement jams (no room left for the next human), the crowd is drawn again
    from scratch, up to ``config.max_restarts`` times, then ``CrowdPlacementError`` is raised.
    """
    for _ in range(config.max_restarts + 1):
        scenario = _try_place(config, rng)
        if scenario is not None:
            return scenario
    kind_advice = (
        f"use fewer humans or a larger circle (circle_radius_m={config.circle_radius_m}; CrowdNav's 4 m "
        f"circle jams near 20-24 humans), or lower spawn_clearance_m={config.spawn_clearance_m}"
        if config.kind == "circle"
        else f"use fewer humans or a larger square (square_width_m={config.square_width_m})"
    )
    raise CrowdPlacementError(
        f"could not place {config.num_humans} humans in {config.kind} crossing: "
        f"{config.max_restarts + 1} attempts of {config.max_tries} draws per human all jammed; {kind_advice}"
    )


_CHUNK = 64  # candidates drawn and checked at once


def _try_place(config: ScenarioConfig, rng: np.random.Generator) -> Scenario | None:
    r = config.circle_radius_m
    n = config.num_humans
    # Rows 0..k of these arrays are the agents placed so far: the robot first, then the humans.
    starts = np.empty((n + 1, 2))
    goals = np.empty((n + 1, 2))
    radii = np.empty(n + 1)
    starts[0], goals[0], radii[0] = (0.0, -r), (0.0, r), config.robot_radius_m
    min_clear = config.human_radius_m + config.spawn_clearance_m
    for i in range(1, n + 1):
        limit = radii[:i] + min_clear
        if config.kind == "circle":
            start = _first_valid(
                rng, config.max_tries, lambda k: _circle_candidates(config, rng, k),
                lambda c: _clear(c, starts[:i], limit) & _clear(c, goals[:i], limit),
            )
            goal = None if start is None else -start
        else:
            sign = -1.0 if rng.random() > 0.5 else 1.0
            w = config.square_width_m
            start = _first_valid(
                rng, config.max_tries,
                lambda k: np.stack([rng.random(k) * w * 0.5 * sign, (rng.random(k) - 0.5) * w], axis=1),
                lambda c: _clear(c, starts[:i], limit),
            )
            goal = None if start is None else _first_valid(
                rng, config.max_tries,
                lambda k: np.stack([rng.random(k) * w * 0.5 * -sign, (rng.random(k) - 0.5) * w], axis=1),
                lambda c: _clear(c, goals[:i], limit),
            )
        if start is None or goal is None:
            return None
        starts[i], goals[i], radii[i] = start, goal, config.human_radius_m
    return Scenario(
        robot_start=starts[0].copy(), robot_goal=goals[0].copy(), robot_radius=config.robot_radius_m,
        human_start=starts[1:].copy(), human_goal=goals[1:].copy(), human_radius=radii[1:].copy(),
    )


def _circle_candidates(config: ScenarioConfig, rng: np.random.Generator, k: int) -> np.ndarray:
    angle = rng.random(k) * 2.0 * np.pi
    noise = (rng.random((k, 2)) - 0.5) * config.circle_jitter_m
    r = config.circle_radius_m
    return np.stack([r * np.cos(angle), r * np.sin(angle)], axis=1) + noise


def _clear(candidates: np.ndarray, placed: np.ndarray, limit: np.ndarray) -> np.ndarray:
    """(K,) True where a candidate keeps at least `limit` from every placed point."""
    dist = np.linalg.norm(candidates[:, None, :] - placed[None, :, :], axis=-1)
    return np.all(dist >= limit[None, :], axis=1)


def _first_valid(rng, max_tries, draw, valid) -> np.ndarray | None:
    """The first of up to `max_tries` candidates (drawn in chunks) that passes `valid`."""
    tried = 0
    while tried < max_tries:
        k = min(_CHUNK, max_tries - tried)
        cand = draw(k)
        ok = np.nonzero(valid(cand))[0]
        if ok.size:
            return cand[ok[0]]
        tried += k
    return None
