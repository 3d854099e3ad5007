"""The LiDAR and pedestrians in the legs look: it sees the legs, never the body capsule, and the ray scene's
culling keeps every hit of the tilted, moving leg capsules."""

import numpy as np

from twin.contracts import Command
from twin.crowd.scenarios import Scenario
from twin.sensors.lidar import Lidar, LidarConfig
from twin.world.arena import ArenaConfig
from twin.world.pedestrians import PedestrianConfig, leg_geom_ids
from twin.world.scene import SceneConfig
from twin.world.twin_world import TwinWorld, TwinWorldConfig


def legs_world(starts, goals, wheels="fast", walls_half=None):
    arena = ArenaConfig(half_size_m=walls_half, walls=True) if walls_half else ArenaConfig()
    world = TwinWorld(TwinWorldConfig(scene=SceneConfig(wheels=wheels, arena=arena,
                                                        pedestrians=PedestrianConfig(look="legs")), initial_yaw=0.0))
    starts, goals = np.asarray(starts, float).reshape(-1, 2), np.asarray(goals, float).reshape(-1, 2)
    world.reset(Scenario(robot_start=np.zeros(2), robot_goal=np.array([5.0, 0.0]), robot_radius=0.3,
                         human_start=starts, human_goal=goals, human_radius=np.full(len(starts), 0.3)), seed=0)
    return world


def test_the_lidar_sees_the_legs_and_never_the_body_capsule():
    world = legs_world([[3.0, 0.0], [2.0, 2.5]], [[3.0, 5.0], [-3.0, 2.5]])
    lidar = Lidar(world.model, world.data, LidarConfig(), rng=np.random.default_rng(0))
    legs = set(leg_geom_ids(world.model, 2).ravel().tolist())
    bodies = {world.model.geom(f"pedestrian_{i:02d}_geom").id for i in range(2)}
    lidar.scan()
    # Standing at 3 m straight ahead: the returns near its bearing are its legs' surfaces, inside its capsule.
    ahead = np.abs(np.arange(lidar.config.num_beams) - 540) < 20
    assert np.isin(lidar.true_geom[ahead], list(legs)).any()
    assert 2.7 < np.min(lidar.true_ranges[ahead]) < 3.0
    seen = set()
    for _ in range(40):
        world.step(Command(vx=0.0, vy=0.0), 0.025)
        lidar.scan()
        hit = set(lidar.true_geom[lidar.true_geom >= 0].tolist())
        assert not hit & bodies
        seen |= hit
    assert legs <= seen  # all four legs were hit at some point


def test_culled_casts_equal_unculled_casts_with_walking_legs():
    rng = np.random.default_rng(4)
    starts = rng.uniform(-5.0, 5.0, size=(10, 2)) + np.array([0.0, 6.0])
    goals = starts[::-1] + rng.uniform(-1.0, 1.0, size=(10, 2))
    world = legs_world(starts, goals, wheels="rollers", walls_half=9.0)
    fast = Lidar(world.model, world.data, LidarConfig(), rng=np.random.default_rng(5))
    full = Lidar(world.model, world.data, LidarConfig(ray_scene=False), rng=np.random.default_rng(5))
    assert fast._rays is not None and full._rays is None
    legs = leg_geom_ids(world.model, 10).ravel()
    leg_hits = 0
    for k in range(30):
        world.step(Command(vx=0.5, vy=0.2, wz=0.6 if k % 2 else -0.4), 0.025)
        a, b = fast.scan(), full.scan()
        np.testing.assert_array_equal(fast.true_ranges, full.true_ranges)
        np.testing.assert_array_equal(fast.true_geom, full.true_geom)
        np.testing.assert_array_equal(a.ranges, b.ranges)
        leg_hits += int(np.isin(fast.true_geom, legs).sum())
    assert leg_hits > 300
