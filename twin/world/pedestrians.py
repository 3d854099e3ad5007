"""Capsule pedestrians: their MJCF (slide joints driven by velocity actuators) and the ORCA crowd driver.

A pedestrian is a vertical capsule (radius 0.3 m, 1.7 m tall) on two world-aligned slide joints
whose velocity actuators track the ORCA velocity of the current crowd step. Using joints rather
than mocap bodies gives the pedestrians real velocities and masses, so a collision with the rover
is a physical event with a contact force. They never rotate and never touch the floor.

Looks (``PedestrianConfig.look``), what the LiDAR sees of a pedestrian; the physics is the same in both:

* ``"body"`` (default): the capsule itself, a 0.3 m circle at the scan height.
* ``"legs"``: two legs. The capsule moves to ``GROUP_LIDAR_HIDDEN``, which the LiDAR's ray mask drops
  (it still collides as before), and each pedestrian gets two leg capsules on mocap bodies
  (contype / conaffinity 0: they never collide; LiDAR-visible group ``GROUP_PEDESTRIAN``). Each leg
  is a rigid pendulum hanging from a hip joint at ``leg_hip_height_m`` (0.9 m = 0.53 x the 1.7 m
  stature, the greater trochanter height in Winter's anthropometric tables, *Biomechanics and
  Motor Control of Human Movement*), ``leg_lateral_m`` (0.1 m) either side of the walking
  direction, radius ``leg_radius_m`` (0.07 m, a trousered calf or knee at 0.4 m height), from the
  floor to the hip. The two legs swing fore/aft in antiphase, ``theta = +-asin(A / L) sin(phase)``,
  so the feet cross twice per stride. Gait numbers: at ``gait_ref_speed_m_s`` (1.3 m/s) the stride
  (two steps) is ``gait_ref_stride_m`` (1.4 m), i.e. 0.93 strides/s, a cadence of 111 steps/min:
  the free walking speed, stride and cadence of healthy adults (Perry & Burnfield, *Gait
  Analysis*, 2nd ed., ch. 2: about 1.37 m/s, 1.41 m, 113 steps/min). Away from it the stride scales
  as ``(v / v_ref) ** gait_stride_exponent`` (0.5: speed changes split evenly between stride length
  and cadence; our assumption, e.g. 0.5 m/s gives a 0.87 m stride at 69 steps/min, 1.0 m/s 1.23 m at
  98 steps/min), and the phase advances at ``2 pi v / stride(v)``. A foot's fore/aft amplitude is a
  quarter stride (0.35 m at 1.3 m/s, a hip swing of +-25 degrees), so at the LiDAR's 0.4 m the legs
  are up to 0.47 m apart along the walking direction and 0.2 m across it; at rest the amplitude and
  the phase rate are zero and the feet stand side by side. Pedestrians never rotate, so the legs'
  poses follow the velocity direction (the last one while standing): ``TwinWorld`` sets them every
  step (``leg_poses``), from each pedestrian's position and velocity.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from twin.crowd.humans import HumanModel, human_velocities
from twin.validation import require_choice, require_in_range, require_positive
from twin.world.layers import BIT_CHASSIS, BIT_PEDESTRIAN, BIT_WALL, GROUP_LIDAR_HIDDEN, GROUP_PEDESTRIAN

LOOKS = ("body", "legs")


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
    #: What the LiDAR sees: "body" (the capsule) or "legs" (two walking legs; module docstring).
    look: str = "body"
    leg_radius_m: float = 0.07
    leg_hip_height_m: float = 0.9
    #: Half the lateral spacing of the legs (m), across the walking direction.
    leg_lateral_m: float = 0.1
    gait_ref_speed_m_s: float = 1.3
    gait_ref_stride_m: float = 1.4
    gait_stride_exponent: float = 0.5
    #: Below this speed (m/s) the walking direction is held (a standing person keeps facing its way).
    gait_heading_min_speed_m_s: float = 0.05
    leg_rgba: tuple[float, float, float, float] = (0.25, 0.25, 0.45, 1.0)

    def __post_init__(self) -> None:
        require_positive(self, "radius_m", "height_m", "mass_kg", "kv_n_s_per_m", "force_limit_n", "leg_radius_m",
                         "leg_hip_height_m", "gait_ref_speed_m_s", "gait_ref_stride_m")
        require_choice(self, "look", LOOKS)
        require_in_range(self, "gait_stride_exponent", 0.0, 1.0)
        require_in_range(self, "leg_lateral_m", 0.0, self.radius_m)
        require_in_range(self, "gait_heading_min_speed_m_s", 0.0, 1.0)
        if self.leg_hip_height_m <= 2.0 * self.leg_radius_m or self.leg_hip_height_m >= self.height_m:
            raise ValueError(
                f"PedestrianConfig.leg_hip_height_m ({self.leg_hip_height_m}) must lie between twice leg_radius_m "
                f"({self.leg_radius_m}) and height_m ({self.height_m})"
            )
        if self.leg_lateral_m + self.leg_radius_m > self.radius_m:
            raise ValueError(
                f"PedestrianConfig: the legs (leg_lateral_m {self.leg_lateral_m} + leg_radius_m {self.leg_radius_m}) "
                f"must stay inside the body capsule's radius_m ({self.radius_m})"
            )
        if self.leg_rgba[3] <= 0.0:
            raise ValueError(f"PedestrianConfig.leg_rgba alpha must be > 0, got {self.leg_rgba[3]!r}")
        if self.height_m <= 2.0 * self.radius_m:
            raise ValueError(
                f"PedestrianConfig.height_m ({self.height_m}) must exceed twice radius_m ({self.radius_m})"
            )
        if self.rgba[3] <= 0.0:
            # mj_multiRay skips geoms with alpha 0: the LiDAR would not see the pedestrians.
            raise ValueError(f"PedestrianConfig.rgba alpha must be > 0, got {self.rgba[3]!r}")

    @property
    def leg_length_m(self) -> float:
        """Hip joint to the centre of the foot's end cap: the leg touches the floor when vertical."""
        return self.leg_hip_height_m - self.leg_radius_m

    def stride_m(self, speed_m_s: float) -> float:
        """Stride (two steps) at `speed_m_s` (module docstring)."""
        return self.gait_ref_stride_m * (max(speed_m_s, 0.0) / self.gait_ref_speed_m_s) ** self.gait_stride_exponent


def pedestrian_name(index: int) -> str:
    return f"pedestrian_{index:02d}"


LEG_SIDES = ("left", "right")


def leg_name(index: int, side: str) -> str:
    """The leg's mocap body; its geom is ``leg_name(...) + "_geom"`` (``pedestrian_NN_leg_left_geom``)."""
    return f"{pedestrian_name(index)}_leg_{side}"


def add_pedestrians(arena, num: int, config: PedestrianConfig) -> None:
    """Add `num` pedestrians (bodies, slide joints, geoms, velocity actuators) to an mjcf root."""
    half = config.height_m / 2.0
    conaffinity = BIT_CHASSIS | BIT_WALL | (BIT_PEDESTRIAN if config.collide_with_each_other else 0)
    group = GROUP_LIDAR_HIDDEN if config.look == "legs" else GROUP_PEDESTRIAN  # legs: collides, never seen
    for i in range(num):
        name = pedestrian_name(i)
        body = arena.worldbody.add("body", name=name, pos=[0.0, 0.0, half])
        body.add("inertial", pos=[0, 0, 0], mass=config.mass_kg, diaginertia=[1.0, 1.0, 1.0])
        for axis_name, axis in (("x", [1, 0, 0]), ("y", [0, 1, 0])):
            body.add("joint", name=f"{name}_{axis_name}", type="slide", axis=axis, damping=0.0)
        body.add(
            "geom", name=f"{name}_geom", type="capsule", size=[config.radius_m, half - config.radius_m],
            contype=BIT_PEDESTRIAN, conaffinity=conaffinity, group=group, rgba=list(config.rgba),
            condim=3, friction=[0.5, 0.005, 0.0001],
        )
        for axis_name in ("x", "y"):
            arena.actuator.add(
                "velocity", name=f"{name}_{axis_name}_velocity", joint=f"{name}_{axis_name}",
                kv=config.kv_n_s_per_m, forcerange=[-config.force_limit_n, config.force_limit_n],
            )
    if config.look == "legs":
        # After all pedestrians, so that the legs' mocap ids and geom ids run contiguously (left, right per
        # pedestrian) and TwinWorld poses them through one view each.
        half_leg = config.leg_length_m / 2.0
        for i in range(num):
            for side in LEG_SIDES:
                # The body is the hip joint; the capsule hangs below it. Poses: TwinWorld, every step.
                leg = arena.worldbody.add("body", name=leg_name(i, side), mocap="true",
                                          pos=[0.0, 0.0, config.leg_hip_height_m])
                leg.add("geom", name=f"{leg_name(i, side)}_geom", type="capsule", pos=[0.0, 0.0, -half_leg],
                        size=[config.leg_radius_m, half_leg], contype=0, conaffinity=0, group=GROUP_PEDESTRIAN,
                        rgba=list(config.leg_rgba), mass=0.0)


def leg_geom_ids(model, num: int) -> np.ndarray:
    """(num, 2) geom ids of the pedestrians' legs (left, right) in a compiled "legs" look model."""
    return np.array([[model.geom(f"{leg_name(i, side)}_geom").id for side in LEG_SIDES] for i in range(num)],
                    dtype=np.int64).reshape(num, 2)


def leg_points_at_height(geom_xpos: np.ndarray, geom_xmat: np.ndarray, z: float) -> np.ndarray:
    """(..., 2) where the legs' axes (geom poses (..., 3) and (..., 9)) cross the height `z` (world x, y)."""
    axis = geom_xmat[..., [2, 5, 8]]  # local z in the world
    t = (z - geom_xpos[..., 2]) / axis[..., 2]
    return geom_xpos[..., :2] + t[..., None] * axis[..., :2]


@njit(cache=True)
def leg_poses(ped_xy, ped_vel, heading, phase, dt, ref_speed, ref_stride, exponent, min_speed, lateral,
              hip_height, half_leg, mocap_pos, mocap_quat, geom_xpos, geom_xmat):
    """Advance the gait by `dt` and write the legs' poses (see the module docstring). In place.

    `ped_xy`, `ped_vel`: (N, 2) positions and velocities; `heading`, `phase`: (N,) walking direction and gait
    phase (rad), advanced here; `mocap_pos` (N, 2, 3) / `mocap_quat` (N, 2, 4): the hip bodies' poses (left,
    right); `geom_xpos` (N, 2, 3) / `geom_xmat` (N, 2, 9): the leg geoms' world poses, written too, so a scan
    taken now sees the legs where the physics state puts them (MuJoCo recomputes the same values from the
    mocap poses at the next step's kinematics).
    """
    n = ped_xy.shape[0]
    for i in range(n):
        vx, vy = ped_vel[i, 0], ped_vel[i, 1]
        v = math.hypot(vx, vy)
        if v > min_speed:
            heading[i] = math.atan2(vy, vx)
        stride = ref_stride * (v / ref_speed) ** exponent if v > 0.0 else 0.0
        if stride > 0.0:
            phase[i] = (phase[i] + 2.0 * math.pi * v / stride * dt) % (2.0 * math.pi)
        length = 2.0 * half_leg
        amp = math.asin(min(0.25 * stride / length, 1.0))  # a foot a quarter stride ahead of the hip
        dx, dy = math.cos(heading[i]), math.sin(heading[i])
        lx, ly = -dy, dx
        sin_phase = math.sin(phase[i])
        ch, sh = math.cos(0.5 * heading[i]), math.sin(0.5 * heading[i])
        for side in range(2):
            sign = 1.0 if side == 0 else -1.0  # left: +lateral, swinging forward first; right: antiphase
            theta = sign * amp * sin_phase  # > 0: the foot ahead of the hip
            hx = ped_xy[i, 0] + sign * lateral * lx
            hy = ped_xy[i, 1] + sign * lateral * ly
            mocap_pos[i, side, 0], mocap_pos[i, side, 1], mocap_pos[i, side, 2] = hx, hy, hip_height
            # R = Rz(heading) Ry(-theta): local z (up the leg) = cos(theta) z - sin(theta) d; local y = lateral.
            ct, st = math.cos(-0.5 * theta), math.sin(-0.5 * theta)
            mocap_quat[i, side, 0] = ch * ct
            mocap_quat[i, side, 1] = -sh * st
            mocap_quat[i, side, 2] = ch * st
            mocap_quat[i, side, 3] = sh * ct
            c, s = math.cos(theta), math.sin(theta)
            e1 = (c * dx, c * dy, s)  # local x: forward, tilted with the leg
            e3 = (-s * dx, -s * dy, c)
            geom_xpos[i, side, 0] = hx - half_leg * e3[0]
            geom_xpos[i, side, 1] = hy - half_leg * e3[1]
            geom_xpos[i, side, 2] = hip_height - half_leg * e3[2]
            m = geom_xmat[i, side]
            m[0], m[1], m[2] = e1[0], lx, e3[0]
            m[3], m[4], m[5] = e1[1], ly, e3[1]
            m[6], m[7], m[8] = e1[2], 0.0, e3[2]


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
