"""The twin world: tracking after calibration, odometry drift, determinism, pedestrians, contacts, failures."""

from dataclasses import replace

import numpy as np
import pytest

from twin.contracts import Command
from twin.crowd.scenarios import Scenario, ScenarioConfig, sample_scenario
from twin.rover.encoders import EncoderConfig
from twin.world.calibration import TRACKING_COMMANDS, empty_scenario, steady_velocity, tracking_error
from twin.world.maneuvers import drive_square
from twin.world.scene import SceneConfig
from twin.world.twin_world import TwinWorld, TwinWorldConfig, calibrated_wheel_radius


def config(wheels="rollers", **kw):
    return TwinWorldConfig(scene=SceneConfig(wheels=wheels), **kw)


@pytest.mark.parametrize("wheels", ["rollers", "fast"])
@pytest.mark.parametrize("name", list(TRACKING_COMMANDS))
def test_velocity_tracking_within_5_percent_after_calibration(wheels, name):
    assert calibrated_wheel_radius(wheels, 10) is not None, "run scripts/bench_twin.py --calibrate"
    world = TwinWorld(config(wheels))
    command = TRACKING_COMMANDS[name]
    measured = steady_velocity(world, command, settle_s=0.6, measure_s=0.6)
    assert tracking_error(measured, command) < 0.05, (measured, command)


def test_odometry_drift_on_10_m_square_is_bounded():
    report = drive_square(TwinWorld(config(encoder=EncoderConfig(count_noise_std=2.0))), side_m=2.5)
    print("odometry drift", report.as_dict())
    assert report.path_length_m == 10.0
    assert report.truth_closure_error_m < 0.05  # the path itself closed
    # Rollers, encoder seeds 0-7: 2.0-13.9 cm (median 3.8 cm; this seed 0: 7.6 cm) and 0.003-0.062 rad:
    # wheels fighting over the roller ripple slip, which no encoder sees; the spread depends on roller
    # phases. Bound just above the worst seed, 1.5% of the path (was 0.3 m, 8x the README's median).
    assert report.final_position_error_m < 0.15
    assert report.final_yaw_error_rad < 0.1


def crowd_scenario(n=5, seed=0):
    return sample_scenario(ScenarioConfig(kind="circle", num_humans=n), np.random.default_rng(seed))


def rollout(world, scenario, seed, steps=60, command=Command(vx=0.6, vy=0.1, wz=0.2)):
    world.reset(scenario, seed=seed)
    poses, humans, odo = [], [], []
    for _ in range(steps):
        out = world.step(command)
        assert out.failure is None, out.failure
        poses.append(out.truth.robot_pose_world)
        humans.append(out.truth.human_pos_world)
        odo.append(out.odometry_pose_world)
    return np.array(poses), np.array(humans), np.array(odo)


def test_same_seed_gives_identical_trajectories():
    cfg = config(encoder=EncoderConfig(count_noise_std=3.0))
    scenario = crowd_scenario()
    a = rollout(TwinWorld(cfg), scenario, seed=7)
    b = rollout(TwinWorld(cfg), scenario, seed=7)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    # Reset of the same world reproduces too, and another seed changes the noisy encoders.
    world = TwinWorld(cfg)
    rollout(world, scenario, seed=1)
    np.testing.assert_array_equal(rollout(world, scenario, seed=7)[0], a[0])
    assert not np.array_equal(rollout(world, scenario, seed=8)[2], a[2])


def test_ground_truth_is_a_copy():
    world = TwinWorld(config())
    out = world.reset(crowd_scenario(), seed=0)
    for value in out.truth.__dict__.values():
        if isinstance(value, np.ndarray):
            for buf in (world.data.qpos, world.data.qvel, world.data.ctrl, world.data.actuator_velocity):
                assert not np.shares_memory(value, buf)
    out.truth.robot_pose_world[:] = 99.0
    out.truth.human_pos_world[:] = 99.0
    assert np.all(world.ground_truth().robot_pose_world[:2] != 99.0)
    assert np.all(world.ground_truth().human_pos_world != 99.0)


def test_pedestrians_move_with_real_velocities_toward_their_goals():
    scenario = crowd_scenario(n=5)
    world = TwinWorld(config())
    world.reset(scenario, seed=0)
    start_dist = np.linalg.norm(scenario.human_goal - scenario.human_start, axis=1)
    for _ in range(200):  # 2 s
        out = world.step(Command(vx=0.0, vy=0.0))
    speeds = np.linalg.norm(out.truth.human_vel_world, axis=1)
    assert np.all(speeds > 0.3) and np.all(speeds < 1.05)  # joint velocities, not mocap zeros
    dist = np.linalg.norm(scenario.human_goal - out.truth.human_pos_world, axis=1)
    assert np.all(dist < start_dist - 1.0)


def head_on(robot_visible):
    """One pedestrian walking straight at a rover that stands still."""
    scenario = Scenario(
        robot_start=np.zeros(2), robot_goal=np.array([0.0, 5.0]), robot_radius=0.3,
        human_start=np.array([[3.0, 0.0]]), human_goal=np.array([-3.0, 0.0]), human_radius=np.array([0.3]),
    )
    world = TwinWorld(config(robot_visible=robot_visible))
    world.reset(scenario, seed=0)
    contacts, closest = [], np.inf
    for _ in range(400):
        out = world.step(Command(vx=0.0, vy=0.0))
        contacts += [c for c in out.contacts if c.kind == "rover_pedestrian"]
        closest = min(closest, float(np.linalg.norm(out.truth.human_pos_world[0] - out.truth.robot_pose_world[:2])))
    return contacts, closest, out


def test_invisible_robot_is_hit_and_contact_is_physical():
    contacts, closest, out = head_on(robot_visible=False)
    assert contacts, "the pedestrian walked through the rover"
    assert max(c.normal_force_n for c in contacts) > 1.0
    assert contacts[0].pedestrian == 0
    assert closest < 0.6  # overlap of the 0.3 m ORCA discs: only a physical contact stops it
    # The push moved the rover.
    assert np.linalg.norm(out.truth.robot_pose_world[:2]) > 0.01


def test_visible_robot_is_avoided():
    contacts, closest, _ = head_on(robot_visible=True)
    assert not contacts
    assert closest > 0.6


def test_divergence_is_an_episode_failure_not_a_crash():
    world = TwinWorld(config())
    world.reset(crowd_scenario(n=2), seed=0)
    world.step(Command(vx=0.3, vy=0.0))
    world.data.qvel[0] = np.nan
    out = world.step(Command(vx=0.3, vy=0.0))
    assert out.failure is not None
    assert "mjWARN_BADQVEL" in out.failure.cause or "non-finite" in out.failure.cause
    assert np.all(np.isfinite(out.truth.robot_pose_world))  # the last trustworthy state
    again = world.step(Command(vx=0.3, vy=0.0))
    assert again.failure == out.failure
    world.reset(crowd_scenario(n=2), seed=0)
    assert world.step(Command(vx=0.3, vy=0.0)).failure is None


def test_mujoco_warning_is_reported_with_its_name():
    world = TwinWorld(config())
    world.reset(empty_scenario(), seed=0)
    world.data.qvel[:] = 1e30  # MuJoCo resets the state itself and only raises a warning counter
    out = world.step(Command(vx=0.0, vy=0.0))
    assert out.failure is not None and "mjWARN_BADQVEL" in out.failure.cause


def test_config_validation_names_field():
    with pytest.raises(ValueError, match="step_s"):
        TwinWorldConfig(step_s=0.0035)  # 1.4 physics steps
    with pytest.raises(ValueError, match="crowd_step_s"):
        TwinWorldConfig(crowd_step_s=0.001)
    with pytest.raises(ValueError, match="wheels"):
        SceneConfig(wheels="tracks")
    with pytest.raises(ValueError, match="step_s"):
        world = TwinWorld(config())
        world.reset(empty_scenario(), seed=0)
        world.step(Command(vx=0.0, vy=0.0), duration_s=0.003)


@pytest.mark.parametrize("wheels", ["rollers", "fast"])
def test_default_physics_step_divides_the_sensor_and_policy_periods(wheels):
    # 40 Hz LiDAR (25 ms), the default step call (10 ms), crowd and policy (0.25 s)
    for period in (0.025, 0.01, 0.25):
        assert TwinWorldConfig(scene=SceneConfig(wheels=wheels), step_s=period).substeps >= 1
    assert SceneConfig(wheels=wheels, physics_dt_s=0.002).physics_dt_s == 0.002  # still configurable


def test_walls_stop_the_rover():
    from twin.world.scene import ArenaConfig

    cfg = TwinWorldConfig(scene=SceneConfig(arena=ArenaConfig(half_size_m=1.0, walls=True)))
    world = TwinWorld(cfg)
    world.reset(empty_scenario(), seed=0)
    kinds = set()
    for _ in range(300):
        out = world.step(Command(vx=0.8, vy=0.0))
        kinds |= {c.kind for c in out.contacts}
    assert "rover_wall" in kinds
    assert out.truth.robot_pose_world[0] < 1.0


def test_steps_report_physics_time():
    world = TwinWorld(replace(config(), step_s=0.01))
    world.reset(empty_scenario(), seed=0)
    out = world.step(Command(vx=0.1, vy=0.0), duration_s=0.05)
    assert out.truth.time_s == pytest.approx(0.05)


@pytest.mark.heavy
@pytest.mark.parametrize("num_rollers", list(range(8, 21)))
def test_every_roller_count_tracks_after_calibration(num_rollers):
    from twin.world.calibration import calibrate, tracking_errors

    cfg = TwinWorldConfig(scene=SceneConfig(num_rollers=num_rollers))
    radius, lever = calibrate(cfg)
    errors = tracking_errors(replace(cfg, wheel_radius_m=radius, yaw_lever_m=lever))
    assert max(errors.values()) < 0.05, errors


def test_compiled_and_python_physics_loops_agree():
    scenario = crowd_scenario(n=3)
    cfg = config(encoder=EncoderConfig(count_noise_std=1.0))
    compiled = rollout(TwinWorld(cfg), scenario, seed=4, steps=30)
    python = rollout(TwinWorld(replace(cfg, compiled_loop=False)), scenario, seed=4, steps=30)
    for a, b in zip(compiled, python, strict=True):
        np.testing.assert_array_equal(a, b)
