"""Several batched kinematic worlds stepped side by side as one vector environment (a crowd mix).

Each group is a ``KinematicWorld`` of one scenario kind and crowd size with its own slots; every
group pads its observations to one common ``max_humans`` so that the mix returns one batched
``NavState`` (rows of group 0 first, then group 1, ...). Used by the teacher's training to collect
over a mix of scenarios and crowd sizes without changing the world itself.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from twin.contracts import NavState

_NAV_FIELDS = ("goal_dist", "v_pref", "robot_radius", "robot_vel", "goal_heading",
               "human_pos", "human_vel", "human_radius", "human_mask")


@dataclass(frozen=True, kw_only=True)
class CrowdCell:
    """One group of a mix: scenario kind, humans per scene and slots (parallel environments)."""

    kind: str
    num_humans: int
    num_envs: int = 1

    def __post_init__(self) -> None:
        if self.kind not in ("circle", "square"):
            raise ValueError(f"CrowdCell.kind must be circle or square, got {self.kind!r}")
        if self.num_humans < 0:
            raise ValueError(f"CrowdCell.num_humans must be >= 0, got {self.num_humans}")
        if self.num_envs < 1:
            raise ValueError(f"CrowdCell.num_envs must be >= 1, got {self.num_envs}")

    @property
    def name(self) -> str:
        return f"{self.kind}{self.num_humans}"


def parse_cells(spec: str, *, default_envs: int = 1) -> tuple[CrowdCell, ...]:
    """Cells of a comma-separated ``kind:humans[:envs]`` spec, e.g. ``circle:5:4,square:30:2``."""
    cells = []
    for item in spec.split(","):
        item = item.strip()
        if not item:
            continue
        parts = item.split(":")
        if len(parts) not in (2, 3):
            raise ValueError(f"crowd cell {item!r} must read kind:humans or kind:humans:envs")
        try:
            humans = int(parts[1])
            envs = int(parts[2]) if len(parts) == 3 else default_envs
        except ValueError:
            raise ValueError(f"crowd cell {item!r}: humans and envs must be integers") from None
        cells.append(CrowdCell(kind=parts[0], num_humans=humans, num_envs=envs))
    if not cells:
        raise ValueError(f"crowd spec {spec!r} names no cell")
    return tuple(cells)


def concat_states(states: list[NavState]) -> NavState:
    """Row-wise concatenation of NavStates with the same number of human slots."""
    return NavState(**{k: np.concatenate([getattr(s, k) for s in states], axis=0) for k in _NAV_FIELDS})


class WorldMix:
    """``KinematicWorld`` groups (one per cell) behind the world's reset/step interface, auto-resetting.

    reset(seed) resets group g with seed ``seed + g`` (each group draws its own episodes);
    step(actions (B, 2)) returns (obs, reward, terminated, truncated, info) with info's
    ``final_obs`` concatenated and ``episodes`` the records of all groups.
    """

    def __init__(self, cells: tuple[CrowdCell, ...], *, visibility: str, max_humans: int | None = None) -> None:
        from twin.crowd.kinematic import KinematicWorld, WorldConfig
        from twin.crowd.scenarios import ScenarioConfig

        most = max(c.num_humans for c in cells)
        self.max_humans = most if max_humans is None else int(max_humans)
        if self.max_humans < most:
            raise ValueError(f"max_humans={self.max_humans} is below the mix's largest crowd ({most})")
        self.cells = cells
        self.worlds = [
            KinematicWorld(WorldConfig(scenario=ScenarioConfig(kind=c.kind, num_humans=c.num_humans),
                                       visibility=visibility, num_envs=c.num_envs, autoreset=True,
                                       max_humans=self.max_humans))
            for c in cells
        ]
        bounds = np.cumsum([0] + [c.num_envs for c in cells])
        self._slices = [slice(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:], strict=True)]
        self.num_envs = int(bounds[-1])

    def reset(self, seed: int) -> NavState:
        return concat_states([w.reset(seed=int(seed) + g) for g, w in enumerate(self.worlds)])

    def step(self, actions: np.ndarray):
        actions = np.asarray(actions)
        if actions.shape != (self.num_envs, 2):
            raise ValueError(f"actions must have shape ({self.num_envs}, 2), got {actions.shape}")
        outs = [w.step(actions[sl]) for w, sl in zip(self.worlds, self._slices, strict=True)]
        obs = concat_states([o[0] for o in outs])
        reward, terminated, truncated = (np.concatenate([o[i] for o in outs]) for i in (1, 2, 3))
        info = {"final_obs": concat_states([o[4]["final_obs"] for o in outs]),
                "episodes": [rec for o in outs for rec in o[4]["episodes"]]}
        return obs, reward, terminated, truncated, info
