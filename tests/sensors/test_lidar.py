"""The simulated UST-20LX: geometry of the returns, the noise statistics, scan skew, bad settings."""

import math

import mujoco
import numpy as np
import pytest

from twin.crowd.scenarios import Scenario
from twin.sensors.lidar import Lidar, LidarConfig, LidarNoise, apply_noise, dropout_beams
from twin.world.arena import ArenaConfig
from twin.world.scene import SceneConfig
from twin.world.twin_world import TwinWorld, TwinWorldConfig

R = 0.3


def world_with(humans, yaw=0.0, walls_half=None, wheels="fast"):
    arena = ArenaConfig(half_size_m=walls_half, walls=True) if walls_half else ArenaConfig()
    world = TwinWorld(TwinWorldConfig(scene=SceneConfig(wheels=wheels, arena=arena), initial_yaw=yaw))
    humans = np.asarray(humans, dtype=float).reshape(-1, 2)
    world.reset(Scenario(robot_start=np.zeros(2), robot_goal=np.array([5.0, 0.0]), robot_radius=0.3,
                         human_start=humans, human_goal=humans, human_radius=np.full(len(humans), R)), seed=0)
    return world


def test_defaults_are_the_ust20lx():
    cfg = LidarConfig()
    assert cfg.num_beams == 1081
    assert cfg.period_s == pytest.approx(0.025)
    assert (cfg.range_min_m, cfg.range_max_m) == (0.06, 20.0)
    assert cfg.time_increment_s * (cfg.num_beams - 1) == pytest.approx(0.01875)


@pytest.mark.parametrize("yaw", [0.0, 0.7])
def test_capsule_at_known_pose_reads_its_range_and_bearing(yaw):
    world = world_with([[3.0, 1.0]], yaw=yaw)
    lidar = Lidar(world.model, world.data, LidarConfig(noise=LidarNoise.off(), model_skew=False),
                  rng=np.random.default_rng(0))
    scan = lidar.scan()
    bearing = math.atan2(1.0, 3.0) - yaw
    i = int(round((bearing - scan.angle_min) / scan.angle_increment))
    assert scan.ranges[i] == pytest.approx(math.hypot(3.0, 1.0) - R, abs=1e-3)
    hits = np.flatnonzero(scan.ranges < scan.range_max)
    # The silhouette spans +-asin(R / d) around the bearing, and nothing else is hit.
    half = math.asin(R / math.hypot(3.0, 1.0))
    angles = scan.angles()[hits]
    assert angles.min() == pytest.approx(bearing - half, abs=2 * scan.angle_increment)
    assert angles.max() == pytest.approx(bearing + half, abs=2 * scan.angle_increment)
    assert np.all(np.diff(hits) == 1)
    ped = world.model.geom("pedestrian_00_geom").id
    assert set(lidar.true_geom[hits]) == {ped}


def test_wall_box_range_and_the_rover_never_sees_itself():
    world = world_with([], walls_half=4.0, wheels="rollers")
    lidar = Lidar(world.model, world.data, LidarConfig(noise=LidarNoise.off(), model_skew=False),
                  rng=np.random.default_rng(0))
    scan = lidar.scan()
    angles = scan.angles()
    # The inner faces of the walls are the square |x| = 4 or |y| = 4 around the rover at the origin.
    expected = 4.0 / np.maximum(np.abs(np.cos(angles)), np.abs(np.sin(angles)))
    assert np.allclose(scan.ranges, expected, atol=1e-3)
    names = {world.model.geom(int(g)).name for g in set(lidar.true_geom.tolist())}
    assert names <= {"wall_north", "wall_south", "wall_east", "wall_west"}


def test_open_floor_is_all_misses():
    world = world_with([], wheels="rollers")
    for miss, value in (("max", 20.0), ("inf", np.inf)):
        scan = Lidar(world.model, world.data, LidarConfig(noise=LidarNoise.off(), miss_value=miss),
                     rng=np.random.default_rng(0)).scan()
        assert np.all(scan.ranges == np.float32(value))
        assert not scan.valid().any()


def test_noise_statistics_match_their_settings():
    n = 200_000
    cfg = LidarConfig(noise=LidarNoise(range_std_m=0.02, range_quantum_m=0.001, dropout_prob=0.01,
                                       mixed_pixel_prob=0.0))
    r = apply_noise(np.full(n, 5.0), cfg, np.random.default_rng(1)).astype(np.float64)
    dropped = np.isnan(r)
    assert dropped.mean() == pytest.approx(0.01, abs=0.002)
    good = r[~dropped]
    assert good.mean() == pytest.approx(5.0, abs=3 * 0.02 / math.sqrt(n))
    assert good.std() == pytest.approx(math.sqrt(0.02**2 + 0.001**2 / 12), rel=0.02)
    assert np.allclose(good * 1000, np.round(good * 1000), atol=1e-3)  # whole millimetres (float32)


@pytest.mark.parametrize("prob", [0.005, 0.2, 1.0])
def test_dropout_is_independent_per_beam_misses_included(prob):
    """Dropouts drawn as geometric gaps: the per-beam rate, no dependence between neighbours, misses drop too."""
    n, scans = 1081, 400
    truth = np.where(np.arange(n) % 2 == 0, 4.0, np.inf)  # every other beam a miss
    cfg = LidarConfig(noise=LidarNoise(range_std_m=0.0, range_quantum_m=0.0, dropout_prob=prob, mixed_pixel_prob=0.0))
    rng = np.random.default_rng(4)
    dropped = np.array([np.isnan(apply_noise(truth, cfg, rng)) for _ in range(scans)])
    sd = math.sqrt(prob * (1 - prob) / (n * scans / 2))
    assert dropped[:, 0::2].mean() == pytest.approx(prob, abs=4 * sd + 1e-12)  # hits
    assert dropped[:, 1::2].mean() == pytest.approx(prob, abs=4 * sd + 1e-12)  # misses
    if prob < 1.0:  # a dropout says nothing about the next beam
        after = dropped[:, 1:][dropped[:, :-1]]
        assert after.mean() == pytest.approx(prob, abs=4 * math.sqrt(prob * (1 - prob) / after.size))
    np.testing.assert_array_equal(dropout_beams(n, prob, np.random.default_rng(9)),
                                  dropout_beams(n, prob, np.random.default_rng(9)))


def test_mixed_pixels_fall_between_the_two_surfaces():
    n = 100_000
    truth = np.where((np.arange(n) // 10) % 2 == 0, 2.0, 6.0)  # an edge every 10 beams
    edges = np.flatnonzero(np.diff(truth) != 0)
    cfg = LidarConfig(noise=LidarNoise(range_std_m=0.0, range_quantum_m=0.0, dropout_prob=0.0,
                                       mixed_pixel_prob=0.5, mixed_pixel_jump_m=0.1))
    r = apply_noise(truth, cfg, np.random.default_rng(2)).astype(np.float64)
    changed = np.flatnonzero(np.abs(r - truth) > 1e-6)
    assert changed.size / edges.size == pytest.approx(0.5, abs=0.02)
    assert np.all((r[changed] > 2.0) & (r[changed] < 6.0))
    assert np.all(np.isin(changed, np.concatenate([edges, edges + 1])))  # only beams beside an edge


def test_noise_off_is_exact_and_misses_stay_misses():
    truth = np.array([1.0, np.inf, 3.25, 19.0])
    r = apply_noise(truth, LidarConfig(noise=LidarNoise.off()), np.random.default_rng(0))
    assert r.tolist() == [1.0, 20.0, 3.25, 19.0]


def test_scan_skew_rotates_early_beams_by_the_yaw_rate():
    """A turning rover: beam i was cast (n-1-i) time increments ago, when the rover faced less far round."""
    world = world_with([[-1.0, -3.0]])  # bearing about -108 deg: an early beam
    wz = 2.0
    root = world.model.jnt_dofadr[world.model.joint("rover/rover_root/").id]
    world.data.qvel[root + 5] = wz
    mujoco.mj_forward(world.model, world.data)
    cfgs = [LidarConfig(noise=LidarNoise.off(), model_skew=s) for s in (False, True)]
    scans = [Lidar(world.model, world.data, c, rng=np.random.default_rng(0)).scan() for c in cfgs]
    centre = [np.mean(s.angles()[s.ranges < s.range_max]) for s in scans]
    i = int(round((centre[0] - scans[0].angle_min) / scans[0].angle_increment))
    age = (cfgs[0].num_beams - 1 - i) * cfgs[0].time_increment_s
    assert centre[1] - centre[0] == pytest.approx(wz * age, abs=math.radians(0.3))
    assert scans[1].stamp == pytest.approx(world.data.time - 0.01875)


@pytest.mark.parametrize("kwargs, match", [
    (dict(fov_deg=361.0), "fov_deg"),
    (dict(rate_hz=-40.0), "rate_hz"),
    (dict(range_min_m=30.0), "range_min_m"),
    (dict(miss_value="zero"), "miss_value"),
])
def test_bad_settings_are_clear_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        LidarConfig(**kwargs)


@pytest.mark.parametrize("kwargs, match", [
    (dict(range_std_m=-0.01), "range_std_m"), (dict(dropout_prob=1.5), "dropout_prob"),
    (dict(mixed_pixel_prob=-0.1), "mixed_pixel_prob"), (dict(range_quantum_m=float("nan")), "range_quantum_m"),
])
def test_bad_noise_settings_are_clear_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        LidarNoise(**kwargs)


def test_rate_must_divide_into_physics_steps():
    world = world_with([])  # fast wheels: 5 ms physics step
    with pytest.raises(ValueError, match="integer multiple of the physics step"):
        Lidar(world.model, world.data, LidarConfig(rate_hz=30.0), rng=np.random.default_rng(0))
    assert LidarConfig(rate_hz=40.0).check_physics_step(0.005) == 5
