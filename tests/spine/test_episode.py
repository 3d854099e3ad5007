"""The compiled world kernel follows the plain-numpy episode rules exactly; the rules themselves."""

import numpy as np
import pytest

from twin.crowd.kinematic import KinematicWorld, WorldConfig
from twin.crowd.scenarios import ScenarioConfig
from twin.episode import (
    COLLISION,
    ONGOING,
    SUCCESS,
    TIMEOUT,
    EpisodeAccumulator,
    EpisodeRules,
    closest_approach,
    step_outcome,
)


@pytest.mark.parametrize("kind,humans,seed,expect", [("circle", 5, 0, {"success", "collision"}),
                                                     ("circle", 10, 1, {"collision"}),
                                                     ("square", 20, 2, {"success", "collision"})])
def test_kernel_matches_reference_on_random_trajectories(kind, humans, seed, expect):
    b = 48
    cfg = WorldConfig(scenario=ScenarioConfig(kind=kind, num_humans=humans), num_envs=b, autoreset=False,
                      visibility="mixed")
    world = KinematicWorld(cfg)
    world.reset(seed=seed)
    rules = cfg.rules
    acc = EpisodeAccumulator(rules, b)
    rng = np.random.default_rng(seed)
    goal_dir = None
    records = {}
    for _ in range(120):
        if world.all_done:
            break
        gt = world.ground_truth()
        active = world.active.copy()
        # Noisy go-to-goal: reaches goals, collides and times out, so every branch is exercised.
        to_goal = gt.robot_goal - gt.robot_pos
        goal_dir = to_goal / np.maximum(np.linalg.norm(to_goal, axis=1, keepdims=True), 1e-9)
        act = goal_dir * rng.uniform(0.6, 1.2, (b, 1)) + rng.normal(0, 0.3, (b, 2))
        speed = np.linalg.norm(act, axis=1, keepdims=True)
        act_clipped = np.where(speed > cfg.v_pref_mps, act * cfg.v_pref_mps / np.maximum(speed, 1e-12), act)
        dmin = closest_approach(gt.robot_pos, act_clipped, gt.human_pos, gt.human_vel, world.human_radius,
                                world.robot_radius, cfg.time_step_s)
        goal_after = np.linalg.norm(gt.robot_pos + act_clipped * cfg.time_step_s - gt.robot_goal, axis=1)
        outcome, reward, discomfort = step_outcome(rules, gt.time_s, dmin, goal_after, world.robot_radius)
        _, r_kernel, terminated, truncated, info = world.step(act)
        idx = np.nonzero(active)[0]
        np.testing.assert_allclose(r_kernel[idx], reward[idx], rtol=0, atol=1e-12)
        assert np.array_equal(terminated[idx], np.isin(outcome[idx], (COLLISION, SUCCESS)))
        assert np.array_equal(truncated[idx], outcome[idx] == TIMEOUT)
        acc.add(idx, reward[idx], discomfort[idx], dmin[idx], np.linalg.norm(act_clipped[idx], axis=1) * 0.25)
        for rec in info["episodes"]:
            slot = int(np.nonzero(world.episode_id == rec.episode_id)[0][0])
            ref = acc.record(slot, outcome=int(outcome[slot]), episode_id=rec.episode_id, seed=seed,
                             scenario=kind, num_humans=humans, robot_visible=rec.robot_visible)
            records[rec.episode_id] = (rec, ref)
    assert len(records) == b
    kinds = set()
    for rec, ref in records.values():
        for name in ("success", "collision", "timeout", "steps"):
            assert getattr(rec, name) == getattr(ref, name), name
        for name in ("duration_s", "discounted_return", "discomfort_frequency", "min_distance_m", "path_length_m"):
            assert getattr(rec, name) == pytest.approx(getattr(ref, name), rel=1e-9, abs=1e-9), name
        kinds.add("success" if rec.success else "collision" if rec.collision else "timeout")
    assert expect <= kinds


def test_outcome_order_and_reward_of_eq1():
    rules = EpisodeRules()
    # Timeout beats collision; collision beats goal; goal beats discomfort.
    time = np.array([24.0, 1.0, 1.0, 1.0, 1.0])
    dmin = np.array([-0.1, -0.1, 0.1, 0.1, 0.5])
    goal_after = np.array([0.1, 0.1, 0.1, 1.0, 1.0])
    outcome, reward, discomfort = step_outcome(rules, time, dmin, goal_after, 0.3)
    assert outcome.tolist() == [TIMEOUT, COLLISION, SUCCESS, ONGOING, ONGOING]
    np.testing.assert_allclose(reward, [0.0, -0.25, 1.0, -0.1 + 0.1 / 2, 0.0])
    assert discomfort.tolist() == [False, False, False, True, False]
    assert rules.step_discount == pytest.approx(0.9 ** 0.25)


def test_closest_approach_sees_a_pass_through_within_the_step():
    # A human crossing the robot's path mid-step: the end points are far apart, the middle is not.
    d = closest_approach(np.zeros((1, 2)), np.zeros((1, 2)), np.array([[[-2.0, 0.0]]]), np.array([[[16.0, 0.0]]]),
                         np.array([[0.3]]), 0.3, 0.25)
    assert d[0] == pytest.approx(-0.6)
    assert np.isinf(closest_approach(np.zeros((2, 2)), np.zeros((2, 2)), np.zeros((2, 0, 2)), np.zeros((2, 0, 2)),
                                     np.zeros((2, 0)), 0.3, 0.25)).all()


def test_rules_are_validated():
    with pytest.raises(ValueError, match="EpisodeRules.time_step_s"):
        EpisodeRules(time_step_s=float("nan"))
    with pytest.raises(ValueError, match="EpisodeRules.gamma"):
        EpisodeRules(gamma=0.0)
