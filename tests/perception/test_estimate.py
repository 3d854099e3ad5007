"""The perception NavState: equals the ground-truth one without noise or occlusion; the switch; the import rule."""

import subprocess
import sys

import numpy as np
import pytest

from twin.contracts import Command, Tracks
from twin.crowd.scenarios import Scenario
from twin.navstate import build_navstate
from twin.perception.detection import detect
from twin.perception.estimate import (
    EstimatorConfig,
    GroundTruthState,
    NavStateEstimator,
    estimate_navstate,
    truth_navstate,
)
from twin.perception.tracking import Tracker
from twin.sensors.lidar import Lidar, LidarConfig, LidarNoise
from twin.world.scene import SceneConfig
from twin.world.twin_world import TwinWorld, TwinWorldConfig

#: Stated tolerance of the noise-free, unoccluded comparison.
POS_TOL_M = 0.03
VEL_TOL_M_S = 0.1


def tracks_of(pos, vel, confirmed):
    k = len(pos)
    return Tracks(stamp=0.0, ids=np.arange(k), pos_world=np.asarray(pos, float).reshape(-1, 2),
                  vel_world=np.asarray(vel, float).reshape(-1, 2),
                  cov=np.tile(np.eye(4), (k, 1, 1)), confirmed=np.asarray(confirmed), age_s=np.ones(k),
                  coast_s=np.zeros(k))


def test_noise_free_unoccluded_perception_navstate_equals_ground_truth():
    # Three pedestrians walking past the standing rover on separate, unoccluded lines.
    start = np.array([[2.0, -3.0], [-2.5, 2.0], [4.0, 2.5]])
    goal = np.array([[2.0, 6.0], [3.0, 2.0], [4.0, -6.0]])
    world = TwinWorld(TwinWorldConfig(scene=SceneConfig(wheels="fast"), step_s=0.025, robot_visible=False))
    step = world.reset(Scenario(robot_start=np.zeros(2), robot_goal=np.array([0.0, 8.0]), robot_radius=0.3,
                                human_start=start, human_goal=goal, human_radius=np.full(3, 0.3)), seed=0)
    lidar = Lidar(world.model, world.data, LidarConfig(noise=LidarNoise.off()), rng=np.random.default_rng(0))
    tracker = Tracker()
    config = EstimatorConfig(max_humans=5)
    for _ in range(100):  # 2.5 s
        step = world.step(Command(vx=0.0, vy=0.0))
        scan = lidar.scan()
        tracks = tracker.update(detect(scan), step.odometry_pose_world, step.truth.time_s, scan)
    est = estimate_navstate(step.odometry_pose_world, step.odometry_vel_robot, np.array([0.0, 8.0]), tracks, config)
    truth = step.truth
    ref = truth_navstate(GroundTruthState(robot_pose_world=truth.robot_pose_world,
                                          robot_vel_world=truth.robot_vel_world,
                                          human_pos_world=truth.human_pos_world,
                                          human_vel_world=truth.human_vel_world), np.array([0.0, 8.0]), config)
    assert est.human_mask.sum() == ref.human_mask.sum() == 3
    assert est.goal_dist == pytest.approx(ref.goal_dist, abs=1e-3)
    assert np.allclose(est.robot_vel, ref.robot_vel, atol=0.02)
    assert est.goal_heading == pytest.approx(ref.goal_heading, abs=1e-3)
    # Slots come in track order: pair each true human with its nearest estimate.
    for j in range(3):
        i = np.argmin(np.linalg.norm(est.human_pos[0, :3] - ref.human_pos[0, j], axis=1))
        assert np.linalg.norm(est.human_pos[0, i] - ref.human_pos[0, j]) < POS_TOL_M
        assert np.linalg.norm(est.human_vel[0, i] - ref.human_vel[0, j]) < VEL_TOL_M_S
    assert np.allclose(est.human_radius[0, :3], 0.3)


def test_only_confirmed_tracks_enter_and_the_nearest_are_kept():
    tracks = tracks_of([[1.0, 0.0], [5.0, 0.0], [2.0, 0.0], [3.0, 0.0]], np.zeros((4, 2)), [True, True, False, True])
    state = estimate_navstate(np.zeros(3), np.zeros(3), np.array([10.0, 0.0]), tracks, EstimatorConfig(max_humans=2))
    assert state.human_mask.tolist() == [[True, True]]
    assert sorted(state.human_pos[0, :, 0].tolist()) == [1.0, 3.0]
    empty = estimate_navstate(np.zeros(3), np.zeros(3), np.array([10.0, 0.0]), tracks_of([], np.zeros((0, 2)), []),
                              EstimatorConfig(max_humans=4))
    assert empty.max_humans == 4 and not empty.human_mask.any()


def test_robot_velocity_is_turned_into_the_world_frame():
    # Facing +y, driving forward at 0.5 m/s toward a goal straight ahead: goal-frame velocity (0.5, 0).
    state = estimate_navstate(np.array([0.0, 0.0, np.pi / 2]), np.array([0.5, 0.0, 0.0]), np.array([0.0, 4.0]),
                              tracks_of([], np.zeros((0, 2)), []))
    assert np.allclose(state.robot_vel, [[0.5, 0.0]], atol=1e-6)


def test_ground_truth_switch():
    truth = GroundTruthState(robot_pose_world=np.array([0.0, -4.0, 1.0]), robot_vel_world=np.array([0.1, 0.9, 0.0]),
                             human_pos_world=np.array([[1.0, 0.0], [-1.0, 1.0]]),
                             human_vel_world=np.array([[0.0, -1.0], [0.5, 0.0]]))
    goal = np.array([0.0, 4.0])
    est = NavStateEstimator(EstimatorConfig(source="ground_truth"))
    got = est.navstate(np.zeros(3), np.zeros(3), goal, ground_truth=truth)
    want = build_navstate(truth.robot_pose_world[:2], truth.robot_vel_world[:2], goal, truth.human_pos_world,
                          truth.human_vel_world, np.full(2, 0.3), v_pref=1.0, robot_radius=0.3)
    for name in ("goal_dist", "robot_vel", "human_pos", "human_vel", "human_mask"):
        assert np.array_equal(getattr(got, name), getattr(want, name)), name
    with pytest.raises(ValueError, match="ground_truth="):
        est.navstate(np.zeros(3), np.zeros(3), goal)
    with pytest.raises(ValueError, match="tracks="):
        NavStateEstimator().navstate(np.zeros(3), np.zeros(3), goal, ground_truth=truth)
    with pytest.raises(ValueError, match="source"):
        EstimatorConfig(source="oracle")


def test_perception_never_imports_mujoco_or_the_world():
    code = ("import sys, twin.perception.detection, twin.perception.tracking, twin.perception.estimate, "
            "twin.perception.metrics; bad = [m for m in sys.modules if m == 'mujoco' or m.startswith('twin.world') "
            "or m.startswith('policies')]; assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True)
