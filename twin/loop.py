"""The closed loop of the MuJoCo twin: state estimate -> policy -> latency -> command -> wheels -> physics.

Rates (``LoopConfig``; each period an integer multiple of the physics step, else refused)
------------------------------------------------------------------------------------------
=====================  =========================  ===============================================
stage                  rate                       what runs
=====================  =========================  ===============================================
physics                1 / physics_dt_s           ``mj_step`` (2.5 ms rollers, 5 ms fast wheels)
wheel controller       physics rate               encoder -> PI -> motor torque (inside TwinWorld)
perception             ``perception_rate_hz``     LiDAR scan -> detection -> tracking (40 Hz);
                                                  also where ground truth is sampled for metrics
policy                 ``policy_rate_hz``         NavState -> ``policy.act`` (4 Hz = CrowdNav's
                                                  0.25 s; a multiple of the perception period)
crowd (ORCA)           0.25 s                     the pedestrians' new velocities (TwinWorld)
=====================  =========================  ===============================================

Per policy step ``j`` (time ``t_j = j / policy_rate_hz``): the estimator gives a NavState (ground
truth through ``twin.navstate.build_navstate``, or the perception estimate); the policy returns a
world-frame velocity; the latency model (``twin.latency``) says when it is ready, ``t_j + L``,
rounded up to the next physics step. Until then the rover keeps executing the previous command.
At activation the world-frame velocity becomes a body-frame ``Command`` through the *odometry*
heading (the rover does not know its true heading), with a yaw-hold term
``wz = -heading_hold_gain_per_s * (yaw_odom - yaw_start)``; ``TwinWorld`` turns it into wheel
speeds (mecanum inverse kinematics) for its wheel controllers. The computer is sequential: while
an action is being computed no new one starts, so a late action (L > policy period, a *deadline
miss*) also skips the policy steps it overlaps (``skipped_policy_steps``). With LiDAR perception the
sensor scans the standing start scene for ``perception_warmup_s`` before the clock starts (a track
needs 3 scans to be confirmed; without the warm-up the first action would see nobody), and the
perception metrics score every ``perception_metrics_every``-th scan against ground truth.

Episodes and scoring: episode ``k`` of ``seed`` is ``episode_scenario(config.scenario, seed, k)``,
the very scene the kinematic world runs. At the end of every policy period the shared episode rules
(``twin.episode``, CrowdNav's order timeout -> collision -> goal -> discomfort and eq. 1's reward)
are evaluated on ground truth; the closest approach during the period is CrowdNav's segment test
applied to every perception interval (positions sampled at 40 Hz, straight lines in between). A
physics divergence ends the episode as a failure (neither success, collision nor timeout) with
its cause in ``physics_failure``. Random streams per (seed, episode): scene and visibility (the
kinematic world's), policy noise ``twin.noise.EpisodeNoise(seed, [k], j)``, latency draws
(``twin.latency``), encoder noise (``STREAM_TWIN``) and perception noise (``STREAM_PERCEPTION``).

Observer API (for videos, rerun recordings, tuning: anything that watches a run)
-------------------------------------------------------------------------------
``run_episode(world, policy, config, seed=s, episode=k, observers=[obs, ...])`` calls, for each
observer that defines them:

* ``obs.on_episode_start(start: EpisodeStart)`` once after the reset (``start.world`` is the live
  ``TwinWorld``: read it, e.g. ``mujoco.Renderer.update_scene(start.world.data, camera)`` to
  render, never write it);
* ``obs.on_frame(frame: LoopFrame)`` at every perception tick (40 Hz), the reset state included
  (``frame.tick == 0``), after the physics of that tick; ``frame.policy_step_end`` is True on the
  ticks that close a policy period (the ones carrying ``reward`` and ``outcome``);
* ``obs.on_episode_end(record: TwinEpisodeRecord)`` once.

``LoopFrame`` fields are values (copies), safe to keep. See the dataclass for units and frames.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any, Literal, Protocol

import numpy as np

from twin import constants as C
from twin.contracts import Command, NavState
from twin.crowd.humans import HumanModel
from twin.crowd.scenarios import Scenario, ScenarioConfig, episode_key, episode_scenario
from twin.episode import (
    COLLISION,
    ONGOING,
    SUCCESS,
    TIMEOUT,
    EpisodeAccumulator,
    EpisodeRecord,
    EpisodeRules,
    closest_approach,
    step_outcome,
)
from twin.latency import LatencyModel
from twin.navstate import build_navstate
from twin.noise import EpisodeNoise
from twin.perception.localization import LocalizerConfig
from twin.perception.tracking import TrackerConfig
from twin.validation import integer_ratio
from twin.world.arena import ArenaConfig

#: Random-stream ids of ``episode_key(seed, episode, stream)`` used by the loop (scene 0, visibility 1
#: and policy noise 2 are the kinematic world's and twin.noise's).
STREAM_TWIN, STREAM_PERCEPTION = 11, 12
#: Surface distance below which a policy step counts as a personal-space intrusion, m.
PERSONAL_SPACE_M = 0.5
#: Room the walls of a walled arena must leave beyond the scenario's starts and goals, m: ORCA pedestrians
#: know no walls, and their detours took their surface up to 0.52 m beyond the circle's start/goal bound
#: (a centre at 5.02 m against 4.5 m) over 200 episodes (results/validate/localization.md).
WALL_CLEARANCE_M = 1.0
_OUTCOME_NAMES = {ONGOING: None, TIMEOUT: "timeout", COLLISION: "collision", SUCCESS: "success"}


def _ticks(period_s: float, base_s: float, what: str) -> int:
    """`period_s` / `base_s` as an integer >= 1, or a ValueError naming both."""
    n = integer_ratio(period_s, base_s)
    if n is None:
        raise ValueError(f"LoopConfig: {what}")
    return n


@dataclass(frozen=True, kw_only=True)
class LoopConfig:
    """The closed loop: rates, wheels, perception, latency, scenes and rules (see the module docstring)."""

    scenario: ScenarioConfig = field(default_factory=ScenarioConfig)
    robot_visible: bool = True
    #: 'rollers' (10 passive rollers per wheel) or 'fast' (capsule wheels).
    wheels: Literal["rollers", "fast"] = "rollers"
    #: Physics step, s; None: the wheel model's default (2.5 ms rollers, 5 ms fast).
    physics_dt_s: float | None = None
    #: LiDAR + perception rate (and ground-truth sampling for the metrics), Hz.
    perception_rate_hz: float = 40.0
    #: Policy rate, Hz: CrowdNav's 0.25 s step.
    policy_rate_hz: float = 1.0 / C.CROWD_STEP_S
    #: Where the policy's NavState comes from.
    perception: Literal["ground-truth", "lidar"] = "ground-truth"
    latency: LatencyModel = field(default_factory=LatencyModel)
    rules: EpisodeRules = field(default_factory=EpisodeRules)
    human_model: HumanModel = field(default_factory=HumanModel)
    #: Yaw hold on the odometry heading, 1/s (the policies command no rotation).
    heading_hold_gain_per_s: float = 1.0
    #: Padded human slots of the NavState (None: the scenario's number of humans).
    max_humans: int | None = None
    #: Score perception against ground truth on every n-th scan (4: 10 Hz; 0: not at all). Scoring is
    #: evaluation, not part of the robot's stack, and at 40 Hz it cost as much as the perception itself.
    perception_metrics_every: int = 4
    #: Scans the perception takes of the standing start scene before the episode clock starts (s of
    #: 40 Hz scans): a robot's sensor is running before it sets off. Without them the first action
    #: (t = 0) sees nobody, because a track needs 3 scans to be confirmed.
    perception_warmup_s: float = 0.1
    #: The arena (twin.world.arena): CrowdNav's open floor by default; with ``walls=True`` a closed square
    #: whose inner faces are the localiser's map. ORCA pedestrians do not know walls, so the scenario's
    #: agents must stay clear of them (checked below).
    arena: ArenaConfig = field(default_factory=ArenaConfig)
    #: With LiDAR perception in a walled arena: correct the odometry by scan matching against the walls
    #: (``twin.perception.localization``); the tracker, the NavState and the command's heading then use
    #: the localised pose. False (or an open arena): raw wheel odometry, as before.
    localization: bool = True
    localizer: LocalizerConfig = field(default_factory=LocalizerConfig)
    #: The LiDAR perception's tracker (``twin.perception.tracking``; unused with ground-truth perception).
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    #: What the LiDAR sees of a pedestrian (``twin.world.pedestrians.PedestrianConfig.look``): "body" (the 0.3 m
    #: capsule, CrowdNav's disc) or "legs" (two walking legs at the scan height; the capsule still collides).
    #: The scene, the detector's mode (``DetectorConfig.look``) and the perception metrics' visible fraction follow it.
    pedestrian_look: str = "body"

    def __post_init__(self) -> None:
        from twin.world.pedestrians import LOOKS
        from twin.world.rover_model import DEFAULT_PHYSICS_DT_S

        if self.wheels not in DEFAULT_PHYSICS_DT_S:
            raise ValueError(f"LoopConfig.wheels must be one of {sorted(DEFAULT_PHYSICS_DT_S)}, got {self.wheels!r}")
        if self.perception not in ("ground-truth", "lidar"):
            raise ValueError(f"LoopConfig.perception must be 'ground-truth' or 'lidar', got {self.perception!r}")
        for name in ("perception_rate_hz", "policy_rate_hz"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"LoopConfig.{name} must be a positive finite rate, got {value!r}")
        if self.physics_dt_s is not None and not (math.isfinite(self.physics_dt_s) and 0 < self.physics_dt_s <= 0.05):
            raise ValueError(f"LoopConfig.physics_dt_s must be in (0, 0.05] s, got {self.physics_dt_s!r}")
        if not (math.isfinite(self.heading_hold_gain_per_s) and self.heading_hold_gain_per_s >= 0):
            raise ValueError(f"LoopConfig.heading_hold_gain_per_s must be >= 0, got {self.heading_hold_gain_per_s!r}")
        if not (math.isfinite(self.perception_warmup_s) and 0.0 <= self.perception_warmup_s <= 10.0):
            raise ValueError(f"LoopConfig.perception_warmup_s must be in [0, 10] s, got {self.perception_warmup_s!r}")
        if not (isinstance(self.perception_metrics_every, int) and self.perception_metrics_every >= 0):
            raise ValueError(f"LoopConfig.perception_metrics_every must be an int >= 0, got "
                             f"{self.perception_metrics_every!r}")
        if not isinstance(self.arena, ArenaConfig):
            raise ValueError(f"LoopConfig.arena must be an ArenaConfig, got {type(self.arena).__name__}")
        if not isinstance(self.localization, bool):
            raise ValueError(f"LoopConfig.localization must be a bool, got {self.localization!r}")
        if not isinstance(self.localizer, LocalizerConfig):
            raise ValueError(f"LoopConfig.localizer must be a LocalizerConfig, got {type(self.localizer).__name__}")
        if not isinstance(self.tracker, TrackerConfig):
            raise ValueError(f"LoopConfig.tracker must be a TrackerConfig, got {type(self.tracker).__name__}")
        if self.pedestrian_look not in LOOKS:
            raise ValueError(f"LoopConfig.pedestrian_look must be one of {', '.join(map(repr, LOOKS))}, got "
                             f"{self.pedestrian_look!r}")
        if self.arena.walls:
            reach = self.scenario_reach_m()
            if reach + WALL_CLEARANCE_M > self.arena.half_size_m:
                raise ValueError(
                    f"LoopConfig.arena: walls at {self.arena.half_size_m:g} m but the {self.scenario.kind} scenario's "
                    f"starts and goals reach {reach:g} m from the centre (agent radius included) and ORCA pedestrians, "
                    f"who do not avoid walls, need {WALL_CLEARANCE_M:g} m more for their detours: use half_size_m >= "
                    f"{reach + WALL_CLEARANCE_M:g} or a smaller scenario")
        if self.max_humans is not None and self.max_humans < self.scenario.num_humans:
            raise ValueError(f"LoopConfig.max_humans={self.max_humans} is below scenario.num_humans="
                             f"{self.scenario.num_humans}")
        dt = self.dt_s
        _ticks(self.perception_period_s, dt,
               f"perception period 1/perception_rate_hz = {self.perception_period_s:g} s "
               f"({self.perception_rate_hz:g} Hz) is not an integer multiple of the physics step {dt:g} s")
        _ticks(self.policy_period_s, dt,
               f"policy period 1/policy_rate_hz = {self.policy_period_s:g} s ({self.policy_rate_hz:g} Hz) "
               f"is not an integer multiple of the physics step {dt:g} s")
        _ticks(self.policy_period_s, self.perception_period_s,
               f"policy period {self.policy_period_s:g} s ({self.policy_rate_hz:g} Hz) is not an integer multiple "
               f"of the perception period {self.perception_period_s:g} s ({self.perception_rate_hz:g} Hz)")
        _ticks(C.CROWD_STEP_S, dt, f"the crowd step {C.CROWD_STEP_S} s is not an integer multiple of the physics "
                                   f"step {dt:g} s")
        if abs(self.rules.time_step_s - self.policy_period_s) > 1e-9:
            raise ValueError(f"LoopConfig.rules.time_step_s ({self.rules.time_step_s} s) must equal the policy "
                             f"period ({self.policy_period_s:g} s): the rules score one policy step at a time")

    def scenario_reach_m(self) -> float:
        """Farthest |x| or |y| of any start or goal of the scenario plus the agent radius, m: the bound the
        walls must clear. Circle: radius + jitter / 2; square: half the side (CrowdNav's placement rules)."""
        sc = self.scenario
        r = max(sc.human_radius_m, sc.robot_radius_m)
        if sc.kind == "circle":
            return sc.circle_radius_m + sc.circle_jitter_m / 2 + r
        return max(sc.square_width_m / 2, sc.circle_radius_m) + r

    @property
    def localizing(self) -> bool:
        """True when the robot's stack corrects its odometry against the walls."""
        return self.perception == "lidar" and self.arena.walls and self.localization

    @property
    def dt_s(self) -> float:
        """The physics step (s): the wheel controller runs at this rate too."""
        from twin.world.rover_model import DEFAULT_PHYSICS_DT_S

        return DEFAULT_PHYSICS_DT_S[self.wheels] if self.physics_dt_s is None else float(self.physics_dt_s)

    @property
    def perception_period_s(self) -> float:
        return 1.0 / self.perception_rate_hz

    @property
    def policy_period_s(self) -> float:
        return 1.0 / self.policy_rate_hz

    @property
    def ticks_per_perception(self) -> int:
        """Physics steps per perception tick."""
        return _ticks(self.perception_period_s, self.dt_s, "perception period")

    @property
    def perception_per_policy(self) -> int:
        """Perception ticks per policy step."""
        return _ticks(self.policy_period_s, self.perception_period_s, "policy period")

    def rates(self) -> dict:
        """Every rate of the loop, Hz (written into run folders)."""
        return {"physics_hz": 1.0 / self.dt_s, "wheel_controller_hz": 1.0 / self.dt_s,
                "perception_hz": self.perception_rate_hz, "lidar_hz": self.perception_rate_hz
                if self.perception == "lidar" else None, "policy_hz": self.policy_rate_hz,
                "crowd_hz": 1.0 / C.CROWD_STEP_S}

    def to_dict(self) -> dict:
        out = asdict(self)
        if self.arena == ArenaConfig() and self.localization and self.localizer == LocalizerConfig():
            # An open arena with the default (inactive) localiser: the config as before these fields existed,
            # so earlier run folders still resume.
            for k in ("arena", "localization", "localizer"):
                out.pop(k)
        if self.tracker == TrackerConfig():
            out.pop("tracker")  # likewise: the default tracker leaves earlier run folders resumable
        if self.pedestrian_look == "body":
            out.pop("pedestrian_look")  # and the default look
        out["physics_dt_s"] = self.dt_s
        out["rates_hz"] = self.rates()
        return out

    def world_config(self):
        """The TwinWorldConfig this loop drives (one step call per perception tick)."""
        from twin.world.pedestrians import PedestrianConfig
        from twin.world.scene import SceneConfig
        from twin.world.twin_world import TwinWorldConfig

        scene = SceneConfig(wheels=self.wheels, physics_dt_s=self.dt_s, arena=self.arena,
                            pedestrians=PedestrianConfig(look=self.pedestrian_look))
        return TwinWorldConfig(scene=scene, step_s=self.perception_period_s, crowd_step_s=C.CROWD_STEP_S,
                               robot_visible=self.robot_visible, human_model=self.human_model)


# ------------------------------------------------------------------------------------------------- frames


@dataclass(frozen=True, kw_only=True)
class EpisodeStart:
    """Handed to ``observer.on_episode_start`` after the reset."""

    seed: int
    episode: int
    scenario: Scenario
    config: LoopConfig
    policy_name: str
    #: The live TwinWorld (read only: render it, never step or write it).
    world: Any


@dataclass(frozen=True, kw_only=True)
class LoopFrame:
    """What happened in one perception tick (40 Hz). World frame z up; robot frame x forward, y left."""

    seed: int
    episode: int
    #: Perception tick index (0: the reset state) and simulated time at its end, s.
    tick: int
    time_s: float
    #: Index of the policy step this tick belongs to.
    policy_step: int
    #: True state at the end of the tick (twin.world.twin_world.GroundTruth).
    truth: Any
    #: The rover's own pose estimate (3,) x, y (m), yaw (rad).
    odometry_pose_world: np.ndarray
    #: The localised pose (3,) its stack used (LiDAR against the walls), None without localisation.
    localized_pose_world: np.ndarray | None = None
    #: LiDAR scan / detections / tracks of this tick (None with ground-truth perception).
    scan: Any = None
    detections: Any = None
    tracks: Any = None
    #: The NavState of the latest action computed (the policy's input), None before the first.
    navstate: NavState | None = None
    #: True on the tick whose start issued a new action (its latency starts here).
    action_issued: bool = False
    #: The body-frame command being executed at the end of the tick, and its world-frame velocity (2,) m/s.
    command: Command = Command(vx=0.0, vy=0.0, wz=0.0)
    command_vel_world: np.ndarray = field(default_factory=lambda: np.zeros(2))
    #: Achieved robot velocity at the end of the tick, world frame (2,) m/s (ground truth).
    achieved_vel_world: np.ndarray = field(default_factory=lambda: np.zeros(2))
    #: Latency of the latest action issued, s (None before the first), and whether it missed the deadline.
    latency_s: float | None = None
    deadline_miss: bool = False
    #: True on the last tick of a policy period: the episode rules were evaluated on it.
    policy_step_end: bool = False
    #: Reward of the policy step that ends on this tick (None on other ticks).
    reward: float | None = None
    #: 'success' | 'collision' | 'timeout' | 'physics_failure' on the episode's last tick, else None.
    outcome: str | None = None


class Observer(Protocol):
    """Anything with some of on_episode_start(EpisodeStart), on_frame(LoopFrame), on_episode_end(record)."""

    def on_frame(self, frame: LoopFrame) -> None: ...


# --------------------------------------------------------------------------------------------- estimators


@dataclass
class Perceived:
    """What a state estimator returns from a sensor tick (None fields with ground truth)."""

    scan: Any = None
    detections: Any = None
    tracks: Any = None


class GroundTruthEstimator:
    """The true robot and human state as the policy's NavState (separates physics from perception error)."""

    name = "ground-truth"

    def __init__(self, config: LoopConfig):
        self.config = config

    def reset(self, world, scenario: Scenario, first, seed: int) -> None:
        self.scenario = scenario

    def sense(self, world, step) -> Perceived:
        return Perceived()

    #: No localiser: the command path turns world velocities through the odometry heading.
    localized_pose_world = None

    def command_pose(self, step) -> np.ndarray:
        """The pose the command path uses (the odometry: the rover's own estimate)."""
        return step.odometry_pose_world

    def navstate(self, step) -> NavState:
        truth, sc = step.truth, self.scenario
        return build_navstate(
            truth.robot_pose_world[:2], truth.robot_vel_world[:2], sc.robot_goal, truth.human_pos_world,
            truth.human_vel_world, sc.human_radius, v_pref=self.config.rules.v_pref_mps,
            robot_radius=sc.robot_radius, max_humans=self.config.max_humans,
        )

    def metrics(self) -> dict:
        return {}


class LidarEstimator:
    """The robot's own stack: LiDAR scan -> [localisation] -> detection -> tracking -> NavState estimate.

    Every perception tick scans (``twin.sensors.lidar``), detects (``twin.perception.detection``) and
    updates the tracker with the robot's pose (``twin.perception.tracking``); at a policy step the
    NavState comes from that pose and the confirmed tracks (``twin.perception.estimate``). The pose is
    the wheel odometry, or, when ``config.localizing`` (LiDAR in a walled arena with localisation on),
    the odometry corrected by scan matching against the arena's walls
    (``twin.perception.localization``, started at the scenario's start pose, known to the robot, and
    fed the warm-up scans too). Ground truth enters only the perception metrics
    (``twin.perception.metrics``), timed apart from the stack.
    """

    name = "lidar"

    def __init__(self, config: LoopConfig):
        from twin.perception.detection import DetectorConfig
        from twin.perception.estimate import EstimatorConfig
        from twin.perception.tracking import Tracker
        from twin.sensors.lidar import LidarConfig

        self.config = config
        self.lidar_config = LidarConfig(rate_hz=config.perception_rate_hz)
        self.lidar_config.check_physics_step(config.dt_s)
        self.detector_config = DetectorConfig(look=config.pedestrian_look)
        self.estimator_config = EstimatorConfig(max_humans=config.max_humans, v_pref_m_s=config.rules.v_pref_mps)
        self.tracker = Tracker(config.tracker)
        self.lidar = None
        self.metrics_s = 0.0
        self.lidar_s = 0.0
        #: Wall-clock seconds in the localiser (part of the perception time) and its updates, since the last read.
        self.localization_s = 0.0
        self.localization_updates = 0
        self.localizer = None
        if config.localizing:
            from twin.perception.localization import Localizer, WallMap

            self.localizer = Localizer(WallMap.from_arena(config.arena), config.localizer)
        self.localized_pose_world = None

    def reset(self, world, scenario: Scenario, first, seed: int) -> None:
        from twin.perception.metrics import PerceptionMetrics
        from twin.sensors.lidar import Lidar
        from twin.sensors.visibility import PedestrianVisibility

        self.scenario = scenario
        self.lidar = Lidar(world.model, world.data, self.lidar_config, rng=np.random.default_rng(seed))
        self.tracker.reset()
        self._metrics = PerceptionMetrics()
        self._metrics.new_episode()
        # The visible fraction of the world's own look (the body capsule, or the two legs at the scan height).
        self._visibility = PedestrianVisibility(world.model, world.data, self.lidar, world.config.scene.pedestrians,
                                                len(scenario.human_radius))
        self.tracks = self.tracker.tracks()
        self._scans = 0
        self.localization_status: dict[str, int] = {}
        if self.localizer is not None:
            # The start pose is the scenario's (the robot is placed there; odometry starts there too).
            self.localizer.reset(first.odometry_pose_world, first.odometry_pose_world)
            self.localized_pose_world = first.odometry_pose_world.copy()
        # Warm-up: the start scene (everyone standing, velocities zero) scanned before t = 0, fresh noise each.
        from twin.perception.detection import detect

        period = self.config.perception_period_s
        warmup = int(round(self.config.perception_warmup_s / period))
        for i in range(warmup):
            scan = self.lidar.scan()
            pose = self._localize(scan, first)
            detections = detect(scan, self.detector_config)
            self.tracks = self.tracker.update(detections, pose, (i - warmup) * period, scan)

    def _localize(self, scan, step) -> np.ndarray:
        """The pose of this scan: the localiser's (timed, status counted) or the odometry."""
        if self.localizer is None:
            return step.odometry_pose_world
        t0 = time.perf_counter()
        res = self.localizer.update(scan, step.odometry_pose_world, step.odometry_vel_robot)
        self.localization_s += time.perf_counter() - t0
        self.localization_updates += 1
        self.localization_status[res.status] = self.localization_status.get(res.status, 0) + 1
        self.localized_pose_world = res.pose_world
        return res.pose_world

    def command_pose(self, step) -> np.ndarray:
        """The pose the command path uses: the localised pose carried along the odometry since the last
        scan (the policy's velocity is in the localised world frame), or the odometry without a localiser."""
        if self.localizer is None:
            return step.odometry_pose_world
        return self.localizer.pose_now(step.odometry_pose_world)

    def sense(self, world, step) -> Perceived:
        from twin.perception.detection import detect

        t0 = time.perf_counter()
        scan = self.lidar.scan()
        t1 = time.perf_counter()
        pose = self._localize(scan, step)
        detections = detect(scan, self.detector_config)
        # The scan is the tracker's negative evidence: a coasting track whose place the beams see through is dropped.
        self.tracks = self.tracker.update(detections, pose, step.truth.time_s, scan)
        t2 = time.perf_counter()
        every = self.config.perception_metrics_every
        if every and self._scans % every == 0:
            self._score(step.truth, detections, self.tracks)
        self._scans += 1
        self.lidar_s += t1 - t0
        self.metrics_s += time.perf_counter() - t2
        return Perceived(scan=scan, detections=detections, tracks=self.tracks)

    def _score(self, truth, detections, tracks) -> None:
        from twin.geometry import goal_from_world

        n = self._visibility.n
        pose = truth.robot_pose_world
        gt_robot = goal_from_world(truth.human_pos_world - pose[:2], np.full(n, pose[2])) if n else np.zeros((0, 2))
        vis = self._visibility(pose, gt_robot) if n else np.zeros(0)
        self._metrics.add(dt_s=self.config.perception_period_s * self.config.perception_metrics_every,
                          det_pos_robot=detections.pos_robot,
                          gt_pos_robot=gt_robot, visible_fraction=vis, tracks=tracks,
                          gt_pos_world=truth.human_pos_world, gt_vel_world=truth.human_vel_world,
                          robot_pos_world=pose[:2])

    def navstate(self, step) -> NavState:
        from twin.perception.estimate import estimate_navstate

        pose = step.odometry_pose_world if self.localizer is None else self.localized_pose_world
        return estimate_navstate(pose, step.odometry_vel_robot, self.scenario.robot_goal,
                                 self.tracks, self.estimator_config)

    def metrics(self) -> dict:
        """Scalar metrics of the episode plus the raw counts and sums (so runs pool them exactly)."""
        out = {k: v for k, v in self._metrics.summary().items() if not isinstance(v, dict)}
        out["counts"] = dict(self._metrics.counts)
        out["sums"] = dict(self._metrics.sums)
        return out


def make_estimator(config: LoopConfig):
    """The state estimator `config.perception` asks for."""
    if config.perception == "ground-truth":
        return GroundTruthEstimator(config)
    return LidarEstimator(config)


# ------------------------------------------------------------------------------------------------ records


@dataclass(frozen=True, kw_only=True)
class TwinEpisodeRecord(EpisodeRecord):
    """The shared episode metrics plus the twin's own."""

    wheels: str
    perception: str
    latency_profile: str
    #: Share of policy steps whose closest robot-human surface distance was < 0.5 m.
    personal_space_share: float
    #: RMS jerk of the achieved velocity sampled at the policy rate, m/s^3.
    jerk_rms_m_s3: float
    #: RMS of |achieved - commanded| world-frame velocity over the perception ticks, m/s.
    velocity_tracking_rmse_m_s: float
    #: Latencies of the actions computed, s (one per action).
    latencies_s: tuple[float, ...]
    #: Actions whose latency exceeded the policy period.
    deadline_misses: int
    #: Policy steps at which no action started because the previous one was still being computed.
    skipped_policy_steps: int
    #: Simulated time of rover-pedestrian contact (physics), s.
    contact_time_s: float
    #: Odometry position error at the end of the episode, m.
    odometry_error_m: float
    #: Cause of a physics divergence ('' when none).
    physics_failure: str
    #: Perception metrics of the episode ({} with ground truth).
    perception_metrics: dict
    #: 'walls' when the stack localised against the arena's walls, else 'off' (defaults: records of
    #: run folders written before localisation existed still load).
    localization: str = "off"
    #: Localised position error at the end of the episode, m (nan without localisation).
    localization_error_m: float = math.nan
    #: Position error RMS and maximum over the episode's perception ticks (reset state included), m, and
    #: yaw error RMS, rad: the localised pose (nan without localisation) and the raw odometry.
    localization_rmse_m: float = math.nan
    localization_max_m: float = math.nan
    localization_yaw_rmse_rad: float = math.nan
    odometry_rmse_m: float = math.nan
    odometry_max_m: float = math.nan
    odometry_yaw_rmse_rad: float = math.nan
    #: Localiser updates per status (twin.perception.localization.STATUSES), warm-up scans included.
    localization_status: dict = field(default_factory=dict)

    @property
    def latency_mean_s(self) -> float:
        return float(np.mean(self.latencies_s)) if self.latencies_s else math.nan


def record_from_dict(d: dict) -> TwinEpisodeRecord:
    """A record back from its JSON form (run folders)."""
    names = {f.name for f in fields(TwinEpisodeRecord)}
    d = {k: v for k, v in d.items() if k in names}
    d["latencies_s"] = tuple(d.get("latencies_s", ()))
    for k in ("time_to_goal_s", "min_distance_m"):
        if d.get(k) is None:
            d[k] = math.nan
    return TwinEpisodeRecord(**d)


# ----------------------------------------------------------------------------------------------- the loop


def body_command(vel_world: np.ndarray, yaw_odom: float, yaw_ref: float, gain: float) -> Command:
    """World-frame velocity (2,) -> body-frame Command through the odometry heading, with yaw hold."""
    c, s = math.cos(yaw_odom), math.sin(yaw_odom)
    err = (yaw_odom - yaw_ref + math.pi) % (2.0 * math.pi) - math.pi
    return Command(vx=float(c * vel_world[0] + s * vel_world[1]), vy=float(-s * vel_world[0] + c * vel_world[1]),
                   wz=float(-gain * err))


@dataclass
class _Pending:
    activation_tick: int  # physics step at which the command takes effect
    vel_world: np.ndarray
    latency_s: float


def _copy(a: np.ndarray | None) -> np.ndarray | None:
    return None if a is None else np.array(a)


def _dispatch(observers: Sequence[Any], hook: str, arg: Any) -> None:
    for o in observers:
        fn = getattr(o, hook, None)
        if fn is not None:
            fn(arg)


class LoopTimers:
    """Wall-clock per stage, s, summed over episodes (for the benchmark's profile)."""

    def __init__(self) -> None:
        self.physics = self.lidar = self.perception = self.metrics = self.policy = self.total = 0.0
        self.localization = 0.0
        self.localization_updates = 0
        self.sim_s = 0.0

    def as_dict(self) -> dict:
        """Seconds per stage; perception excludes the LiDAR ray cast (lidar) and the ground-truth metrics and
        includes the localiser (``localization_s`` over ``localization_updates`` updates)."""
        return {"physics_s": self.physics, "lidar_s": self.lidar, "perception_s": self.perception,
                "metrics_s": self.metrics, "policy_s": self.policy, "total_s": self.total, "sim_s": self.sim_s,
                "localization_s": self.localization, "localization_updates": self.localization_updates}


class _PoseErrors:
    """Position and yaw error sums of one pose estimate against ground truth (evaluation only)."""

    def __init__(self) -> None:
        self.sq = self.yaw_sq = self.max = 0.0
        self.n = 0

    def add(self, est: np.ndarray, truth: np.ndarray) -> None:
        e = math.hypot(float(est[0] - truth[0]), float(est[1] - truth[1]))
        dyaw = (float(est[2] - truth[2]) + math.pi) % (2.0 * math.pi) - math.pi
        self.sq += e * e
        self.yaw_sq += dyaw * dyaw
        self.max = max(self.max, e)
        self.n += 1

    def rmse(self) -> float:
        return math.sqrt(self.sq / self.n) if self.n else math.nan

    def yaw_rmse(self) -> float:
        return math.sqrt(self.yaw_sq / self.n) if self.n else math.nan


def run_episode(
    world, policy, config: LoopConfig, *, seed: int, episode: int, observers: Sequence[Any] = (),
    estimator=None, timers: LoopTimers | None = None,
) -> TwinEpisodeRecord:
    """Run episode `episode` of `seed` in `world` (a TwinWorld built from ``config.world_config()``)."""
    t_wall = time.perf_counter()
    sc = episode_scenario(config.scenario, seed, episode)
    est = estimator if estimator is not None else make_estimator(config)
    rules = config.rules
    dt = config.dt_s
    k_tick = config.ticks_per_perception
    n_per_policy = config.perception_per_policy
    period = config.policy_period_s
    nfe = int(getattr(policy, "nfe", 0))
    pname = str(getattr(policy, "name", type(policy).__name__))
    want_frames = any(hasattr(o, "on_frame") for o in observers)

    out = world.reset(sc, seed=episode_key(seed, episode, STREAM_TWIN))
    est.reset(world, sc, out, episode_key(seed, episode, STREAM_PERCEPTION))
    _dispatch(observers, "on_episode_start", EpisodeStart(seed=seed, episode=episode, scenario=sc, config=config,
                                                          policy_name=pname, world=world))
    # The command path's heading: the odometry's, or the localised pose's when the stack localises (the policy's
    # velocity is then in the localised frame, and the yaw hold keeps the true heading rather than the odometry's).
    yaw_ref = float(est.command_pose(out)[2])
    odo_err, loc_err = _PoseErrors(), _PoseErrors()
    acc = EpisodeAccumulator(rules, 1)
    command = Command(vx=0.0, vy=0.0, wz=0.0)
    cmd_vel = np.zeros(2)
    pending: _Pending | None = None
    navstate: NavState | None = None
    latencies: list[float] = []
    misses = skipped = 0
    last_latency: float | None = None
    last_miss = False
    contact_ticks = 0
    track_sq, track_n = 0.0, 0
    step_vels = [out.truth.robot_vel_world[:2].copy()]
    ps_steps = 0
    tick = 0  # physics steps so far
    frame_i = 0
    outcome = ONGOING
    failure = ""
    ts = time.perf_counter()
    sensed = est.sense(world, out)
    if timers is not None:
        timers.perception += time.perf_counter() - ts
    odo_err.add(out.odometry_pose_world, out.truth.robot_pose_world)
    if est.localized_pose_world is not None:
        loc_err.add(est.localized_pose_world, out.truth.robot_pose_world)
    if want_frames:
        _dispatch(observers, "on_frame", LoopFrame(
            seed=seed, episode=episode, tick=0, time_s=out.truth.time_s, policy_step=0, truth=out.truth,
            odometry_pose_world=out.odometry_pose_world, localized_pose_world=_copy(est.localized_pose_world),
            scan=sensed.scan, detections=sensed.detections,
            tracks=sensed.tracks, achieved_vel_world=out.truth.robot_vel_world[:2].copy()))
    j = 0
    while True:
        issued = False
        if pending is None:
            ta = time.perf_counter()
            navstate = est.navstate(out)
            tb = time.perf_counter()
            vel = np.asarray(policy.act(navstate, generator=EpisodeNoise(seed, [episode], j)), np.float64)[0]
            measured = time.perf_counter() - tb
            if timers is not None:
                timers.perception += tb - ta
                timers.policy += measured
            lat = config.latency.draw(nfe, measured, seed, episode, j)
            delay = max(0, math.ceil(lat / dt - 1e-9))
            pending = _Pending(activation_tick=tick + delay, vel_world=vel, latency_s=lat)
            latencies.append(lat)
            last_latency, last_miss = lat, lat > period + 1e-12
            misses += int(last_miss)
            issued = True
        else:
            skipped += 1
        t_before = j * period
        # Ground truth at every perception tick of the step (start included): closest approach and path.
        robot_xy = [out.truth.robot_pose_world[:2]]
        human_xy = [out.truth.human_pos_world]
        for c in range(n_per_policy):
            end = tick + k_tick
            tp = time.perf_counter()
            if pending is not None and pending.activation_tick <= end:
                if pending.activation_tick > tick:
                    out = world.step(command, (pending.activation_tick - tick) * dt)
                    tick = pending.activation_tick
                command = body_command(pending.vel_world, float(est.command_pose(out)[2]), yaw_ref,
                                       config.heading_hold_gain_per_s)
                cmd_vel = pending.vel_world
                pending = None
                if end > tick:
                    out = world.step(command, (end - tick) * dt)
            else:
                out = world.step(command, k_tick * dt)
            tick = end
            tq = time.perf_counter()
            if timers is not None:
                timers.physics += tq - tp
            if out.failure is not None:
                failure = out.failure.cause
                break
            sensed = est.sense(world, out)
            if timers is not None:
                timers.perception += time.perf_counter() - tq
            truth = out.truth
            odo_err.add(out.odometry_pose_world, truth.robot_pose_world)
            if est.localized_pose_world is not None:
                loc_err.add(est.localized_pose_world, truth.robot_pose_world)
            robot_xy.append(truth.robot_pose_world[:2])
            human_xy.append(truth.human_pos_world)
            contact_ticks += any(ct.kind == "rover_pedestrian" for ct in out.contacts)
            err = truth.robot_vel_world[:2] - cmd_vel
            track_sq += float(err @ err)
            track_n += 1
            frame_i += 1
            if want_frames and c < n_per_policy - 1:
                _dispatch(observers, "on_frame", LoopFrame(
                    seed=seed, episode=episode, tick=frame_i, time_s=truth.time_s, policy_step=j, truth=truth,
                    odometry_pose_world=out.odometry_pose_world, localized_pose_world=_copy(est.localized_pose_world),
                    scan=sensed.scan, detections=sensed.detections,
                    tracks=sensed.tracks, navstate=navstate, action_issued=issued and c == 0, command=command,
                    command_vel_world=np.array(cmd_vel), achieved_vel_world=truth.robot_vel_world[:2].copy(),
                    latency_s=last_latency, deadline_miss=last_miss))
        if failure:
            outcome_name = "physics_failure"
            if want_frames:
                _dispatch(observers, "on_frame", LoopFrame(
                    seed=seed, episode=episode, tick=frame_i, time_s=out.truth.time_s, policy_step=j,
                    truth=out.truth, odometry_pose_world=out.odometry_pose_world, navstate=navstate,
                    command=command, command_vel_world=np.array(cmd_vel),
                    achieved_vel_world=out.truth.robot_vel_world[:2].copy(), latency_s=last_latency,
                    deadline_miss=last_miss, policy_step_end=True, outcome=outcome_name))
            break
        truth = out.truth
        rxy, hxy = np.asarray(robot_xy), np.asarray(human_xy)
        step_path = float(np.linalg.norm(np.diff(rxy, axis=0), axis=1).sum())
        dmin = math.inf
        if len(sc.human_radius):
            # CrowdNav's segment test on each perception interval (straight lines between 40 Hz samples).
            span = config.perception_period_s
            d = closest_approach(rxy[:-1], np.diff(rxy, axis=0) / span, hxy[:-1], np.diff(hxy, axis=0) / span,
                                 np.broadcast_to(sc.human_radius, hxy[:-1].shape[:2]), sc.robot_radius, span)
            dmin = float(d.min())
        goal_dist = float(np.linalg.norm(truth.robot_pose_world[:2] - sc.robot_goal))
        o, r, disc = step_outcome(rules, np.array([t_before]), np.array([dmin]), np.array([goal_dist]),
                                  sc.robot_radius)
        outcome = int(o[0])
        ps_steps += int(dmin < PERSONAL_SPACE_M)
        acc.add([0], r, disc, np.array([dmin]), np.array([step_path]), step_s=period)
        step_vels.append(truth.robot_vel_world[:2].copy())
        if want_frames:
            _dispatch(observers, "on_frame", LoopFrame(
                seed=seed, episode=episode, tick=frame_i, time_s=truth.time_s, policy_step=j, truth=truth,
                odometry_pose_world=out.odometry_pose_world, localized_pose_world=_copy(est.localized_pose_world),
                scan=sensed.scan, detections=sensed.detections,
                tracks=sensed.tracks, navstate=navstate, action_issued=issued and n_per_policy == 1,
                command=command, command_vel_world=np.array(cmd_vel),
                achieved_vel_world=truth.robot_vel_world[:2].copy(), latency_s=last_latency,
                deadline_miss=last_miss, policy_step_end=True, reward=float(r[0]),
                outcome=_OUTCOME_NAMES[outcome]))
        j += 1
        if outcome != ONGOING:
            break

    base = acc.record(0, outcome=outcome, episode_id=episode, seed=seed, scenario=config.scenario.kind,
                      num_humans=config.scenario.num_humans, robot_visible=config.robot_visible)
    v = np.asarray(step_vels)
    jerk = np.diff(v, n=2, axis=0) / period**2 if len(v) >= 3 else np.zeros((0, 2))
    truth = out.truth
    record = TwinEpisodeRecord(
        **asdict(base),
        wheels=config.wheels, perception=config.perception, latency_profile=config.latency.profile,
        personal_space_share=ps_steps / max(base.steps, 1),
        jerk_rms_m_s3=float(np.sqrt(np.mean(np.sum(jerk**2, axis=1)))) if len(jerk) else 0.0,
        velocity_tracking_rmse_m_s=math.sqrt(track_sq / max(track_n, 1)),
        latencies_s=tuple(float(x) for x in latencies), deadline_misses=misses, skipped_policy_steps=skipped,
        contact_time_s=contact_ticks * config.perception_period_s,
        odometry_error_m=float(np.linalg.norm(out.odometry_pose_world[:2] - truth.robot_pose_world[:2])),
        physics_failure=failure, perception_metrics=est.metrics(),
        localization="walls" if est.localized_pose_world is not None else "off",
        localization_error_m=(float(np.linalg.norm(est.localized_pose_world[:2] - truth.robot_pose_world[:2]))
                              if est.localized_pose_world is not None else math.nan),
        localization_rmse_m=loc_err.rmse(), localization_max_m=loc_err.max if loc_err.n else math.nan,
        localization_yaw_rmse_rad=loc_err.yaw_rmse(),
        odometry_rmse_m=odo_err.rmse(), odometry_max_m=odo_err.max, odometry_yaw_rmse_rad=odo_err.yaw_rmse(),
        localization_status=dict(getattr(est, "localization_status", {})),
    )
    if timers is not None:
        timers.total += time.perf_counter() - t_wall
        timers.sim_s += truth.time_s
        # The estimator's own split of its sensing time: the ray cast and the metrics are not perception.
        lidar_s, metrics_s = getattr(est, "lidar_s", 0.0), getattr(est, "metrics_s", 0.0)
        timers.lidar += lidar_s
        timers.metrics += metrics_s
        timers.perception -= lidar_s + metrics_s
        timers.localization += getattr(est, "localization_s", 0.0)
        timers.localization_updates += getattr(est, "localization_updates", 0)
        if hasattr(est, "lidar_s"):
            est.lidar_s = est.metrics_s = 0.0
        if hasattr(est, "localization_s"):
            est.localization_s, est.localization_updates = 0.0, 0
    _dispatch(observers, "on_episode_end", record)
    return record


def make_world(config: LoopConfig):
    """The TwinWorld for `config` (compiles a scene per crowd size on first use)."""
    from twin.world.twin_world import TwinWorld

    return TwinWorld(config.world_config())


def with_humans(config: LoopConfig, humans: int) -> LoopConfig:
    return replace(config, scenario=replace(config.scenario, num_humans=humans))


# ------------------------------------------------------------------------------------------ validation runs


def summarize_twin(records: Sequence[TwinEpisodeRecord], policy_period_s: float) -> dict:
    """``twin eval``'s summary keys (twin.eval.stats.summarize) plus the twin's own, each {"mean", "ci95", "n"}.

    Latency statistics pool every action of every episode; the deadline-miss rate is per action.
    """
    from twin.eval.stats import mean_ci, proportion_ci, summarize

    out = summarize(records)
    lat = np.array([x for r in records for x in r.latencies_s], dtype=np.float64)
    actions = int(lat.size)
    misses = sum(r.deadline_misses for r in records)
    out.update({
        "personal_space_share": mean_ci([r.personal_space_share for r in records]),
        "jerk_rms_m_s3": mean_ci([r.jerk_rms_m_s3 for r in records]),
        "velocity_tracking_rmse_m_s": mean_ci([r.velocity_tracking_rmse_m_s for r in records]),
        "latency_mean_s": mean_ci(lat.tolist()),
        "latency_p99_s": float(np.quantile(lat, 0.99)) if actions else float("nan"),
        "latency_max_s": float(lat.max()) if actions else float("nan"),
        "actions": actions,
        "deadline_miss_rate": proportion_ci(misses, actions),
        "deadline_misses": int(misses),
        "deadline_s": float(policy_period_s),
        "skipped_policy_steps": int(sum(r.skipped_policy_steps for r in records)),
        "contact_time_s": mean_ci([r.contact_time_s for r in records]),
        "odometry_error_m": mean_ci([r.odometry_error_m for r in records]),
        "odometry_rmse_m": mean_ci([r.odometry_rmse_m for r in records]),
        "odometry_max_m": mean_ci([r.odometry_max_m for r in records]),
        "physics_failures": int(sum(bool(r.physics_failure) for r in records)),
    })
    loc = [r for r in records if r.localization != "off"]
    if loc:
        status: dict[str, int] = {}
        for r in loc:
            for k, v in r.localization_status.items():
                status[k] = status.get(k, 0) + int(v)
        updates = sum(status.values())
        out["localization"] = {
            "episodes": len(loc),
            "final_error_m": mean_ci([r.localization_error_m for r in loc]),
            "rmse_m": mean_ci([r.localization_rmse_m for r in loc]),
            "max_m": mean_ci([r.localization_max_m for r in loc]),
            "yaw_rmse_rad": mean_ci([r.localization_yaw_rmse_rad for r in loc]),
            "max_over_episodes_m": float(np.nanmax([r.localization_max_m for r in loc])),
            "status_share": {k: v / max(updates, 1) for k, v in sorted(status.items())},
            "updates": updates,
        }
    keys = sorted({k for r in records for k, v in r.perception_metrics.items() if not isinstance(v, dict)})
    if keys:
        from twin.perception.metrics import PerceptionMetrics

        # Per-episode means with intervals, and the pooled ratios (sums over every scan of the run).
        out["perception"] = {k: mean_ci([float(r.perception_metrics[k]) for r in records
                                         if r.perception_metrics.get(k) is not None]) for k in keys}
        pooled = PerceptionMetrics()
        for r in records:
            for k, v in r.perception_metrics.get("counts", {}).items():
                pooled.counts[k] += v
            for k, v in r.perception_metrics.get("sums", {}).items():
                pooled.sums[k] += v
        out["perception_pooled"] = {k: v for k, v in pooled.summary().items() if not isinstance(v, dict)}
    return out


@dataclass
class ValidationResult:
    records: list[TwinEpisodeRecord]
    summary: dict
    timers: LoopTimers
    episodes_run: int


def check_scenes(config: LoopConfig, seed: int, episode_ids: Sequence[int]) -> None:
    """Place every episode's crowd up front, so an impossible crowd fails before any simulation."""
    for k in episode_ids:
        episode_scenario(config.scenario, seed, int(k))


def validate(
    policy, config: LoopConfig, *, episodes: int, seed: int, folder=None, progress: bool = True,
    observers: Sequence[Any] = (), description: str | None = None, estimator=None,
) -> ValidationResult:
    """Run episodes 0..episodes-1 of `seed` through the closed loop; with a run `folder`
    (twin.eval.run_folder) only the missing ones, each appended as it finishes, then the summary."""
    from twin.noise import check_seed

    seed = check_seed(seed)
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    done = set() if folder is None else set(folder.done)
    todo = [k for k in range(episodes) if k not in done]
    check_scenes(config, seed, todo)
    world = make_world(config)
    timers = LoopTimers()
    new: list[TwinEpisodeRecord] = []
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    prog = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                    TextColumn("{task.fields[status]}"), disable=not progress)
    with prog:
        label = description or f"{getattr(policy, 'name', 'policy')} {config.scenario.kind} {config.wheels}"
        task = prog.add_task(label, total=episodes, completed=episodes - len(todo), status="")
        for k in todo:
            rec = run_episode(world, policy, config, seed=seed, episode=k, observers=observers,
                              estimator=estimator, timers=timers)
            new.append(rec)
            if folder is not None:
                folder.append([rec])
            ok = sum(r.success for r in new)
            rtf = timers.sim_s / max(timers.total, 1e-9)
            prog.update(task, advance=1, status=f"success {ok}/{len(new)}  {rtf:.0f}x real time")
    if folder is None:
        records = new
    else:
        records = [record_from_dict(d) for d in folder.sorted_records()]
        if [r.episode_id for r in records] != list(range(episodes)):
            raise RuntimeError(f"run folder {folder.path} holds episodes other than 0..{episodes - 1}")
    records.sort(key=lambda r: r.episode_id)
    return ValidationResult(records=records, summary=summarize_twin(records, config.policy_period_s),
                            timers=timers, episodes_run=len(todo))
