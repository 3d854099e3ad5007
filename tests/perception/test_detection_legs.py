"""The detector's legs mode: two leg circles are one person at their midpoint, a lone leg is a partial person,
people side by side stay apart; in the twin, walking leg-look pedestrians are found at their centres."""

import math

import numpy as np
import pytest

from twin.contracts import Command
from twin.crowd.scenarios import Scenario
from twin.perception.detection import DetectorConfig, detect
from twin.perception.metrics import visible_fraction_legs
from twin.sensors.lidar import Lidar, LidarConfig
from twin.world.pedestrians import PedestrianConfig
from twin.world.scene import SceneConfig
from twin.world.twin_world import TwinWorld, TwinWorldConfig

LEGS = DetectorConfig(look="legs")
R_LEG = 0.07


def two_legs(centre, along=(1.0, 0.0), swing=0.2, lateral=0.1):
    """A walking person's legs at the scan height: `swing` ahead / behind, `lateral` either side."""
    c, d = np.asarray(centre, float), np.asarray(along, float) / np.linalg.norm(along)
    side = np.array([-d[1], d[0]])
    return [c + swing * d + lateral * side, c - swing * d - lateral * side]


def test_two_legs_are_one_person_at_their_midpoint(make_scan):
    for k, (centre, along) in enumerate([((3.0, 0.5), (1, 0)), ((2.0, -2.0), (0, 1)), ((-1.5, 4.0), (1, 1))]):
        det = detect(make_scan(two_legs(centre, along), radius=R_LEG, std=0.02, seed=k), LEGS)
        assert len(det) == 1 and not det.partial[0], k
        assert np.linalg.norm(det.pos_robot[0] - centre) < 0.05, (k, det.pos_robot)
        assert det.radius[0] == pytest.approx(R_LEG, abs=0.03)


def test_a_lone_leg_is_a_partial_person_at_the_leg(make_scan):
    det = detect(make_scan([[4.0, -1.0]], radius=R_LEG, std=0.02, seed=1), LEGS)
    assert len(det) == 1 and det.partial[0]
    assert np.linalg.norm(det.pos_robot[0] - [4.0, -1.0]) < 0.05


def test_people_side_by_side_are_two(make_scan):
    for k, gap in enumerate((0.6, 0.7, 0.9)):
        centres = np.array([[3.0, -gap / 2], [3.0, gap / 2]])
        legs = two_legs(centres[0], (1, 0), 0.15) + two_legs(centres[1], (-1, 0), 0.05)
        det = detect(make_scan(legs, radius=R_LEG, std=0.02, seed=k), LEGS)
        assert len(det) == 2, (gap, det.pos_robot)
        d = np.linalg.norm(det.pos_robot[:, None] - centres[None], axis=2)
        assert d.min(axis=1).max() < 0.1


def test_a_leg_partly_behind_the_other_still_gives_the_person(make_scan):
    """Walking past the sensor's line of sight: the far leg shows only an edge beside the near one."""
    for seed in range(5):
        det = detect(make_scan(two_legs((3.0, 0.5), (1, 0.1), 0.16, 0.1), radius=R_LEG, std=0.02, seed=seed), LEGS)
        assert len(det) == 1 and np.linalg.norm(det.pos_robot[0] - [3.0, 0.5]) < 0.2


def test_a_body_circle_is_not_legs(make_scan):
    # (The body mode, though, fits its 0.3 m circle to each leg: the two looks need their own modes.)
    assert len(detect(make_scan([[3.0, 0.0]], radius=0.3, std=0.02), LEGS)) == 0


def test_bad_legs_settings_are_clear_errors():
    with pytest.raises(ValueError, match="look"):
        DetectorConfig(look="arms")
    with pytest.raises(ValueError, match="leg_max_width_m"):
        DetectorConfig(leg_max_width_m=0.5, leg_blob_max_width_m=0.4)
    with pytest.raises(ValueError, match="leg_radius_m"):
        DetectorConfig(look="legs", leg_radius_m=0.0)
    with pytest.raises(ValueError, match="leg_min_points"):
        DetectorConfig(leg_min_points=1)


def test_visible_fraction_of_legs_counts_what_others_hide_not_the_own_other_leg():
    inc = math.radians(0.25)
    angles = -math.radians(135) + inc * np.arange(1081)

    def hits(circles):  # per-beam id of the nearest circle hit, -1 none
        d = np.stack([np.cos(angles), np.sin(angles)], 1)
        best, who = np.full(len(angles), np.inf), np.full(len(angles), -1)
        for gid, (c, r) in circles.items():
            c = np.asarray(c, float)
            b = d @ c
            disc = b * b - (c @ c - r * r)
            t = np.where(disc >= 0, b - np.sqrt(np.maximum(disc, 0)), np.inf)
            closer = t < best
            best, who = np.where(closer, t, best), np.where(closer, gid, who)
        return who

    geom = np.array([[10, 11]])
    side_by_side = np.array([[[3.0, 0.1], [3.0, -0.1]]])
    behind = np.array([[[2.9, 0.0], [3.1, 0.02]]])  # the far leg mostly behind the near one
    for legs in (side_by_side, behind):
        circles = {10: (legs[0, 0], R_LEG), 11: (legs[0, 1], R_LEG)}
        vis = visible_fraction_legs(hits(circles), inc, geom, legs, R_LEG)
        assert vis[0] > 0.9
        # Someone nearer (a 0.3 m body, id 5) hiding the person's left half.
        circles[5] = ((1.5, 0.16), 0.3)
        vis = visible_fraction_legs(hits(circles), inc, geom, legs, R_LEG)
        assert vis[0] < 0.6
        circles[5] = ((1.5, 0.0), 0.3)
        assert visible_fraction_legs(hits(circles), inc, geom, legs, R_LEG)[0] == 0.0


def legs_world(starts, goals):
    world = TwinWorld(TwinWorldConfig(scene=SceneConfig(wheels="fast", pedestrians=PedestrianConfig(look="legs")),
                                      initial_yaw=0.0))
    starts, goals = np.asarray(starts, float), np.asarray(goals, float)
    world.reset(Scenario(robot_start=np.zeros(2), robot_goal=np.array([5.0, 0.0]), robot_radius=0.3,
                         human_start=starts, human_goal=goals, human_radius=np.full(len(starts), 0.3)), seed=0)
    return world


def test_a_standing_leg_look_pedestrian_in_the_twin_is_one_detection_at_its_centre():
    truth = np.array([[2.5, 1.0], [-1.0, -3.0]])
    world = legs_world(truth, truth)
    lidar = Lidar(world.model, world.data, LidarConfig(), rng=np.random.default_rng(1))
    for _ in range(10):
        world.step(Command(vx=0.0, vy=0.0), 0.025)
        det = detect(lidar.scan(), LEGS)
        assert len(det) == 2 and not det.partial.any()
        d = np.linalg.norm(det.pos_robot[:, None] - truth[None], axis=2)
        assert d.min(axis=0).max() < 0.05


@pytest.mark.parametrize("goal", [[4.0, 4.0], [-2.0, 0.5], [2.5, 3.5]])
def test_a_walking_leg_look_pedestrian_in_the_twin_is_one_detection_at_its_centre(goal):
    """Walking across, toward and past the robot, default LiDAR noise, 2 s: one detection in almost every scan,
    within 0.1 m of the centre in most (a lone leg, its partner hidden behind it, is up to 0.25 m off)."""
    world = legs_world([[3.0, -2.0]], [goal])
    lidar = Lidar(world.model, world.data, LidarConfig(), rng=np.random.default_rng(2))
    errors, counts = [], []
    for _ in range(80):
        step = world.step(Command(vx=0.0, vy=0.0), 0.025)
        det = detect(lidar.scan(), LEGS)
        centre = step.truth.human_pos_world[0]  # the robot sits at the origin facing +x
        counts.append(len(det))
        errors.append(np.linalg.norm(det.pos_robot - centre, axis=1).min() if len(det) else np.inf)
    assert np.linalg.norm(step.truth.human_vel_world[0]) > 0.5  # it walked
    errors = np.array(errors)
    assert np.mean(np.array(counts) == 1) >= 0.95
    assert np.mean(errors < 0.1) >= 0.8 and np.median(errors) < 0.03
    assert np.mean(errors < 0.25) >= 0.95


def test_two_walking_side_by_side_are_two_detections():
    world = legs_world([[3.0, -2.0], [3.7, -2.0]], [[3.0, 4.0], [3.7, 4.0]])
    lidar = Lidar(world.model, world.data, LidarConfig(), rng=np.random.default_rng(3))
    counts = []
    for _ in range(40):
        step = world.step(Command(vx=0.0, vy=0.0), 0.025)
        det = detect(lidar.scan(), LEGS)
        counts.append(len(det))
        d = np.linalg.norm(det.pos_robot[:, None] - step.truth.human_pos_world[None], axis=2)
        assert d.min(axis=0).max() < 0.3  # both found, whatever else
    assert np.mean(np.array(counts) == 2) > 0.9
