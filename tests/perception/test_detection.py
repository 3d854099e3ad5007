"""Person detection: known circles are found where they are; walls, slivers and the field of view's edges are not."""

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

from twin.crowd.scenarios import Scenario
from twin.perception.detection import DetectorConfig, detect
from twin.sensors.lidar import Lidar, LidarConfig
from twin.world.scene import SceneConfig
from twin.world.twin_world import TwinWorld, TwinWorldConfig


def match(found, truth):
    d = np.linalg.norm(found[:, None] - truth[None], axis=2)
    r, c = linear_sum_assignment(d)
    return d[r, c]


def test_static_circles_at_known_poses_are_detected(make_scan):
    truth = np.array([[2.0, 0.0], [3.0, 2.5], [-1.5, 3.0], [5.0, -3.0], [1.0, -1.2]])
    det = detect(make_scan(truth, std=0.02, seed=3))
    assert len(det) == len(truth)
    assert match(det.pos_robot, truth).max() < 0.05
    assert not det.partial.any()
    assert np.allclose(det.radius, 0.3, atol=0.03)


def test_noise_free_circle_centre_is_exact(make_scan):
    det = detect(make_scan([[4.0, 1.0]]))
    assert np.allclose(det.pos_robot, [[4.0, 1.0]], atol=5e-3)


def test_walls_are_not_people(make_scan):
    """Walls 4 m away on three sides, seen head-on and at grazing angles, in 40 noisy scans: only the person.
    (Before the notch depth was checked on median-smoothed ranges, noise notches cut these walls into
    person-sized pieces in 21 of 50 scans.)"""
    walls = [((-5, 4), (8, 4)), ((8, 4), (8, -4)), ((8, -4), (-5, -4))]
    for seed in range(40):
        det = detect(make_scan([[3.0, 0.0]], walls=walls, std=0.02, seed=seed))
        assert len(det) == 1 and np.allclose(det.pos_robot, [[3.0, 0.0]], atol=0.05), seed


def test_people_shoulder_to_shoulder_are_split(make_scan):
    truth = np.array([[3.0, -0.31], [3.0, 0.31]])  # 2 cm apart
    det = detect(make_scan(truth, std=0.01))
    assert len(det) == 2 and match(det.pos_robot, truth).max() < 0.08


def test_partly_hidden_person_is_flagged_partial(make_scan):
    det = detect(make_scan([[2.0, 0.0], [4.0, 0.45]], std=0.0))
    far = np.argmax(np.linalg.norm(det.pos_robot, axis=1))
    assert len(det) == 2
    assert det.partial[far] and not det.partial[1 - far]


def test_person_cut_by_the_field_of_view_is_flagged_and_still_near(make_scan):
    edge = -math.radians(135)
    centre = 2.0 * np.array([math.cos(edge), math.sin(edge)])
    det = detect(make_scan([centre]))
    assert len(det) == 1 and det.partial[0]
    assert np.linalg.norm(det.pos_robot[0] - centre) < 0.1


def test_nothing_in_an_empty_scan(make_scan):
    assert len(detect(make_scan([]))) == 0


def test_bad_settings():
    with pytest.raises(ValueError, match="min_width_m"):
        DetectorConfig(min_width_m=1.0, max_width_m=0.5)
    with pytest.raises(ValueError, match="segment_gap_m"):
        DetectorConfig(segment_gap_m=-0.1)


def test_capsules_in_the_twin_are_detected():
    """N static pedestrians at known poses in the MuJoCo scene, default LiDAR noise."""
    truth = np.array([[2.0, 1.0], [3.5, -1.0], [-1.0, 2.5], [1.0, -3.0], [3.0, 4.0], [-1.0, -1.5]])
    world = TwinWorld(TwinWorldConfig(scene=SceneConfig(wheels="fast"), initial_yaw=0.0))
    world.reset(Scenario(robot_start=np.zeros(2), robot_goal=np.array([5.0, 0.0]), robot_radius=0.3,
                         human_start=truth, human_goal=truth, human_radius=np.full(len(truth), 0.3)), seed=0)
    lidar = Lidar(world.model, world.data, LidarConfig(), rng=np.random.default_rng(5))
    for _ in range(5):
        det = detect(lidar.scan())
        assert len(det) == len(truth)
        assert match(det.pos_robot, truth).max() < 0.08


def test_a_mixed_pixel_does_not_glue_two_people_together(make_scan):
    """B stands behind A's left shoulder; the beam straddling A's edge reads halfway between the two. Left in,
    that one point bridges the range jump and A and B become one segment, fitted as nobody."""
    truth = np.array([[3.0, 0.0], [3.4, 0.5]])
    scan = make_scan(truth)
    r = scan.ranges.astype(np.float64)
    for j in np.flatnonzero(np.abs(np.diff(r)) > 0.2):
        if max(r[j], r[j + 1]) < 10.0:  # an edge between the two people, not against the empty background
            k = j + 1 if r[j + 1] > r[j] else j
            r[k] = 0.5 * (r[j] + r[j + 1])
    mixed = replace(scan, ranges=r.astype(np.float32))
    det = detect(mixed)
    assert len(det) == 2 and match(det.pos_robot, truth).max() < 0.1
    assert len(detect(mixed, DetectorConfig(mixed_pixel_m=0.0))) == 0
