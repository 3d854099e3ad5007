"""Capsule pedestrians: their MJCF (slide joints driven by velocity actuators) and the ORCA crowd driver.

A pedestrian is a vertical capsule (radius 0.3 m, 1.7 m tall) on two world-aligned slide joints
whose velocity actuators track the ORCA velocity of the current crowd step. Using joints rather
than mocap bodies gives the pedestrians real velocities and masses, so a collision with the rover
is a physical event with a contact force. They never rotate and never touch the floor.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from twin.crowd.humans import HumanModel, human_velocities
from twin.validation import require_positive
from twin.world.layers import BIT_CHASSIS, BIT_PEDESTRIAN, BIT_WALL, GROUP_PEDESTRIAN


@dataclass(frozen=True, kw_only=True)
class PedestrianConfig:
    """Body and actuation of every pedestrian."""

    radius_m: float = 0.3
    height_m: float = 1.7
    mass_kg: float = 70.0
    #: Velocity servo gain (N per m/s); mass / kv = 35 ms is the velocity time constant.
    kv_n_s_per_m: float = 2000.0
    #: The most a pedestrian pushes (N), e.g. into the rover.
    force_limit_n: float = 700.0
    #: Off by default, as in the kinematic training world, where ORCA alone keeps humans apart
    #: (and saves broadphase work); the rover and walls always collide with pedestrians.
    collide_with_each_other: bool = False
    rgba: tuple[float, float, float, float] = (0.85, 0.55, 0.2, 1.0)

    def __post_init__(self) -> None:
        require_positive(self, "radius_m", "height_m", "mass_kg", "kv_n_s_per_m", "force_limit_n")
        if self.height_m <= 2.0 * self.radius_m:
            raise ValueError(
                f"PedestrianConfig.height_m ({self.height_m}) must exceed twice radius_m ({self.radius_m})"
            )
        if self.rgba[3] <= 0.0:
            # mj_multiRay skips geoms with alpha 0: the LiDAR would not see the pedestrians.
            raise ValueError(f"PedestrianConfig.rgba alpha must be > 0, got {self.rgba[3]!r}")


def pedestrian_name(index: int) -> str:
    return f"pedestrian_{index:02d}"


def add_pedestrians(arena, num: int, config: PedestrianConfig) -> None:
    """Add `num` pedestrians (bodies, slide joints, geoms, velocity actuators) to an mjcf root."""
    half = config.height_m / 2.0
    conaffinity = BIT_CHASSIS | BIT_WALL | (BIT_PEDESTRIAN if config.collide_with_each_other else 0)
    for i in range(num):
        name = pedestrian_name(i)
        body = arena.worldbody.add("body", name=name, pos=[0.0, 0.0, half])
        body.add("inertial", pos=[0, 0, 0], mass=config.mass_kg, diaginertia=[1.0, 1.0, 1.0])
        for axis_name, axis in (("x", [1, 0, 0]), ("y", [0, 1, 0])):
            body.add("joint", name=f"{name}_{axis_name}", type="slide", axis=axis, damping=0.0)
        body.add(
            "geom", name=f"{name}_geom", type="capsule", size=[config.radius_m, half - config.radius_m],
            contype=BIT_PEDESTRIAN, conaffinity=conaffinity, group=GROUP_PEDESTRIAN, rgba=list(config.rgba),
            condim=3, friction=[0.5, 0.005, 0.0001],
        )
        for axis_name in ("x", "y"):
            arena.actuator.add(
                "velocity", name=f"{name}_{axis_name}_velocity", joint=f"{name}_{axis_name}",
                kv=config.kv_n_s_per_m, forcerange=[-config.force_limit_n, config.force_limit_n],
            )


class CrowdDriver:
    """Runs the human ORCA model once per crowd step and returns the velocity targets (N, 2)."""

    def __init__(self, model: HumanModel, robot_visible: bool):
        self.model = model
        self.robot_visible = bool(robot_visible)
        self.goals = np.zeros((0, 2))
        self.radii = np.zeros(0)
        self.robot_radius = 0.3

    def reset(self, human_goal_world: np.ndarray, human_radius: np.ndarray, robot_radius: float) -> None:
        self.goals = np.array(human_goal_world, dtype=np.float64).reshape(-1, 2)
        self.radii = np.array(human_radius, dtype=np.float64).reshape(-1)
        self.robot_radius = float(robot_radius)

    def velocities(
        self, robot_pos: np.ndarray, robot_vel: np.ndarray, human_pos: np.ndarray, human_vel: np.ndarray
    ) -> np.ndarray:
        """New human velocities (N, 2) m/s, world frame, from the current world-frame state."""
        if len(self.goals) == 0:
            return np.zeros((0, 2))
        return human_velocities(
            self.model, robot_pos, robot_vel, human_pos, human_vel, self.goals,
            self.robot_visible, self.radii, self.robot_radius,
        )
