"""The ray scene (the LiDAR's copy of the ray-visible geoms) gives the same scans as the full model."""

import math

import mujoco
import numpy as np
import pytest
from test_lidar import world_with

from twin.contracts import Command
from twin.sensors.lidar import Lidar, LidarConfig, LidarNoise, _beam_directions
from twin.sensors.ray_scene import RayScene, ray_visible_geoms
from twin.world.layers import LIDAR_GEOMGROUP, ROVER_GROUPS


@pytest.mark.parametrize("wheels", ["fast", "rollers"])
def test_scans_in_the_ray_scene_equal_scans_in_the_full_model_while_the_rover_turns_and_drives(wheels):
    rng = np.random.default_rng(3)
    world = world_with(rng.uniform(-6.0, 6.0, size=(12, 2)) + np.array([0.0, 8.0]), walls_half=9.0, wheels=wheels)
    fast = Lidar(world.model, world.data, LidarConfig(), rng=np.random.default_rng(5))
    full = Lidar(world.model, world.data, LidarConfig(ray_scene=False), rng=np.random.default_rng(5))
    assert fast._rays is not None and full._rays is None
    hits = 0
    for k in range(12):
        world.step(Command(vx=0.6, vy=0.2, wz=0.8 if k % 2 else -0.5))
        a, b = fast.scan(), full.scan()
        np.testing.assert_array_equal(fast.true_ranges, full.true_ranges)
        np.testing.assert_array_equal(fast.true_geom, full.true_geom)
        np.testing.assert_array_equal(a.ranges, b.ranges)
        hits += int(np.sum(fast.true_geom >= 0))
    assert hits > 1000  # pedestrians and walls were hit, not only empty space


def test_the_ray_scene_holds_only_what_a_lidar_ray_can_hit():
    world = world_with([[3.0, 1.0], [-2.0, 2.0]], walls_half=6.0)
    m = world.model
    ids = ray_visible_geoms(m, LIDAR_GEOMGROUP)
    assert len(ids) > 0 and not np.isin(m.geom_group[ids], ROVER_GROUPS).any()
    rover = np.isin(m.geom_group, ROVER_GROUPS)
    assert len(ids) == int(np.sum(~rover & (m.geom_rgba[:, 3] > 0)))
    scene = RayScene.build(m, LIDAR_GEOMGROUP)
    assert scene is RayScene.build(m, LIDAR_GEOMGROUP)  # cached per model
    np.testing.assert_array_equal(scene.model.geom_size, m.geom_size[ids])
    np.testing.assert_array_equal(scene.source_ids(np.array([-1, 0, len(ids) - 1])), [-1, ids[0], ids[-1]])


def test_a_scene_with_a_mesh_in_view_is_cast_in_the_full_model():
    xml = """<mujoco><asset><mesh name="tet" vertex="0 0 0 1 0 0 0 1 0 0 0 1"/></asset><worldbody>
             <geom type="plane" size="5 5 0.1"/><geom type="mesh" mesh="tet" pos="2 0 0"/></worldbody></mujoco>"""
    assert RayScene.build(mujoco.MjModel.from_xml_string(xml), LIDAR_GEOMGROUP) is None


def test_beam_directions_turn_each_beam_back_by_its_own_yaw():
    angles = np.linspace(-2.35, 2.35, 1081)
    c, s = math.cos(0.3), math.sin(0.3)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    step = 1.5 * 0.025 / 1440  # 1.5 rad/s
    vec = _beam_directions(np.cos(angles), np.sin(angles), rot, step)
    yaw = 0.3 + angles - step * (len(angles) - 1 - np.arange(len(angles)))
    np.testing.assert_allclose(vec, np.stack([np.cos(yaw), np.sin(yaw), np.zeros_like(yaw)], 1), atol=1e-12)


def _shapes_scene(tilt_deg: float, seed: int) -> mujoco.MjModel:
    """A sensor site tilted by `tilt_deg` above a floor, amid randomly placed and oriented geoms of every
    primitive type (lying capsules and cylinders, turned boxes, ellipsoids, spheres), some very close."""
    rng = np.random.default_rng(seed)
    parts = []
    for k in range(30):
        kind = ["capsule", "cylinder", "box", "ellipsoid", "sphere"][k % 5]
        near = k % 7 == 0  # small and close: a wide sector, the sensor just outside its footprint disk
        d = rng.uniform(0.45, 0.6) if near else rng.uniform(1.0, 9.0)
        a = rng.uniform(-math.pi, math.pi)
        pos = (d * math.cos(a), d * math.sin(a), rng.uniform(0.0, 0.9))
        euler = " ".join(f"{x:.2f}" for x in rng.uniform(-180.0, 180.0, 3))
        size = " ".join(f"{x:.3f}" for x in rng.uniform(0.05, 0.14 if near else 0.6, 3))
        where = " ".join(f"{v:.3f}" for v in pos)
        parts.append(f'<geom type="{kind}" size="{size}" pos="{where}" euler="{euler}"/>')
    return mujoco.MjModel.from_xml_string(f"""<mujoco><compiler angle="degree"/><option timestep="0.005"/>
        <worldbody><geom type="plane" size="0 0 1"/>
        <body name="rover" pos="0 0 0.4" euler="{tilt_deg} {0.5 * tilt_deg} 0"><site name="lidar"/></body>
        {"".join(parts)}</worldbody></mujoco>""")


@pytest.mark.parametrize("tilt_deg, seed", [(0.0, 0), (0.0, 1), (1.5, 2), (4.0, 3), (30.0, 4)])
def test_culling_keeps_every_hit_for_any_shape_and_orientation_and_a_tilted_sensor_on_the_floor(tilt_deg, seed):
    model = _shapes_scene(tilt_deg, seed)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    cfg = dict(site="lidar", noise=LidarNoise.off())
    fast = Lidar(model, data, LidarConfig(**cfg), rng=np.random.default_rng(0))
    full = Lidar(model, data, LidarConfig(ray_scene=False, **cfg), rng=np.random.default_rng(0))
    a, b = fast.scan(), full.scan()
    np.testing.assert_array_equal(fast.true_geom, full.true_geom)
    np.testing.assert_array_equal(fast.true_ranges, full.true_ranges)
    np.testing.assert_array_equal(a.ranges, b.ranges)
    floor_hits = int(np.sum(full.true_geom == 0))
    if tilt_deg >= 1.5:  # tilted beams meet the floor within 20 m (at 0.4 / sin(tilt)): the plane was cast
        assert floor_hits > 20
    else:  # a level sensor never meets the floor: the plane was culled, and nothing was lost
        assert floor_hits == 0
    assert int(np.sum(full.true_geom > 0)) > 100  # the shapes were hit
