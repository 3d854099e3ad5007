"""The MuJoCo twin's step API: reset(scenario, seed), step(body velocity command), ground truth, contacts.

Within one ``step`` (``step_s``, 10 ms by default, or the duration passed) every physics step runs
encoders -> wheel controller -> mj_step; every ``crowd_step_s`` (0.25 s, CrowdNav's dt) the ORCA
crowd gets new velocity targets from the ground-truth state; the odometry integrates the encoder
increments once per step. Physics divergence (non-finite state or any MuJoCo warning) ends the
episode: the step reports a ``PhysicsFailure`` with its cause and the last finite state, and
later steps return the same failure without simulating.

Randomness: ``reset(scenario, seed)`` spawns one stream per subsystem from ``seed`` (today only
the encoders draw), so adding noise elsewhere does not change the others.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import mujoco
import numba
import numpy as np

from twin.constants import CROWD_STEP_S
from twin.contracts import Command
from twin.crowd.humans import HumanModel
from twin.crowd.scenarios import Scenario
from twin.rover.controller import GAINS_FILE, WheelController, WheelControllerConfig, load_gains
from twin.rover.encoders import EncoderConfig, draw_noise, read_counts
from twin.rover.kinematics import WHEEL_NAMES, wheel_matrix
from twin.rover.odometry import WheelOdometry
from twin.validation import integer_ratio
from twin.world.calibration_store import (  # noqa: F401  (CALIBRATION_FILE, calibration_key: old import path)
    CALIBRATION_FILE,
    calibrated_wheel_radius,
    calibrated_yaw_lever,
    calibration_key,
)
from twin.world.pedestrians import LEG_SIDES, CrowdDriver, leg_name, leg_poses, pedestrian_name
from twin.world.scene import ROVER_PREFIX, SceneConfig, compile_scene
from twin.world.stepper import run_physics


def _multiple_of(value: float, base: float, name: str) -> int:
    n = integer_ratio(value, base)
    if n is None:
        raise ValueError(f"TwinWorldConfig.{name} ({value} s) must be an integer multiple of physics_dt_s ({base} s)")
    return n


@numba.njit(cache=True)
def _reportable_contacts(geom, reportable):
    """Indices of the contacts (rows of `geom`, (ncon, 2) geom ids) whose two geoms are both `reportable`."""
    out = np.empty(geom.shape[0], np.int64)
    k = 0
    for i in range(geom.shape[0]):
        if reportable[geom[i, 0]] and reportable[geom[i, 1]]:
            out[k] = i
            k += 1
    return out[:k]


@dataclass(frozen=True, kw_only=True)
class TwinWorldConfig:
    """The twin world: scene, rates, rover control and sensing, crowd behaviour."""

    scene: SceneConfig = SceneConfig()
    #: Default simulated time per `step` call (s); an integer multiple of the physics step (the
    #: default steps, 2.5 and 5 ms, also divide the 25 ms period of a 40 Hz LiDAR).
    step_s: float = 0.01
    #: ORCA update period of the pedestrians (s); CrowdNav's 0.25 s. Integer multiple of physics.
    crowd_step_s: float = CROWD_STEP_S
    robot_visible: bool = True
    human_model: HumanModel = HumanModel()
    controller: WheelControllerConfig | None = None  # None: gains from GAINS_FILE, limits from the design
    encoder: EncoderConfig = EncoderConfig()
    #: Effective wheel radius (m) used by inverse kinematics and odometry; None: the calibrated
    #: value for this wheel model (CALIBRATION_FILE), else the design radius.
    wheel_radius_m: float | None = None
    #: Effective lx + ly (m) for yaw in inverse kinematics and odometry; None: the calibrated value
    #: (CALIBRATION_FILE), else the design's.
    yaw_lever_m: float | None = None
    #: Heading at reset: toward the goal ("goal") or a fixed yaw in rad.
    initial_yaw: str | float = "goal"
    #: Run the physics-rate loop compiled (twin.world.stepper); False runs the same loop in Python.
    compiled_loop: bool = True

    def __post_init__(self) -> None:
        dt = self.scene.physics_dt_s
        _multiple_of(self.step_s, dt, "step_s")
        _multiple_of(self.crowd_step_s, dt, "crowd_step_s")
        if self.wheel_radius_m is not None and not (0.0 < self.wheel_radius_m < 1.0):
            raise ValueError(f"TwinWorldConfig.wheel_radius_m must be in (0, 1) m, got {self.wheel_radius_m!r}")
        if self.yaw_lever_m is not None and not (0.0 < self.yaw_lever_m < 5.0):
            raise ValueError(f"TwinWorldConfig.yaw_lever_m must be in (0, 5) m, got {self.yaw_lever_m!r}")
        if not (self.initial_yaw == "goal" or isinstance(self.initial_yaw, (int, float))):
            raise ValueError(f"TwinWorldConfig.initial_yaw must be 'goal' or a number, got {self.initial_yaw!r}")

    @property
    def substeps(self) -> int:
        return _multiple_of(self.step_s, self.scene.physics_dt_s, "step_s")

    @property
    def crowd_substeps(self) -> int:
        return _multiple_of(self.crowd_step_s, self.scene.physics_dt_s, "crowd_step_s")


@dataclass(frozen=True, kw_only=True)
class GroundTruth:
    """True state after a step (copies). World frame z up; robot frame x forward, y left."""

    time_s: float
    robot_pose_world: np.ndarray  # (3,) x, y (m), yaw (rad)
    robot_vel_world: np.ndarray  # (3,) vx, vy (m/s), wz (rad/s)
    robot_vel_robot: np.ndarray  # (3,) vx, vy (m/s), wz (rad/s)
    wheel_speeds_rad_s: np.ndarray  # (4,) WHEEL_NAMES order, positive rolls forward
    wheel_torques_nm: np.ndarray  # (4,) last applied motor torques
    human_pos_world: np.ndarray  # (N, 2)
    human_vel_world: np.ndarray  # (N, 2)


@dataclass(frozen=True, kw_only=True)
class Contact:
    """A physical contact that is not a wheel on the floor."""

    kind: str  # "rover_pedestrian", "rover_wall", "pedestrian_pedestrian", "pedestrian_wall", "other"
    geom1: str
    geom2: str
    pedestrian: int  # index of the pedestrian involved (the first one for pedestrian pairs), or -1
    pos_world: np.ndarray  # (3,)
    normal_force_n: float


@dataclass(frozen=True, kw_only=True)
class PhysicsFailure:
    """Why the physics stopped being trustworthy; the episode ends as a failure."""

    time_s: float
    cause: str


@dataclass(frozen=True, kw_only=True)
class TwinStep:
    """What one `step` returns."""

    truth: GroundTruth
    odometry_pose_world: np.ndarray  # (3,) the rover's own pose estimate from the encoders
    odometry_vel_robot: np.ndarray  # (3,)
    contacts: tuple[Contact, ...] = field(default_factory=tuple)
    failure: PhysicsFailure | None = None


class TwinWorld:
    """One MuJoCo twin scene with a rover and ORCA pedestrians; see the module docstring."""

    def __init__(self, config: TwinWorldConfig = TwinWorldConfig()):
        self.config = config
        self._models: dict[int, mujoco.MjModel] = {}
        design = config.scene.design
        geometry = design.mecanum_geometry()
        radius = config.wheel_radius_m
        if radius is None:
            radius = calibrated_wheel_radius(config.scene.wheels, config.scene.num_rollers, config.scene.physics_dt_s)
        if radius is not None:
            geometry = geometry.with_wheel_radius(radius)
        lever = config.yaw_lever_m
        if lever is None:
            lever = calibrated_yaw_lever(config.scene.wheels, config.scene.num_rollers, config.scene.physics_dt_s)
        self.geometry = geometry if lever is None else geometry.with_yaw_lever(lever)
        self._ik = wheel_matrix(self.geometry)  # inverse kinematics, cached: it runs every step
        self._default_substeps = config.substeps
        self._substeps: dict[float, int] = {}  # physics steps per step() duration, computed once each
        self._no_noise: dict[int, np.ndarray] = {}
        self._crowd_every = config.crowd_substeps
        controller = config.controller
        if controller is None:
            controller = WheelControllerConfig(
                gains=load_gains(GAINS_FILE) if GAINS_FILE.exists() else WheelControllerConfig().gains,
                torque_limit_nm=design.motor_torque_limit_nm,
                speed_limit_rad_s=design.motor_speed_limit_rad_s,
            )
        self.controller = WheelController(controller, config.scene.physics_dt_s, config.encoder)
        self.odometry = WheelOdometry(self.geometry, config.encoder)
        self.crowd = CrowdDriver(config.human_model, config.robot_visible)
        self.model: mujoco.MjModel | None = None
        self.data: mujoco.MjData | None = None
        self._failure: PhysicsFailure | None = None
        self._last: TwinStep | None = None

    # -- model ----------------------------------------------------------------------------------------------

    def _model_for(self, num_pedestrians: int) -> mujoco.MjModel:
        if num_pedestrians not in self._models:
            scene = SceneConfig(**{**self.config.scene.__dict__, "num_pedestrians": num_pedestrians})
            self._models[num_pedestrians] = compile_scene(scene)
        return self._models[num_pedestrians]

    def _bind(self, model: mujoco.MjModel) -> None:
        self.model = model
        self.data = mujoco.MjData(model)
        motors = [model.actuator(f"{ROVER_PREFIX}{w}_wheel_motor").id for w in WHEEL_NAMES]
        if motors != list(range(motors[0], motors[0] + 4)):
            raise RuntimeError(f"rover motors are not contiguous: {motors}")
        m0 = motors[0]
        # Views into MjData: written by the controller, read by the encoders. Never handed out.
        self._ctrl = self.data.ctrl[m0:m0 + 4]
        self._wheel_angle = self.data.actuator_length[m0:m0 + 4]
        self._wheel_speed = self.data.actuator_velocity[m0:m0 + 4]
        root = model.body_rootid[model.body(f"{ROVER_PREFIX}chassis").id]
        jnt = model.body_jntadr[root]
        if model.jnt_type[jnt] != mujoco.mjtJoint.mjJNT_FREE:
            raise RuntimeError("the rover's root body has no free joint")
        self._root_qpos = int(model.jnt_qposadr[jnt])
        self._root_qvel = int(model.jnt_dofadr[jnt])
        n = self._num_pedestrians
        joints = [[model.joint(f"{pedestrian_name(i)}_{a}").id for a in "xy"] for i in range(n)]
        self._ped_qpos = np.array([[model.jnt_qposadr[j] for j in row] for row in joints], dtype=int).reshape(n, 2)
        self._ped_qvel = np.array([[model.jnt_dofadr[j] for j in row] for row in joints], dtype=int).reshape(n, 2)
        self._ped_ctrl = np.array(
            [[model.actuator(f"{pedestrian_name(i)}_{a}_velocity").id for a in "xy"] for i in range(n)], dtype=int
        ).reshape(n, 2)
        self._geom_kind, self._geom_ped = self._classify_geoms(model, n)
        self._reportable = self._geom_kind > 0
        self._legs = None
        if self.config.scene.pedestrians.look == "legs" and n:
            self._bind_legs(model, n)

    def _bind_legs(self, model: mujoco.MjModel, n: int) -> None:
        """Views of the legs' mocap poses and geom poses, (n, 2, ...) each (see twin.world.pedestrians)."""
        mocap = [model.body_mocapid[model.body(leg_name(i, side)).id] for i in range(n) for side in LEG_SIDES]
        geoms = [model.geom(f"{leg_name(i, side)}_geom").id for i in range(n) for side in LEG_SIDES]
        for what, ids in (("mocap", mocap), ("geom", geoms)):
            if ids != list(range(ids[0], ids[0] + 2 * n)):
                raise RuntimeError(f"the legs' {what} ids are not contiguous: {ids}")
        m0, g0, data = mocap[0], geoms[0], self.data
        self._legs = dict(
            mocap_pos=data.mocap_pos[m0:m0 + 2 * n].reshape(n, 2, 3),
            mocap_quat=data.mocap_quat[m0:m0 + 2 * n].reshape(n, 2, 4),
            geom_xpos=data.geom_xpos[g0:g0 + 2 * n].reshape(n, 2, 3),
            geom_xmat=data.geom_xmat[g0:g0 + 2 * n].reshape(n, 2, 9),
            body_xpos=data.xpos,
            bodies=np.array([model.body(pedestrian_name(i)).id for i in range(n)], dtype=np.int64),
            heading=np.zeros(n),
            phase=np.zeros(n),
        )
        for key in ("mocap_pos", "mocap_quat", "geom_xpos", "geom_xmat"):
            if not np.shares_memory(self._legs[key], getattr(data, key)):
                raise RuntimeError(f"the legs' {key} is not a view of MjData")

    def _update_legs(self, dt: float) -> None:
        """Advance the legs' gait by `dt` and pose them from each pedestrian's position (its body's, as the
        kinematics last placed it, where the LiDAR sees its capsule in the body look) and velocity."""
        legs, cfg = self._legs, self.config.scene.pedestrians
        leg_poses(legs["body_xpos"][legs["bodies"], :2], self.data.qvel[self._ped_qvel], legs["heading"],
                  legs["phase"], dt, cfg.gait_ref_speed_m_s, cfg.gait_ref_stride_m, cfg.gait_stride_exponent,
                  cfg.gait_heading_min_speed_m_s, cfg.leg_lateral_m, cfg.leg_hip_height_m, cfg.leg_length_m / 2.0,
                  legs["mocap_pos"], legs["mocap_quat"], legs["geom_xpos"], legs["geom_xmat"])

    @staticmethod
    def _classify_geoms(model: mujoco.MjModel, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Per geom: 0 floor or wheel (ignored in contact reports), 1 rover body, 2 pedestrian, 3 wall."""
        kind = np.zeros(model.ngeom, dtype=np.int8)
        ped = np.full(model.ngeom, -1, dtype=np.int64)
        for g in range(model.ngeom):
            name = model.geom(g).name
            if name.startswith(ROVER_PREFIX) and ("chassis_collision" in name or "mast_collision" in name):
                kind[g] = 1
            elif name.startswith("pedestrian_"):
                kind[g] = 2
                ped[g] = int(name.split("_")[1])
            elif name.startswith("wall_"):
                kind[g] = 3
        return kind, ped

    # -- episode --------------------------------------------------------------------------------------------

    def reset(self, scenario: Scenario, seed: int) -> TwinStep:
        """Place the rover at the scenario start and the pedestrians at theirs; zero velocities.

        The number of pedestrians comes from the scenario (a model per count is compiled once and
        cached); ``scene.num_pedestrians`` is ignored here.
        """
        n = int(len(scenario.human_start))
        capsule = self.config.scene.pedestrians.radius_m
        if n and not np.allclose(scenario.human_radius, capsule):
            raise ValueError(
                f"scenario human radii {np.unique(scenario.human_radius)} differ from the pedestrian capsule radius "
                f"{capsule} m (PedestrianConfig.radius_m): ORCA and the physics would disagree"
            )
        self._num_pedestrians = n
        model = self._model_for(n)
        if model is not self.model:
            self._bind(model)
        data = self.data
        mujoco.mj_resetData(model, data)
        start = np.asarray(scenario.robot_start, dtype=np.float64)
        goal = np.asarray(scenario.robot_goal, dtype=np.float64)
        if self.config.initial_yaw == "goal":
            yaw = math.atan2(goal[1] - start[1], goal[0] - start[0])
        else:
            yaw = float(self.config.initial_yaw)
        q = self._root_qpos
        data.qpos[q:q + 3] = [start[0], start[1], -self.config.scene.design.rest_sink_m]
        data.qpos[q + 3:q + 7] = [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]
        if n:
            data.qpos[self._ped_qpos] = np.asarray(scenario.human_start, dtype=np.float64)
        mujoco.mj_forward(model, data)
        if self._legs is not None:
            # Facing their goals, feet side by side, each at its own gait phase (golden-angle spread).
            to_goal = np.asarray(scenario.human_goal, np.float64) - np.asarray(scenario.human_start, np.float64)
            self._legs["heading"][:] = np.arctan2(to_goal[:, 1], to_goal[:, 0])
            self._legs["phase"][:] = (np.arange(n) * 2.399963229728653) % (2.0 * math.pi)
            self._update_legs(0.0)
        self.crowd.reset(scenario.human_goal, scenario.human_radius, scenario.robot_radius)
        seeds = np.random.SeedSequence(seed).spawn(1)
        self._encoder_rng = np.random.default_rng(seeds[0])
        self._target = np.zeros(4)
        self._steps = 0
        self._failure = None
        counts = self._read_encoders()
        self.controller.reset(counts)
        self.odometry.reset(np.array([start[0], start[1], yaw]), counts)
        self._update_crowd()
        self._last = TwinStep(
            truth=self.ground_truth(), odometry_pose_world=self.odometry.pose_world,
            odometry_vel_robot=self.odometry.velocity_robot, contacts=(),
        )
        return self._last

    def _read_encoders(self, noise: np.ndarray | None = None) -> np.ndarray:
        return read_counts(self._wheel_angle, self.config.encoder, noise)

    def _update_crowd(self) -> None:
        if self._num_pedestrians == 0:
            return
        truth_pos, truth_vel = self._robot_planar()
        human_pos = self.data.qpos[self._ped_qpos]
        human_vel = self.data.qvel[self._ped_qvel]
        vel = self.crowd.velocities(truth_pos, truth_vel, human_pos, human_vel)
        self.data.ctrl[self._ped_ctrl] = vel

    def _robot_planar(self) -> tuple[np.ndarray, np.ndarray]:
        q, v = self._root_qpos, self._root_qvel
        return self.data.qpos[q:q + 2].copy(), self.data.qvel[v:v + 2].copy()

    def step(self, command: Command, duration_s: float | None = None) -> TwinStep:
        """Hold the body velocity `command` for `duration_s` (default `step_s`) of simulated time.

        `duration_s` must be an integer multiple of the physics step.
        """
        if self.data is None:
            raise RuntimeError("TwinWorld.step before reset")
        if self._failure is not None:
            return self._last
        model, data = self.model, self.data
        if not (math.isfinite(command.vx) and math.isfinite(command.vy) and math.isfinite(command.wz)):
            return self._fail(f"non-finite command {command}")
        self._target = self._ik @ np.array([command.vx, command.vy, command.wz], dtype=np.float64)
        if duration_s is None:
            duration, k = self.config.step_s, self._default_substeps
        else:
            duration = float(duration_s)
            k = self._substeps.get(duration)
            if k is None:
                k = self._substeps[duration] = _multiple_of(duration, self.config.scene.physics_dt_s, "step_s")
        crowd_every = self._crowd_every
        noise = draw_noise(self.config.encoder, self._encoder_rng, (k, 4))
        if noise is None:  # a noiseless encoder: shared zeros (read only)
            noise = self._no_noise.get(k)
            if noise is None:
                noise = self._no_noise[k] = np.zeros((k, 4))
                noise.flags.writeable = False
        self.controller.set_target(self._target)
        done = 0
        while done < k:
            # Split at crowd steps: ORCA runs between physics steps, on the current state.
            n = min(k - done, crowd_every - self._steps % crowd_every)
            taken, diverged = run_physics(
                model, data, n, self._wheel_angle, noise[done:done + n], self.controller, self._ctrl,
                self.config.compiled_loop,
            )
            done += taken
            self._steps += taken
            if diverged:
                return self._fail(self._divergence() or "diverged")
            if self._steps % crowd_every == 0:
                self._update_crowd()
        self.odometry.update(self.controller.counts, duration)
        if self._legs is not None:
            self._update_legs(duration)
        self._last = TwinStep(
            truth=self.ground_truth(), odometry_pose_world=self.odometry.pose_world,
            odometry_vel_robot=self.odometry.velocity_robot, contacts=self.contacts(),
        )
        return self._last

    def _divergence(self) -> str | None:
        data = self.data
        warnings = data.warning.number
        if warnings.any():
            hits = [
                f"{mujoco.mjtWarning(i).name} x{int(warnings[i])} (info {int(data.warning.lastinfo[i])})"
                for i in np.flatnonzero(warnings)
            ]
            return "MuJoCo warning: " + ", ".join(hits)
        # NaN and inf survive a sum: one cheap test per array on the common, healthy path.
        for name in ("qpos", "qvel", "qacc"):
            if not math.isfinite(getattr(data, name).sum()):
                return f"non-finite {name}"
        return None

    def _fail(self, cause: str) -> TwinStep:
        self._failure = PhysicsFailure(time_s=self._steps * self.config.scene.physics_dt_s, cause=cause)
        prev = self._last
        self._last = TwinStep(
            truth=prev.truth, odometry_pose_world=prev.odometry_pose_world,
            odometry_vel_robot=prev.odometry_vel_robot, contacts=(), failure=self._failure,
        )
        return self._last

    @property
    def failure(self) -> PhysicsFailure | None:
        return self._failure

    # -- observation ----------------------------------------------------------------------------------------

    def ground_truth(self) -> GroundTruth:
        """The true state now, as copies."""
        data = self.data
        q, v = self._root_qpos, self._root_qvel
        x, y, _, qw, qx, qy, qz = data.qpos[q:q + 7].tolist()
        vx, vy, _, wx, wy, wz = data.qvel[v:v + 6].tolist()
        yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
        # World yaw rate: third row of the body rotation matrix times the body-frame angular velocity.
        yaw_rate = (
            2.0 * (qx * qz - qw * qy) * wx + 2.0 * (qy * qz + qw * qx) * wy + (1.0 - 2.0 * (qx * qx + qy * qy)) * wz
        )
        c, s = math.cos(yaw), math.sin(yaw)
        return GroundTruth(
            time_s=float(data.time),
            robot_pose_world=np.array([x, y, yaw]),
            robot_vel_world=np.array([vx, vy, yaw_rate]),
            robot_vel_robot=np.array([c * vx + s * vy, -s * vx + c * vy, yaw_rate]),
            wheel_speeds_rad_s=self._wheel_speed.copy(),
            wheel_torques_nm=self._ctrl.copy(),
            human_pos_world=data.qpos[self._ped_qpos],
            human_vel_world=data.qvel[self._ped_qvel],
        )

    def contacts(self) -> tuple[Contact, ...]:
        """Contacts other than wheels on the floor, with their normal force (N)."""
        data, model = self.data, self.model
        if data.ncon == 0:
            return ()
        geom = data.contact.geom
        keep = _reportable_contacts(geom, self._reportable)
        if len(keep) == 0:
            return ()
        kinds = self._geom_kind[geom]
        out = []
        force = np.zeros(6)
        for i in keep:
            k1, k2 = sorted(int(k) for k in kinds[i])
            kind = {(1, 2): "rover_pedestrian", (1, 3): "rover_wall", (2, 2): "pedestrian_pedestrian",
                    (2, 3): "pedestrian_wall"}.get((k1, k2), "other")
            mujoco.mj_contactForce(model, data, int(i), force)
            peds = [int(self._geom_ped[g]) for g in geom[i] if self._geom_ped[g] >= 0]
            out.append(Contact(
                kind=kind, geom1=model.geom(int(geom[i, 0])).name, geom2=model.geom(int(geom[i, 1])).name,
                pedestrian=peds[0] if peds else -1, pos_world=np.array(data.contact.pos[i]),
                normal_force_n=float(force[0]),
            ))
        return tuple(out)
