"""The arena, defined once: physics options, floor, optional walls, light and look, as MJCF text.

Both the twin's composed scene (``twin.world.scene.build_scene``, which parses this text with
``dm_control.mjcf`` and attaches the rover and the pedestrians) and the shipped stand-alone scenes
(``assets/rover/scene*.xml``, which ``<include>`` the rover file) are written by ``arena_xml``, so
they cannot drift apart. Collision bits and geom groups come from ``twin.world.layers``.
"""

from __future__ import annotations

from dataclasses import dataclass

from twin.validation import require_positive
from twin.world.layers import FLOOR_CONAFFINITY, FLOOR_CONTYPE, GROUP_WORLD, WALL_CONAFFINITY, WALL_CONTYPE


@dataclass(frozen=True, kw_only=True)
class ArenaConfig:
    """Open floor of side 2 * half_size_m, optionally closed by walls (m)."""

    half_size_m: float = 12.0
    walls: bool = False
    wall_height_m: float = 1.0
    wall_thickness_m: float = 0.1

    def __post_init__(self) -> None:
        require_positive(self, "half_size_m", "wall_height_m", "wall_thickness_m")

    def wall_boxes(self) -> tuple[tuple[str, tuple[float, float, float], tuple[float, float, float]], ...]:
        """(name, centre, half sizes) of the four walls just outside the floor's edges (m)."""
        half, t, h = self.half_size_m, self.wall_thickness_m, self.wall_height_m
        return (
            ("wall_north", (0.0, half + t / 2, h / 2), (half + t, t / 2, h / 2)),
            ("wall_south", (0.0, -half - t / 2, h / 2), (half + t, t / 2, h / 2)),
            ("wall_east", (half + t / 2, 0.0, h / 2), (t / 2, half, h / 2)),
            ("wall_west", (-half - t / 2, 0.0, h / 2), (t / 2, half, h / 2)),
        )


def _fmt(values) -> str:
    return " ".join(f"{v:.6g}" for v in values)


def arena_xml(
    config: ArenaConfig, *, model_name: str, physics_dt_s: float, cone: str = "pyramidal",
    include: str | None = None, contact_pairs: str = "", comment: str = "",
) -> str:
    """The arena as a complete MJCF document.

    `include`: a file to ``<include>`` (the shipped scenes include the rover file); `contact_pairs`:
    ``<pair>`` elements placed in ``<contact>`` (they may name geoms of the included file).
    """
    walls = ""
    if config.walls:
        walls = "".join(
            f'    <geom name="{name}" type="box" pos="{_fmt(pos)}" size="{_fmt(size)}" material="wall" '
            f'contype="{WALL_CONTYPE}" conaffinity="{WALL_CONAFFINITY}" group="{GROUP_WORLD}"/>\n'
            for name, pos, size in config.wall_boxes()
        )
    half = config.half_size_m
    return f"""<mujoco model="{model_name}">
{f'  <include file="{include}"/>' + chr(10) if include else ""}{comment}
  <compiler angle="radian"/>
  <option timestep="{physics_dt_s:g}" integrator="implicitfast" jacobian="sparse" cone="{cone}"/>

  <statistic center="0 0 0.2" extent="1.5"/>

  <visual>
    <headlight diffuse="0.6 0.6 0.6" ambient="0.3 0.3 0.3" specular="0 0 0"/>
    <global azimuth="120" elevation="-25" offwidth="1280" offheight="720"/>
  </visual>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.35 0.38 0.42" rgb2="0.28 0.3 0.34"
             width="512" height="512"/>
    <material name="floor" texture="grid" texrepeat="1 1" texuniform="true" reflectance="0"/>
    <material name="wall" rgba="0.6 0.6 0.65 1"/>
  </asset>

  <worldbody>
    <light name="sun" pos="0 0 6" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="{half:.6g} {half:.6g} 0.05" material="floor" contype="{FLOOR_CONTYPE}"
          conaffinity="{FLOOR_CONAFFINITY}" group="{GROUP_WORLD}"/>
{walls}  </worldbody>

  <contact>
{contact_pairs}  </contact>
</mujoco>
"""
