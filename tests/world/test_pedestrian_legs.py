"""Pedestrian looks: the default body look is untouched; the legs look hides the capsule from the LiDAR and
shows two walking legs that follow the walking direction, with the physics unchanged."""

import math

import mujoco
import numpy as np
import pytest

from twin.contracts import Command
from twin.crowd.scenarios import Scenario
from twin.sensors.ray_scene import ray_visible_geoms
from twin.world.layers import GROUP_LIDAR_HIDDEN, LIDAR_GEOMGROUP
from twin.world.pedestrians import PedestrianConfig, leg_geom_ids, leg_points_at_height, leg_poses
from twin.world.scene import SceneConfig, compile_scene
from twin.world.twin_world import TwinWorld, TwinWorldConfig

LEGS = PedestrianConfig(look="legs")


def world(look: str, starts, goals, wheels="fast") -> TwinWorld:
    w = TwinWorld(TwinWorldConfig(scene=SceneConfig(wheels=wheels, pedestrians=PedestrianConfig(look=look)),
                                  initial_yaw=0.0))
    starts, goals = np.asarray(starts, float).reshape(-1, 2), np.asarray(goals, float).reshape(-1, 2)
    w.reset(Scenario(robot_start=np.zeros(2), robot_goal=np.array([5.0, 0.0]), robot_radius=0.3,
                     human_start=starts, human_goal=goals, human_radius=np.full(len(starts), 0.3)), seed=0)
    return w


def leg_state(w: TwinWorld):
    """(N, 2, 3) leg geom centres, (N, 2, 3) their axes (up the leg), (N, 2, 2) hips (x, y)."""
    ids = leg_geom_ids(w.model, len(w.ground_truth().human_pos_world))
    xmat = w.data.geom_xmat[ids]
    return w.data.geom_xpos[ids], xmat[..., [2, 5, 8]], w.data.mocap_pos.reshape(-1, 2, 3)[..., :2]


def test_body_look_is_the_default_and_adds_nothing():
    assert PedestrianConfig().look == "body"
    m = compile_scene(SceneConfig(num_pedestrians=3))
    assert m.nmocap == 0 and not any("_leg_" in m.geom(g).name for g in range(m.ngeom))
    assert not np.any(m.geom_group == GROUP_LIDAR_HIDDEN)
    explicit = compile_scene(SceneConfig(num_pedestrians=3, pedestrians=PedestrianConfig(look="body")))
    assert m.ngeom == explicit.ngeom and np.array_equal(m.geom_group, explicit.geom_group)


def test_legs_are_lidar_visible_and_never_collide_while_the_capsule_collides_unseen():
    m = compile_scene(SceneConfig(wheels="fast", num_pedestrians=3, pedestrians=LEGS))
    legs = leg_geom_ids(m, 3)
    assert m.nmocap == 6 and legs.shape == (3, 2)
    visible = set(ray_visible_geoms(m, LIDAR_GEOMGROUP).tolist())
    for i in range(3):
        body = m.geom(f"pedestrian_{i:02d}_geom").id
        assert body not in visible and m.geom_group[body] == GROUP_LIDAR_HIDDEN
        assert m.geom_contype[body] != 0  # still the collision capsule
        for g in legs[i]:
            assert g in visible
            assert m.geom_contype[g] == 0 and m.geom_conaffinity[g] == 0
            assert m.geom_size[g][0] == pytest.approx(LEGS.leg_radius_m)


def test_the_physics_is_the_same_in_both_looks():
    starts, goals = [[3.0, 0.5], [-2.0, 2.0], [1.0, -3.0]], [[-3.0, 0.0], [2.0, -2.0], [0.0, 3.0]]
    a, b = world("body", starts, goals), world("legs", starts, goals)
    for _ in range(60):
        sa, sb = a.step(Command(vx=0.4, vy=0.1, wz=0.2)), b.step(Command(vx=0.4, vy=0.1, wz=0.2))
    np.testing.assert_array_equal(a.data.qpos, b.data.qpos)
    np.testing.assert_array_equal(sa.truth.human_vel_world, sb.truth.human_vel_world)


def test_written_leg_poses_equal_what_mujoco_computes_from_the_mocap_bodies():
    w = world("legs", [[3.0, 0.5], [-2.0, 2.0]], [[-3.0, 0.0], [2.0, -2.0]])
    for _ in range(50):
        w.step(Command(vx=0.0, vy=0.0))
    ids = leg_geom_ids(w.model, 2).ravel()
    xpos, xmat = w.data.geom_xpos[ids].copy(), w.data.geom_xmat[ids].copy()
    mujoco.mj_kinematics(w.model, w.data)
    np.testing.assert_allclose(xpos, w.data.geom_xpos[ids], atol=1e-12)
    np.testing.assert_allclose(xmat, w.data.geom_xmat[ids], atol=1e-12)


def test_at_rest_the_feet_stand_side_by_side_across_the_walking_direction():
    w = world("legs", [[2.0, 1.0]], [[2.0, 5.0]])  # facing +y, not moving yet
    centre, axis, hips = leg_state(w)
    np.testing.assert_allclose(axis[..., 2], 1.0)  # vertical: amplitude 0
    np.testing.assert_allclose(hips[0], [[2.0 - LEGS.leg_lateral_m, 1.0], [2.0 + LEGS.leg_lateral_m, 1.0]],
                               atol=1e-9)  # left of +y is -x


def test_walking_legs_swing_in_antiphase_along_the_velocity():
    w = world("legs", [[-3.0, -3.0]], [[3.0, 3.0]])
    tilts, speeds = [], []
    for _ in range(300):
        step = w.step(Command(vx=0.0, vy=0.0))
        v = step.truth.human_vel_world[0]
        centre, axis, hips = leg_state(w)
        if np.linalg.norm(v) > 0.5:
            d = v / np.linalg.norm(v)
            lateral = np.array([-d[1], d[0]])
            # Hips across the walking direction, legs tilted only along it.
            np.testing.assert_allclose((hips[0, 0] - hips[0, 1]) @ d, 0.0, atol=0.02)
            assert (hips[0, 0] - hips[0, 1]) @ lateral == pytest.approx(2 * LEGS.leg_lateral_m, abs=0.005)
            np.testing.assert_allclose(axis[0, :, :2] @ lateral, 0.0, atol=0.03)
            fore = -(axis[0, :, :2] @ d)  # > 0: the foot ahead of the hip
            tilts.append(fore)
            speeds.append(np.linalg.norm(v))
    tilts = np.array(tilts)
    assert len(tilts) > 100
    np.testing.assert_allclose(tilts[:, 0], -tilts[:, 1], atol=1e-9)  # antiphase
    swing = np.arcsin(np.abs(tilts[:, 0])).max()
    expected = math.asin(LEGS.stride_m(float(np.max(speeds))) / 4 / LEGS.leg_length_m)
    assert 0.8 * expected < swing <= expected + 1e-6
    assert np.any(np.diff(np.sign(tilts[:, 0])) != 0)  # the legs cross


def test_amplitude_and_cadence_grow_with_speed_and_vanish_at_rest():
    def swing(speed, seconds=2.0, dt=0.01):
        n = 1
        heading, phase = np.zeros(n), np.zeros(n)
        mp, mq = np.zeros((n, 2, 3)), np.zeros((n, 2, 4))
        gx, gm = np.zeros((n, 2, 3)), np.zeros((n, 2, 9))
        crossings, top = 0, 0.0
        prev = 0.0
        for _ in range(int(seconds / dt)):
            leg_poses(np.zeros((n, 2)), np.array([[speed, 0.0]]), heading, phase, dt, 1.3, 1.4, 0.5, 0.05, 0.1, 0.9,
                      0.415, mp, mq, gx, gm)
            tilt = -gm[0, 0, 2]  # local z's x component, negated: the foot's forward lean
            crossings += int(prev * tilt < 0.0)
            prev = tilt
            top = max(top, abs(tilt))
        return top, crossings

    still, slow, fast = swing(0.0), swing(0.5), swing(1.3)
    assert still == (0.0, 0)
    assert 0.0 < slow[0] < fast[0] and slow[1] < fast[1]
    # 1.3 m/s: 1.4 m strides at 0.93 per second, the legs crossing twice per stride.
    assert fast[1] == pytest.approx(2 * 2.0 * 1.3 / 1.4, abs=1)
    assert fast[0] == pytest.approx(0.35 / 0.83, rel=1e-3)


def test_leg_points_at_height_follow_the_tilted_axis():
    w = world("legs", [[-3.0, 0.0]], [[3.0, 0.0]])
    for _ in range(120):
        w.step(Command(vx=0.0, vy=0.0))
    ids = leg_geom_ids(w.model, 1)
    pts = leg_points_at_height(w.data.geom_xpos[ids], w.data.geom_xmat[ids], 0.4)
    _, axis, hips = leg_state(w)
    for k in range(2):  # from the hip down the axis to z = 0.4
        t = (LEGS.leg_hip_height_m - 0.4) / axis[0, k, 2]
        np.testing.assert_allclose(pts[0, k], hips[0, k] - t * axis[0, k, :2], atol=1e-9)


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"look": "arms"}, "look"),
    ({"look": "legs", "leg_radius_m": -0.1}, "leg_radius_m"),
    ({"leg_hip_height_m": 2.0}, "leg_hip_height_m"),
    ({"leg_lateral_m": 0.25}, "leg_lateral_m"),
    ({"gait_stride_exponent": 2.0}, "gait_stride_exponent"),
    ({"leg_rgba": (1.0, 1.0, 1.0, 0.0)}, "leg_rgba"),
])
def test_bad_look_settings_are_clear_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        PedestrianConfig(**kwargs)
