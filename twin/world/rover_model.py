"""The rover's MJCF: physical parameters and the generator of ``assets/rover/rover*.xml``.

One source of truth for the rover model: ``scripts/make_assets.py`` writes the shipped XML files
with ``rover_xml`` (default roller count), and the twin world calls the same function for other
roller counts. Parameters and their sources are tabulated in ``assets/rover/README.md``.

Wheel models
------------
``rollers``: each mecanum wheel is a hub on a hinge about the robot y axis carrying
``num_rollers`` passive rollers, each a sphere on a hinge whose axis lies in the rim's tangent
plane at 45 degrees to the axle.

``fast``: each wheel is one capsule whose axis (and hinge) is the roller direction's normal in
the ground plane, with anisotropic capsule-plane friction (near zero along the capsule axis, the
only direction MuJoCo aligns a contact frame with). That is an omni wheel turned by 45 degrees,
kinematically equal to the mecanum wheel when it spins sqrt(2) times slower; the motor's
actuator gear of sqrt(2) makes the actuator length, velocity and torque those of the mecanum
wheel, so controller and encoders see the same quantities in both models. Its hub and roller
meshes are static visuals on the chassis.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from twin.rover.kinematics import ROLLER_SIGNS, WHEEL_NAMES, WHEEL_X_SIGNS, WHEEL_Y_SIGNS, MecanumGeometry
from twin.validation import require_positive
from twin.world.arena import ArenaConfig, arena_xml
from twin.world.layers import (
    CHASSIS_CONAFFINITY,
    CHASSIS_CONTYPE,
    GROUP_ROVER_COLLISION,
    GROUP_ROVER_VISUAL,
)

ASSET_DIR = Path(__file__).resolve().parents[2] / "assets" / "rover"
MESH_DIR = ASSET_DIR / "assets"
INERTIALS_FILE = MESH_DIR / "inertials.json"

WheelModel = Literal["rollers", "fast"]
WHEEL_MODELS: tuple[str, ...] = ("rollers", "fast")

#: Physics step per wheel model (s), chosen by the timestep study of ``scripts/bench_twin.py
#: --timestep-study`` (results/twin/timestep_study.json): the largest step whose trajectories stay
#: within a few millimetres of a 0.5 ms reference and that divides the 25 ms period of a 40 Hz
#: LiDAR, the 10 ms default `step`, and the 0.25 s crowd and policy period. Rollers keep a finer
#: step (their contacts switch from roller to roller); the capsule wheels take 5 ms.
DEFAULT_PHYSICS_DT_S = {"rollers": 0.0025, "fast": 0.005}
#: Roller counts for which scripts/make_assets.py generates a roller mesh and inertia.
ROLLER_COUNTS = tuple(range(8, 21))
DEFAULT_NUM_ROLLERS = 10

# Collision bits and geom groups are scene-wide facts: twin.world.layers (re-exported here).


@dataclass(frozen=True, kw_only=True)
class RoverDesign:
    """Physical parameters of the rover (SI units; see assets/rover/README.md for sources)."""

    wheel_radius_m: float = 0.05
    wheel_width_m: float = 0.04
    half_wheelbase_m: float = 0.17
    half_track_m: float = 0.18
    chassis_size_m: tuple[float, float, float] = (0.44, 0.28, 0.09)
    chassis_bottom_clearance_m: float = 0.02
    chassis_mass_kg: float = 12.0
    mast_radius_m: float = 0.015
    mast_mass_kg: float = 0.3
    lidar_scan_height_m: float = 0.40
    lidar_mass_kg: float = 0.13
    hub_radius_m: float = 0.03
    hub_mass_kg: float = 0.4
    roller_sphere_radius_m: float = 0.02
    rollers_mass_kg: float = 0.16  # all rollers of one wheel
    footprint_radius_m: float = 0.3
    motor_torque_limit_nm: float = 1.5
    motor_speed_limit_rad_s: float = 30.0
    motor_armature_kg_m2: float = 0.0068  # reflected rotor inertia: 1e-5 kg m^2 * 26^2
    wheel_damping_nm_s: float = 0.01
    roller_damping_nm_s: float = 1e-4
    roller_armature_kg_m2: float = 1e-5
    floor_friction: float = 1.0
    fast_lateral_friction: float = 0.01
    fast_capsule_half_length_m: float = 0.05
    fast_capsule_tilt_rad: float = 0.06
    #: How far the wheels sink into the floor at rest (soft contacts): the home pose starts there.
    rest_sink_m: float = 0.0009
    #: Scales every rover body's mass and inertia (and the fast wheels' lumped roller armature) from the
    #: mesh-derived inertials: a heavier or lighter rover without regenerating the assets (the per-part
    #: masses above feed ``scripts/make_assets.py``, not the compiled model directly).
    mass_scale: float = 1.0

    def __post_init__(self) -> None:
        positive = (
            "wheel_radius_m", "wheel_width_m", "half_wheelbase_m", "half_track_m", "chassis_mass_kg",
            "mast_radius_m", "mast_mass_kg", "lidar_scan_height_m", "lidar_mass_kg", "hub_radius_m",
            "hub_mass_kg", "roller_sphere_radius_m", "rollers_mass_kg", "footprint_radius_m",
            "motor_torque_limit_nm", "motor_speed_limit_rad_s", "motor_armature_kg_m2",
            "floor_friction", "fast_lateral_friction", "mass_scale",
        )
        require_positive(self, *positive)
        if self.roller_sphere_radius_m >= self.wheel_radius_m:
            raise ValueError(
                f"RoverDesign.roller_sphere_radius_m ({self.roller_sphere_radius_m}) must be smaller than "
                f"wheel_radius_m ({self.wheel_radius_m})"
            )
        corner = math.hypot(
            self.half_wheelbase_m + self.wheel_radius_m, self.half_track_m + self.wheel_width_m / 2
        )
        if corner > self.footprint_radius_m + 1e-9:
            raise ValueError(
                f"RoverDesign: the wheels reach {corner:.3f} m from the centre, beyond footprint_radius_m "
                f"{self.footprint_radius_m}"
            )

    def mecanum_geometry(self) -> MecanumGeometry:
        return MecanumGeometry(
            wheel_radius_m=self.wheel_radius_m,
            half_wheelbase_m=self.half_wheelbase_m,
            half_track_m=self.half_track_m,
        )

    @property
    def roller_centre_distance_m(self) -> float:
        """Distance from the axle to a roller sphere's centre (the sphere reaches the wheel radius)."""
        return self.wheel_radius_m - self.roller_sphere_radius_m

    @property
    def chassis_centre_z_m(self) -> float:
        """Chassis box centre height above the axle (the body origin is at axle height)."""
        return self.chassis_bottom_clearance_m + self.chassis_size_m[2] / 2 - self.wheel_radius_m

    @property
    def lidar_site_z_m(self) -> float:
        """LiDAR scan plane height above the body origin (axle height)."""
        return self.lidar_scan_height_m - self.wheel_radius_m


def roller_length_m(design: RoverDesign, num_rollers: int) -> float:
    """Visual roller length: the rim arc per roller seen along the 45-degree roller axis."""
    return 2.0 * math.pi * design.roller_centre_distance_m / num_rollers * math.sqrt(2.0) * 0.9


def load_inertials(path: Path = INERTIALS_FILE) -> dict:
    """The mesh-derived inertials written by scripts/make_assets.py."""
    if not path.exists():
        raise FileNotFoundError(f"{path} is missing: run `python scripts/make_assets.py`")
    return json.loads(path.read_text())


def scaled_inertials(inertials: dict, scale: float) -> dict:
    """`inertials` with every mass, inertia and lumped armature times `scale` (positions unchanged)."""
    if scale == 1.0:
        return inertials
    keys = ("mass", "fullinertia", "diaginertia", "extra_armature")
    return {name: {k: (np.asarray(v, float) * scale).tolist() if k in keys and isinstance(v, list)
                   else v * scale if k in keys else v for k, v in entry.items()} if isinstance(entry, dict) else entry
            for name, entry in inertials.items()}


def _fmt(values) -> str:
    return " ".join(f"{v:.6g}" for v in values)


def _inertial(entry: dict, indent: str) -> str:
    return (
        f'{indent}<inertial pos="{_fmt(entry["pos"])}" mass="{entry["mass"]:.6g}" '
        f'fullinertia="{_fmt(entry["fullinertia"])}"/>\n'
    )


def _roller_bodies(design: RoverDesign, wheel: str, sign: float, num_rollers: int, inertial: dict) -> str:
    d = design.roller_centre_distance_m
    out = []
    for k in range(num_rollers):
        phi = 2.0 * math.pi * k / num_rollers
        pos = (d * math.sin(phi), 0.0, -d * math.cos(phi))
        # Roller axis in the rim's tangent plane at 45 degrees to the axle: (t + s*y)/sqrt(2) with
        # t = (cos phi, 0, sin phi), which at the contact (phi = 0) is the (1, s) of kinematics.py.
        axis = (math.cos(phi), sign, math.sin(phi))
        name = f"{wheel}_roller_{k:02d}"
        out.append(
            f'          <body name="{name}" pos="{_fmt(pos)}" zaxis="{_fmt(axis)}">\n'
            + _inertial(inertial, "            ")
            + f'            <joint name="{name}_joint" class="roller"/>\n'
            f'            <geom name="{name}_visual" class="roller_visual" mesh="roller_{num_rollers}"/>\n'
            f'            <geom name="{name}_collision" class="roller_collision"/>\n'
            "          </body>\n"
        )
    return "".join(out)


def rover_xml(
    wheels: WheelModel = "rollers",
    num_rollers: int = DEFAULT_NUM_ROLLERS,
    design: RoverDesign = RoverDesign(),
    inertials: dict | None = None,
) -> str:
    """The rover MJCF (only the rover, menagerie style) as text.

    Meshes are referenced by file name relative to ``assets/rover/assets`` (compiler meshdir).
    """
    if wheels not in WHEEL_MODELS:
        raise ValueError(f"wheels must be one of {WHEEL_MODELS}, got {wheels!r}")
    if num_rollers not in ROLLER_COUNTS:
        raise ValueError(f"num_rollers must be in {ROLLER_COUNTS[0]}..{ROLLER_COUNTS[-1]}, got {num_rollers!r}")
    inertials = scaled_inertials(load_inertials() if inertials is None else inertials, design.mass_scale)
    r = design.wheel_radius_m
    cx, cy, cz = design.chassis_size_m
    wheel_ids = list(WHEEL_NAMES)
    model_name = "mecanum_rover" if wheels == "rollers" else "mecanum_rover_fast"

    wheel_inertial = inertials["wheel_hub"]
    roller_inertial = inertials[f"roller_{num_rollers}"]
    parts = []
    for i, wheel in enumerate(wheel_ids):
        pos = (WHEEL_X_SIGNS[i] * design.half_wheelbase_m, WHEEL_Y_SIGNS[i] * design.half_track_m, 0.0)
        sign = float(ROLLER_SIGNS[i])
        if wheels == "rollers":
            parts.append(
                f'      <body name="{wheel}_wheel" pos="{_fmt(pos)}">\n'
                + _inertial(wheel_inertial, "        ")
                + f'        <joint name="{wheel}_wheel_joint" class="wheel"/>\n'
                f'        <geom name="{wheel}_hub_visual" class="hub_visual"/>\n'
                + _roller_bodies(design, wheel, sign, num_rollers, roller_inertial)
                + "      </body>\n"
            )
        else:
            # Omni-equivalent axle b with b x z = a, a = (1, s)/sqrt(2) the roller axis at the contact.
            # Tilted up by fast_capsule_tilt_rad so that only the lower end sphere, centred on the
            # wheel centre, touches the floor: one contact per wheel instead of two.
            tilt = design.fast_capsule_tilt_rad
            b_axis = (-sign * math.cos(tilt) / math.sqrt(2.0), math.cos(tilt) / math.sqrt(2.0), math.sin(tilt))
            spin = inertials["fast_wheel"]
            parts.append(
                f'      <geom name="{wheel}_hub_visual" class="hub_visual" pos="{_fmt(pos)}"/>\n'
                f'      <geom name="{wheel}_rollers_visual" class="rollers_static_visual" pos="{_fmt(pos)}" '
                f'mesh="rollers_ring_{"p" if sign > 0 else "m"}"/>\n'
                f'      <body name="{wheel}_wheel" pos="{_fmt(pos)}" zaxis="{_fmt(b_axis)}">\n'
                f'        <inertial pos="0 0 0" mass="{spin["mass"]:.6g}" diaginertia="{_fmt(spin["diaginertia"])}"/>\n'
                f'        <joint name="{wheel}_wheel_joint" class="wheel"/>\n'
                f'        <geom name="{wheel}_wheel_collision" class="fast_wheel_collision" '
                f'pos="0 0 {design.fast_capsule_half_length_m:.6g}"/>\n'
                "      </body>\n"
            )

    gear = 1.0 if wheels == "rollers" else math.sqrt(2.0)
    wheel_armature = design.motor_armature_kg_m2 * gear**2
    if wheels == "fast":
        wheel_armature += inertials["fast_wheel"]["extra_armature"]
    actuators = "".join(
        f'    <motor name="{wheel}_wheel_motor" class="wheel_motor" joint="{wheel}_wheel_joint" gear="{gear:.12g}"/>\n'
        for wheel in wheel_ids
    )
    sensors = "".join(
        f'    <actuatorpos name="{wheel}_wheel_encoder" actuator="{wheel}_wheel_motor"/>\n'
        f'    <actuatorvel name="{wheel}_wheel_speed" actuator="{wheel}_wheel_motor"/>\n'
        for wheel in wheel_ids
    )
    nq_wheels = 4 * (1 + num_rollers) if wheels == "rollers" else 4
    home_qpos = _fmt([0.0, 0.0, r - design.rest_sink_m, 1.0, 0.0, 0.0, 0.0] + [0.0] * nq_wheels)
    chassis = inertials["chassis"]
    mast_len = design.lidar_site_z_m - design.chassis_centre_z_m - cz / 2
    return f"""<mujoco model="{model_name}">
  <compiler angle="radian" meshdir="assets" autolimits="true"/>

  <asset>
    <material name="chassis_paint" rgba="0.15 0.17 0.2 1"/>
    <material name="aluminium" rgba="0.7 0.72 0.75 1"/>
    <material name="rubber" rgba="0.05 0.05 0.05 1"/>
    <material name="lidar_housing" rgba="0.1 0.1 0.1 1"/>
    <mesh name="chassis" file="chassis.stl"/>
    <mesh name="mast" file="mast.stl"/>
    <mesh name="lidar" file="lidar.stl"/>
    <mesh name="wheel_hub" file="wheel_hub.stl"/>
    <mesh name="roller_{num_rollers}" file="roller_{num_rollers}.stl"/>
{_ring_assets(wheels)}  </asset>

  <default>
    <default class="rover">
      <default class="visual">
        <geom type="mesh" contype="0" conaffinity="0" group="{GROUP_ROVER_VISUAL}" density="0"/>
        <default class="hub_visual">
          <geom mesh="wheel_hub" material="aluminium"/>
        </default>
        <default class="roller_visual">
          <geom material="rubber"/>
        </default>
        <default class="rollers_static_visual">
          <geom material="rubber"/>
        </default>
      </default>
      <default class="collision">
        <geom group="{GROUP_ROVER_COLLISION}" density="0" rgba="0.8 0.3 0.3 0.5"/>
        <default class="chassis_collision">
          <geom type="box" contype="{CHASSIS_CONTYPE}" conaffinity="{CHASSIS_CONAFFINITY}"/>
        </default>
        <default class="roller_collision">
          <geom type="sphere" size="{design.roller_sphere_radius_m:.6g}" contype="0" conaffinity="0"
                condim="3" friction="{design.floor_friction:.6g} 0.005 0.0001"/>
        </default>
        <default class="fast_wheel_collision">
          <geom type="capsule" size="{r:.6g} {design.fast_capsule_half_length_m:.6g}" contype="0" conaffinity="0"/>
        </default>
      </default>
      <default class="wheel">
        <joint type="hinge" axis="{"0 1 0" if wheels == "rollers" else "0 0 1"}"
               damping="{design.wheel_damping_nm_s * gear**2:.6g}" armature="{wheel_armature:.6g}"/>
      </default>
      <default class="roller">
        <joint type="hinge" axis="0 0 1" damping="{design.roller_damping_nm_s:.6g}"
               armature="{design.roller_armature_kg_m2:.6g}"/>
      </default>
      <default class="wheel_motor">
        <motor ctrlrange="{-design.motor_torque_limit_nm:.6g} {design.motor_torque_limit_nm:.6g}"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="chassis" pos="0 0 {r:.6g}" childclass="rover">
      <freejoint name="root"/>
      <inertial pos="{_fmt(chassis["pos"])}" mass="{chassis["mass"]:.6g}" fullinertia="{_fmt(chassis["fullinertia"])}"/>
      <geom name="chassis_visual" class="visual" mesh="chassis" material="chassis_paint"/>
      <geom name="mast_visual" class="visual" mesh="mast" material="aluminium"/>
      <geom name="lidar_visual" class="visual" mesh="lidar" material="lidar_housing"/>
      <geom name="chassis_collision" class="chassis_collision"
            size="{design.half_wheelbase_m + r:.6g} {design.half_track_m + design.wheel_width_m / 2:.6g} {cz / 2:.6g}"
            pos="0 0 {design.chassis_centre_z_m:.6g}"/>
      <geom name="mast_collision" class="chassis_collision" type="cylinder"
            size="{design.mast_radius_m:.6g} {mast_len / 2:.6g}"
            pos="0 0 {design.chassis_centre_z_m + cz / 2 + mast_len / 2:.6g}"/>
      <site name="lidar" pos="0 0 {design.lidar_site_z_m:.6g}" size="0.01" group="{GROUP_ROVER_VISUAL}"/>
      <site name="imu" pos="0 0 {design.chassis_centre_z_m:.6g}" size="0.01" group="{GROUP_ROVER_VISUAL}"/>
{"".join(parts)}    </body>
  </worldbody>

  <actuator>
{actuators}  </actuator>

  <sensor>
{sensors}    <framepos name="chassis_pos" objtype="site" objname="imu"/>
    <framequat name="chassis_quat" objtype="site" objname="imu"/>
  </sensor>

  <keyframe>
    <key name="home" qpos="{home_qpos}"/>
  </keyframe>
</mujoco>
"""


def wheel_floor_pairs(
    wheels: WheelModel, num_rollers: int = DEFAULT_NUM_ROLLERS, design: RoverDesign = RoverDesign()
) -> list[tuple[str, str, tuple[float, ...]]]:
    """(pair name, rover geom name, 5 friction values) of every wheel-floor contact pair.

    Fast wheels: first tangent along the capsule axis (the free direction), second across it.
    """
    mu = design.floor_friction
    if wheels == "fast":
        friction = (design.fast_lateral_friction, mu, 0.005, 1e-4, 1e-4)
        return [(f"{w}_wheel_floor", f"{w}_wheel_collision", friction) for w in WHEEL_NAMES]
    friction = (mu, mu, 0.005, 1e-4, 1e-4)
    return [
        (f"{w}_roller_{k:02d}_floor", f"{w}_roller_{k:02d}_collision", friction)
        for w in WHEEL_NAMES for k in range(num_rollers)
    ]


def scene_xml(
    wheels: WheelModel = "rollers", num_rollers: int = DEFAULT_NUM_ROLLERS, design: RoverDesign = RoverDesign(),
    arena: ArenaConfig = ArenaConfig(),
) -> str:
    """The stand-alone scene: the arena of ``twin.world.arena`` (the twin's own), the wheel-floor pairs,
    and ``<include>`` of rover.xml or rover_fast.xml."""
    rover_file = "rover.xml" if wheels == "rollers" else "rover_fast.xml"
    pairs = "".join(
        f'    <pair name="{name}" geom1="{geom}" geom2="floor" condim="3" friction="{_fmt(friction)}"/>\n'
        for name, geom, friction in wheel_floor_pairs(wheels, num_rollers, design)
    )
    comment = """
  <!-- Generated by scripts/make_assets.py from twin.world.rover_model and twin.world.arena. Fast
       wheels: anisotropic friction is aligned with the contact frame only for capsule-plane contacts
       (first tangent = capsule axis = the free roller direction). cone="elliptic" is exact; the
       pyramid is faster and tracks within 1% after wheel radius calibration. -->"""
    return arena_xml(
        arena, model_name="mecanum_rover_scene" if wheels == "rollers" else "mecanum_rover_fast_scene",
        physics_dt_s=DEFAULT_PHYSICS_DT_S[wheels], cone="pyramidal", include=rover_file, contact_pairs=pairs,
        comment=comment,
    )


def _ring_assets(wheels: str) -> str:
    # The fast model's static roller visuals always show DEFAULT_NUM_ROLLERS rollers.
    if wheels == "rollers":
        return ""
    return "".join(f'    <mesh name="rollers_ring_{tag}" file="rollers_ring_{tag}.stl"/>\n' for tag in ("p", "m"))
