"""LiDAR localisation against the arena's walls: offsets recovered, drift bounded among people, dead reckoning
without walls, bad settings refused, deterministic. Scans are exact ray casts of segments and circles (no physics)."""

import math
from dataclasses import dataclass

import numpy as np
import pytest

from twin.contracts import LaserScan
from twin.perception.localization import Localizer, LocalizerConfig, WallMap


@dataclass(frozen=True)
class _Arena:  # duck-typed ArenaConfig (perception never imports twin.world)
    half_size_m: float
    walls: bool = True


def world_scan(pose, half, people=(), *, std=0.0, dropout=0.0, seed=0, range_max=20.0, fov_deg=270.0,
               res_deg=0.25):
    """A LaserScan from `pose` (x, y, yaw) of the square arena of half size `half` and people (x, y) of 0.3 m."""
    n = int(round(fov_deg / res_deg)) + 1
    amin = -math.radians(fov_deg) / 2
    inc = math.radians(res_deg)
    ang = pose[2] + amin + inc * np.arange(n)
    d = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    o = np.asarray(pose[:2], float)
    best = np.full(n, np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        for axis in (0, 1):
            for wall in (-half, half):
                t = (wall - o[axis]) / d[:, axis]
                other = o[1 - axis] + t * d[:, 1 - axis]
                best = np.minimum(best, np.where((t > 0) & (np.abs(other) <= half), t, np.inf))
    for c in np.asarray(people, float).reshape(-1, 2):
        rel = c - o
        b = d @ rel
        disc = b * b - (rel @ rel - 0.09)
        t = np.where(disc >= 0, b - np.sqrt(np.maximum(disc, 0)), np.inf)
        best = np.minimum(best, np.where(t > 0, t, np.inf))
    rng = np.random.default_rng(seed)
    r = best + rng.normal(0.0, std, n) if std else best.copy()
    r = np.where(np.isfinite(best) & (best < range_max), r, range_max)
    if dropout:
        r[rng.random(n) < dropout] = np.nan
    return LaserScan(stamp=0.0, angle_min=amin, angle_increment=inc, time_increment=0.025 / 1440, scan_time=0.025,
                     range_min=0.06, range_max=range_max, ranges=r.astype(np.float32))


def test_wall_map_from_arena():
    m = WallMap.from_arena(_Arena(10.0))
    assert m.segments.shape == (4, 4) and np.abs(m.segments).max() == 10.0
    assert len(WallMap.from_arena(_Arena(10.0, walls=False))) == 0
    with pytest.raises(ValueError, match="positive length"):
        WallMap(np.array([[1.0, 1.0, 1.0, 1.0]]))


@pytest.mark.parametrize("offset", [(0.15, -0.10, 0.015), (-0.2, 0.05, -0.01), (0.0, 0.0, 0.03)])
def test_known_offset_recovered_from_noise_free_scan(offset):
    true = np.array([1.0, -3.0, 0.3])
    believed = true + np.array(offset)
    loc = Localizer(WallMap.from_arena(_Arena(10.0)), LocalizerConfig(init_pos_std_m=1.0, init_yaw_std_rad=0.5,
                                                                      deskew=False))
    loc.reset(believed, believed)
    res = loc.update(world_scan(true, 10.0), believed)
    assert res.status == "ok" and res.matched_points > 400
    assert np.linalg.norm(res.pose_world[:2] - true[:2]) < 1e-3
    assert abs(res.pose_world[2] - true[2]) < 1e-4


def _drive(seed, *, people=True, half=10.0, config=LocalizerConfig(), seconds=10.0):
    """A 40 Hz drive from (0, -4) to (0, 4) with a heading wobble, drifting odometry and people near the robot.

    Returns (localised errors, odometry errors, statuses) per scan, m."""
    rng = np.random.default_rng(seed)
    n = int(seconds * 40)
    dt = 1.0 / 40
    t = np.arange(n + 1) * dt
    true = np.stack([0.4 * np.sin(0.5 * t), -4.0 + 8.0 * t / seconds, math.pi / 2 + 0.1 * np.sin(0.8 * t)], axis=1)
    # Odometry: 3% scale error, 0.02 rad/s yaw-rate bias and per-step noise, integrated on SE(2).
    odom = [true[0].copy()]
    for k in range(n):
        c, s = math.cos(true[k, 2]), math.sin(true[k, 2])
        d = true[k + 1, :2] - true[k, :2]
        body = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]]) * 1.03 + rng.normal(0, 0.002, 2)
        dyaw = true[k + 1, 2] - true[k, 2] + 0.02 * dt + rng.normal(0, 0.001)
        o = odom[-1]
        co, so = math.cos(o[2]), math.sin(o[2])
        odom.append(np.array([o[0] + co * body[0] - so * body[1], o[1] + so * body[0] + co * body[1], o[2] + dyaw]))
    odom = np.asarray(odom)
    # Five people walking across, several close to the robot (occluding big parts of the view).
    p0 = rng.uniform(-4, 4, (5, 2))
    pv = rng.uniform(-0.8, 0.8, (5, 2))
    loc = Localizer(WallMap.from_arena(_Arena(half)), config)
    loc.reset(true[0], odom[0])
    errs, oerrs, statuses = [], [], []
    for k in range(1, n + 1):
        ppl = p0 + pv * t[k] if people else ()
        scan = world_scan(true[k], half, ppl, std=0.02, dropout=0.005, seed=seed * 100003 + k)
        vel = (odom[k] - odom[k - 1]) / dt
        c, s = math.cos(odom[k, 2]), math.sin(odom[k, 2])
        vel_robot = np.array([c * vel[0] + s * vel[1], -s * vel[0] + c * vel[1], vel[2]])
        res = loc.update(scan, odom[k], vel_robot)
        errs.append(np.linalg.norm(res.pose_world[:2] - true[k, :2]))
        oerrs.append(np.linalg.norm(odom[k, :2] - true[k, :2]))
        statuses.append(res.status)
    return np.asarray(errs), np.asarray(oerrs), statuses


def test_driven_episode_with_noise_and_people_stays_within_bound():
    errs, oerrs, statuses = _drive(seed=3)
    # Stated bound: localised position error <= 5 cm at every scan (RMSE <= 2 cm); raw odometry drifts > 20 cm.
    assert errs.max() < 0.05 and math.sqrt(np.mean(errs ** 2)) < 0.02
    assert oerrs[-1] > 0.2 and oerrs.max() > 4 * errs.max()
    assert statuses.count("ok") > 0.9 * len(statuses)


def test_every_n_scans_predicts_in_between():
    errs, _, statuses = _drive(seed=4, config=LocalizerConfig(every_n_scans=4), seconds=4.0)
    assert statuses[1:4] == ["predicted"] * 3 and statuses[0] == "ok"
    assert errs.max() < 0.05


def test_no_walls_visible_keeps_dead_reckoning():
    odom0, odom1 = np.array([0.0, -4.0, 1.5]), np.array([0.1, -3.5, 1.52])
    # Walls 30 m away: beyond the 20 m range, nothing to match.
    loc = Localizer(WallMap.from_arena(_Arena(30.0)))
    loc.reset(odom0, odom0)
    res = loc.update(world_scan(np.array([0.3, -3.4, 1.6]), 30.0, [(1.0, -2.0)]), odom1)
    assert res.status == "dead_reckoning"
    np.testing.assert_allclose(res.pose_world, odom1, atol=1e-12)
    # An open arena: no map at all.
    loc = Localizer(WallMap.from_arena(_Arena(10.0, walls=False)))
    loc.reset(odom0, odom0)
    res = loc.update(world_scan(np.array([0.3, -3.4, 1.6]), 10.0), odom1)
    assert res.status == "no_map"
    np.testing.assert_allclose(res.pose_world, odom1, atol=1e-12)
    # A scan blocked by people all around (no wall point within the gate).
    ring = [(3 * math.cos(a), -4 + 3 * math.sin(a)) for a in np.linspace(0, 2 * math.pi, 40, endpoint=False)]
    loc = Localizer(WallMap.from_arena(_Arena(10.0)))
    loc.reset(odom0, odom0)
    res = loc.update(world_scan(np.array([0.0, -4.0, 1.5]), 10.0, ring), odom1)
    assert res.status == "dead_reckoning"
    np.testing.assert_allclose(res.pose_world, odom1, atol=1e-12)


def test_one_wall_corrects_its_normal_only():
    # 2 m from the north wall, the others out of range: y is corrected, x keeps the prediction.
    true = np.array([0.0, 18.0, math.pi / 2])
    believed = true + np.array([0.1, -0.1, 0.0])
    loc = Localizer(WallMap.from_arena(_Arena(20.0)), LocalizerConfig(init_pos_std_m=0.5))
    loc.reset(believed, believed)
    scan = world_scan(true, 20.0, range_max=8.0)
    res = loc.update(scan, believed)
    assert res.status == "partial"
    assert abs(res.pose_world[1] - true[1]) < 1e-3 and abs(res.pose_world[0] - believed[0]) < 1e-3


def test_large_correction_is_rejected():
    true = np.array([0.0, 0.0, 0.0])
    believed = np.array([0.0, 0.28, 0.0])
    loc = Localizer(WallMap.from_arena(_Arena(10.0)), LocalizerConfig(max_correction_m=0.1, init_pos_std_m=1.0))
    loc.reset(believed, believed)
    res = loc.update(world_scan(true, 10.0), believed)
    assert res.status == "rejected"
    np.testing.assert_allclose(res.pose_world, believed)


@pytest.mark.parametrize("kwargs, match", [
    ({"every_n_scans": 0}, "every_n_scans"), ({"beam_stride": 1.5}, "beam_stride"), ({"gate_m": 0.0}, "gate_m"),
    ({"huber_m": -1.0}, "huber_m"), ({"point_std_m": float("nan")}, "point_std_m"), ({"iterations": 0}, "iterations"),
    ({"min_points": 2}, "min_points"), ({"trans_std_per_sqrt_m": -0.1}, "trans_std_per_sqrt_m"),
    ({"huber_m": 0.5, "gate_m": 0.3}, "huber_m"), ({"deskew": 1}, "deskew"),
    ({"max_correction_m": float("inf")}, "max_correction_m"),
])
def test_bad_config_raises(kwargs, match):
    with pytest.raises(ValueError, match=match):
        LocalizerConfig(**kwargs)


def test_bad_config_type_raises():
    with pytest.raises(TypeError, match="LocalizerConfig"):
        Localizer(WallMap.from_arena(_Arena(10.0)), {"gate_m": 0.3})


def test_deterministic_for_a_seed():
    a = _drive(seed=7, seconds=3.0)
    b = _drive(seed=7, seconds=3.0)
    c = _drive(seed=8, seconds=3.0)
    np.testing.assert_array_equal(a[0], b[0])
    assert a[2] == b[2]
    assert not np.array_equal(a[0], c[0])


def test_pose_now_carries_the_correction_along_the_odometry():
    loc = Localizer(WallMap.from_arena(_Arena(10.0)))
    loc.reset(np.array([1.0, 0.0, 0.1]), np.array([0.0, 0.0, 0.0]))  # odometry frame offset from the world
    now = loc.pose_now(np.array([1.0, 0.0, 0.05]))
    np.testing.assert_allclose(now, [1.0 + math.cos(0.1), math.sin(0.1), 0.15], atol=1e-12)
