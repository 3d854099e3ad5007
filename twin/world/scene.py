"""The twin's scene, composed with dm_control.mjcf: arena (floor, optional walls), rover, pedestrians."""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
from dm_control import mjcf

from twin.world.pedestrians import PedestrianConfig, add_pedestrians
from twin.world.rover_model import (
    ASSET_DIR,
    BIT_CHASSIS,
    BIT_PEDESTRIAN,
    BIT_WALL,
    DEFAULT_NUM_ROLLERS,
    DEFAULT_PHYSICS_DT_S,
    FLOOR_CONAFFINITY,
    FLOOR_CONTYPE,
    GROUP_WORLD,
    WHEEL_MODELS,
    RoverDesign,
    rover_xml,
    wheel_floor_pairs,
)

ROVER_PREFIX = "rover/"
ROVER_ROOT_JOINT = "rover_root"


@dataclass(frozen=True, kw_only=True)
class ArenaConfig:
    """Open floor of side 2 * half_size_m, optionally closed by walls (m)."""

    half_size_m: float = 12.0
    walls: bool = False
    wall_height_m: float = 1.0
    wall_thickness_m: float = 0.1

    def __post_init__(self) -> None:
        for name in ("half_size_m", "wall_height_m", "wall_thickness_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"ArenaConfig.{name} must be positive, got {value!r}")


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
    arena = mjcf.RootElement(model="twin_arena")
    arena.compiler.angle = "radian"
    arena.option.timestep = config.physics_dt_s
    arena.option.integrator = "implicitfast"
    arena.option.jacobian = "sparse"
    arena.option.cone = config.cone
    arena.visual.headlight.diffuse = [0.6, 0.6, 0.6]
    arena.visual.headlight.ambient = [0.3, 0.3, 0.3]
    arena.visual.headlight.specular = [0, 0, 0]
    getattr(arena.visual, "global").offwidth = 1280
    getattr(arena.visual, "global").offheight = 720
    arena.asset.add(
        "texture", name="grid", type="2d", builtin="checker", rgb1=[0.35, 0.38, 0.42], rgb2=[0.28, 0.3, 0.34],
        width=512, height=512,
    )
    arena.asset.add("material", name="floor", texture="grid", texrepeat=[1, 1], texuniform=True, reflectance=0)
    arena.asset.add("material", name="wall", rgba=[0.6, 0.6, 0.65, 1])
    arena.worldbody.add("light", name="sun", pos=[0, 0, 6], dir=[0, 0, -1], directional=True)
    half = config.arena.half_size_m
    floor = arena.worldbody.add(
        "geom", name="floor", type="plane", size=[half, half, 0.05], material="floor",
        contype=FLOOR_CONTYPE, conaffinity=FLOOR_CONAFFINITY, group=GROUP_WORLD,
    )
    if config.arena.walls:
        t, h = config.arena.wall_thickness_m, config.arena.wall_height_m
        for name, pos, size in (
            ("wall_north", [0, half + t / 2, h / 2], [half + t, t / 2, h / 2]),
            ("wall_south", [0, -half - t / 2, h / 2], [half + t, t / 2, h / 2]),
            ("wall_east", [half + t / 2, 0, h / 2], [t / 2, half, h / 2]),
            ("wall_west", [-half - t / 2, 0, h / 2], [t / 2, half, h / 2]),
        ):
            arena.worldbody.add(
                "geom", name=name, type="box", pos=pos, size=size, material="wall",
                contype=BIT_WALL, conaffinity=BIT_CHASSIS | BIT_PEDESTRIAN, group=GROUP_WORLD,
            )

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
