"""The twin's scene, composed with dm_control.mjcf: the arena (twin.world.arena), the rover, the pedestrians."""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
from dm_control import mjcf

from twin.world.arena import ArenaConfig, arena_xml
from twin.world.pedestrians import PedestrianConfig, add_pedestrians
from twin.world.rover_model import (
    ASSET_DIR,
    DEFAULT_NUM_ROLLERS,
    DEFAULT_PHYSICS_DT_S,
    WHEEL_MODELS,
    RoverDesign,
    rover_xml,
    wheel_floor_pairs,
)

ROVER_PREFIX = "rover/"
ROVER_ROOT_JOINT = "rover_root"


@dataclass(frozen=True, kw_only=True)
class SceneConfig:
    """Everything that changes the compiled model."""

    wheels: str = "rollers"
    num_rollers: int = DEFAULT_NUM_ROLLERS
    num_pedestrians: int = 0
    #: Physics step (s); None: the wheel model's DEFAULT_PHYSICS_DT_S (resolved at construction).
    physics_dt_s: float | None = None
    #: Friction cone. Capsule-plane anisotropic friction works with both; elliptic is exact, the
    #: pyramid about twice as fast and (after radius calibration) tracks within 1%.
    cone: str = "pyramidal"
    arena: ArenaConfig = ArenaConfig()
    pedestrians: PedestrianConfig = PedestrianConfig()
    design: RoverDesign = RoverDesign()

    def __post_init__(self) -> None:
        if self.wheels not in WHEEL_MODELS:
            raise ValueError(f"SceneConfig.wheels must be one of {WHEEL_MODELS}, got {self.wheels!r}")
        if self.physics_dt_s is None:
            object.__setattr__(self, "physics_dt_s", DEFAULT_PHYSICS_DT_S[self.wheels])
        if not (isinstance(self.num_pedestrians, int) and 0 <= self.num_pedestrians <= 99):
            raise ValueError(f"SceneConfig.num_pedestrians must be an int in 0..99, got {self.num_pedestrians!r}")
        if self.cone not in ("pyramidal", "elliptic"):
            raise ValueError(f"SceneConfig.cone must be 'pyramidal' or 'elliptic', got {self.cone!r}")
        if not (math.isfinite(self.physics_dt_s) and 0.0 < self.physics_dt_s <= 0.01):
            raise ValueError(f"SceneConfig.physics_dt_s must be in (0, 0.01] s, got {self.physics_dt_s!r}")


def build_scene(config: SceneConfig) -> mjcf.RootElement:
    """The scene as an mjcf model (not compiled)."""
    arena = mjcf.from_xml_string(arena_xml(
        config.arena, model_name="twin_arena", physics_dt_s=config.physics_dt_s, cone=config.cone,
    ))
    floor = arena.find("geom", "floor")
    rover = mjcf.from_xml_string(
        rover_xml(config.wheels, config.num_rollers, config.design), model_dir=str(ASSET_DIR)
    )
    rover.model = ROVER_PREFIX.rstrip("/")
    # The free joint must sit on the top-level attachment frame, and keyframes of the rover alone
    # do not fit the composed model.
    rover.find("joint", "root").remove()
    for key in list(rover.keyframe.key):
        key.remove()
    frame = arena.worldbody.attach(rover)
    frame.add("freejoint", name=ROVER_ROOT_JOINT)
    for name, geom, friction in wheel_floor_pairs(config.wheels, config.num_rollers, config.design):
        arena.contact.add(
            "pair", name=name, geom1=rover.find("geom", geom), geom2=floor, condim=3, friction=list(friction)
        )
    add_pedestrians(arena, config.num_pedestrians, config.pedestrians)
    return arena


def compile_scene(config: SceneConfig) -> mujoco.MjModel:
    """Compile the scene straight into an MjModel (no dm_control Physics wrapper: it costs per step)."""
    arena = build_scene(config)
    return mujoco.MjModel.from_xml_string(arena.to_xml_string(), arena.get_assets())
