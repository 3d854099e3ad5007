"""Scene-wide facts: the LiDAR ray mask excludes the whole rover, one arena, the calibration store."""

import math

import mujoco
import numpy as np
import pytest

from twin.world.arena import ArenaConfig
from twin.world.calibration_store import CALIBRATION_FILE, WHEEL_RADIUS, CalibrationStore, calibration_key
from twin.world.layers import LIDAR_GEOMGROUP, ROVER_GROUPS, ray_geomgroup
from twin.world.rover_model import ASSET_DIR
from twin.world.scene import SceneConfig, compile_scene
from twin.world.twin_world import calibrated_wheel_radius


@pytest.fixture(scope="module", params=["rollers", "fast"])
def model(request):
    return compile_scene(SceneConfig(wheels=request.param, num_pedestrians=2, arena=ArenaConfig(walls=True)))


def test_mask_drops_exactly_the_rover_geoms(model):
    for g in range(model.ngeom):
        seen = bool(LIDAR_GEOMGROUP[model.geom_group[g]])
        assert seen != model.geom(g).name.startswith("rover/"), model.geom(g).name


def test_rays_through_the_rover_hit_nothing_of_it(model):
    """Rays from the LiDAR site down through chassis, wheels and rollers: with the mask they reach
    the floor; without it they stop on the rover (so the test can fail)."""
    data = mujoco.MjData(model)
    for i in range(2):  # pedestrians start at the origin, inside the rover: move them away
        data.qpos[model.jnt_qposadr[model.joint(f"pedestrian_{i:02d}_x").id]] = 5.0 + i
    mujoco.mj_forward(model, data)
    origin = data.site("rover/lidar").xpos.copy()
    n = 720
    az = np.linspace(-math.pi, math.pi, n, endpoint=False)
    el = np.repeat(np.deg2rad([-40.0, -55.0, -70.0, -85.0]), n // 4)
    vec = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=1)
    geom = np.zeros(n, np.int32)
    dist = np.zeros(n)
    rover = np.array([model.geom(g).name.startswith("rover/") for g in range(model.ngeom)])
    mujoco.mj_multiRay(model, data, origin, vec.ravel(), LIDAR_GEOMGROUP, 1, -1, geom, dist, None, n, 50.0)
    assert np.all(geom >= 0) and not rover[geom].any()
    assert np.allclose(dist, origin[2] / -vec[:, 2], rtol=1e-6)  # all on the floor
    mujoco.mj_multiRay(model, data, origin, vec.ravel(), None, 1, -1, geom, dist, None, n, 50.0)
    assert rover[geom[geom >= 0]].sum() > n // 4


def test_ray_geomgroup():
    assert list(ray_geomgroup()) == [0 if g in ROVER_GROUPS else 1 for g in range(6)]
    assert list(ray_geomgroup(())) == [1] * 6
    with pytest.raises(ValueError):
        LIDAR_GEOMGROUP[0] = 0  # read-only: one mask for everyone


def test_one_arena_for_shipped_and_composed_scenes():
    shipped = mujoco.MjModel.from_xml_path(str(ASSET_DIR / "scene.xml"))
    composed = compile_scene(SceneConfig())
    for m in (shipped, composed):
        floor = m.geom("floor")
        assert floor.size[:2].tolist() == [ArenaConfig().half_size_m] * 2
        assert m.opt.timestep == pytest.approx(0.0025)
        assert m.light("sun").pos.tolist() == composed.light("sun").pos.tolist()
    assert not any(composed.geom(g).name.startswith("wall_") for g in range(composed.ngeom))


def test_calibration_store_round_trip(tmp_path):
    store = CalibrationStore(tmp_path / "c.json")
    assert store.get(WHEEL_RADIUS, "fast@5ms") is None
    store.put({WHEEL_RADIUS: {"fast@5ms": 0.049}}, provenance={"commit": "abc"})
    store.put({WHEEL_RADIUS: {"rollers_10@2.5ms": 0.048}})
    assert store.get(WHEEL_RADIUS, "fast@5ms") == 0.049
    assert store.keys(WHEEL_RADIUS) == ["fast@5ms", "rollers_10@2.5ms"]
    store.put({WHEEL_RADIUS: {"x": 1.0}}, replace_all=True)
    assert store.keys(WHEEL_RADIUS) == ["x"]


def test_calibration_keys_and_shipped_values():
    assert calibration_key("fast", 10) == "fast@5ms"
    assert calibration_key("rollers", 12, 0.002) == "rollers_12@2ms"
    shipped = CalibrationStore(CALIBRATION_FILE).get(WHEEL_RADIUS, calibration_key("rollers", 10))
    assert shipped is not None and 0.04 < shipped < 0.06
    assert calibrated_wheel_radius("rollers", 10) == shipped
