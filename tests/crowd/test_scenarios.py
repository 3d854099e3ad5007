"""CrowdNav scenario rules, seeding, and the bounded placement error."""

import time

import numpy as np
import pytest

from twin.crowd.scenarios import CrowdPlacementError, ScenarioConfig, sample_scenario


def test_circle_crossing_follows_crowdnav_rules():
    cfg = ScenarioConfig(kind="circle", num_humans=10)
    for seed in range(50):
        sc = sample_scenario(cfg, np.random.default_rng(seed))
        np.testing.assert_array_equal(sc.robot_start, [0.0, -4.0])
        np.testing.assert_array_equal(sc.robot_goal, [0.0, 4.0])
        np.testing.assert_allclose(sc.human_goal, -sc.human_start)  # antipode of the jittered start
        # On the 4 m circle up to the jitter (|dx|, |dy| <= 0.5 m).
        r = np.linalg.norm(sc.human_start, axis=1)
        assert np.all((r > 4.0 - 0.75) & (r < 4.0 + 0.75))
        pts = np.vstack([[sc.robot_start], sc.human_start])
        goals = np.vstack([[sc.robot_goal], sc.human_goal])
        for i in range(1, len(pts)):
            limit = 0.3 + 0.3 + 0.2
            assert np.all(np.linalg.norm(pts[:i] - pts[i], axis=1) >= limit)
            assert np.all(np.linalg.norm(goals[:i] - pts[i], axis=1) >= limit)


def test_square_crossing_starts_and_goals_on_opposite_halves():
    cfg = ScenarioConfig(kind="square", num_humans=30)
    sc = sample_scenario(cfg, np.random.default_rng(3))
    assert np.all(np.sign(sc.human_start[:, 0]) == -np.sign(sc.human_goal[:, 0]))
    assert np.all(np.abs(sc.human_start) <= 10.0) and np.all(np.abs(sc.human_goal) <= 10.0)


def test_same_seed_same_scenario_and_different_seeds_differ():
    cfg = ScenarioConfig(num_humans=8)
    a = sample_scenario(cfg, np.random.default_rng(11))
    b = sample_scenario(cfg, np.random.default_rng(11))
    c = sample_scenario(cfg, np.random.default_rng(12))
    np.testing.assert_array_equal(a.human_start, b.human_start)
    assert not np.allclose(a.human_start, c.human_start)


def test_twenty_humans_on_the_circle_place_reliably():
    for seed in range(30):
        assert sample_scenario(ScenarioConfig(num_humans=20), np.random.default_rng(seed)).human_start.shape == (20, 2)


def test_overfull_circle_raises_a_clear_bounded_error():
    t0 = time.perf_counter()
    with pytest.raises(CrowdPlacementError, match="fewer humans or a larger circle"):
        sample_scenario(ScenarioConfig(num_humans=40, max_tries=500, max_restarts=3), np.random.default_rng(0))
    assert time.perf_counter() - t0 < 30  # bounded, never CrowdNav's endless loop


def test_bad_config_names_the_field():
    with pytest.raises(ValueError, match="kind"):
        ScenarioConfig(kind="triangle")
    with pytest.raises(ValueError, match="num_humans"):
        ScenarioConfig(num_humans=-1)
