"""The batched kinematic world: CrowdNav outcome order, rewards, metrics, determinism."""

from dataclasses import asdict

import numpy as np
import pytest

from policies.baselines import OrcaPolicy, StraightPolicy
from policies.nets import joint_features
from twin.crowd.kinematic import KinematicWorld, WorldConfig
from twin.crowd.scenarios import ScenarioConfig


def rollout(world, policy, steps=200):
    obs = world.reset(seed=5)
    out = []
    for _ in range(steps):
        obs, r, te, tr, info = world.step(policy.act(obs))
        out.append((obs.human_pos.copy(), r.copy(), te.copy(), tr.copy(), world.robot_pos.copy()))
    return out


def test_same_seed_gives_bit_identical_rollouts():
    cfg = WorldConfig(scenario=ScenarioConfig(num_humans=6), visibility="mixed", num_envs=16)
    a = rollout(KinematicWorld(cfg), OrcaPolicy())
    b = rollout(KinematicWorld(cfg), OrcaPolicy())
    assert len(a) == len(b) > 0
    for x, y in zip(a, b, strict=True):
        assert len(x) == len(y)
        for u, v in zip(x, y, strict=True):
            np.testing.assert_array_equal(u, v)


def test_two_seeds_differ_and_observations_are_copies():
    w = KinematicWorld(WorldConfig(num_envs=2))
    o1 = w.reset(seed=1)
    o2 = KinematicWorld(WorldConfig(num_envs=2)).reset(seed=2)
    assert not np.allclose(o1.human_pos, o2.human_pos)
    before = o1.human_pos.copy()
    w.step(np.zeros((2, 2)))
    np.testing.assert_array_equal(o1.human_pos, before)


def test_episode_does_not_depend_on_batch_size_or_slot():
    cfg = WorldConfig(scenario=ScenarioConfig(num_humans=5), visibility="invisible", autoreset=False)
    big = KinematicWorld(WorldConfig(**{**cfg.__dict__, "num_envs": 8}))
    obs = big.reset(seed=3, episode_ids=np.arange(8))
    recs = []
    while not big.all_done:
        obs, *_, info = big.step(OrcaPolicy().act(obs))
        recs += info["episodes"]
    single = KinematicWorld(WorldConfig(**{**cfg.__dict__, "num_envs": 1}))
    obs = single.reset(seed=3, episode_ids=[5])
    while not single.all_done:
        obs, *_, info = single.step(OrcaPolicy().act(obs))
        if info["episodes"]:
            rec = info["episodes"][0]
    np.testing.assert_equal(asdict(rec), asdict(next(r for r in recs if r.episode_id == 5)))  # NaN-safe


def test_no_humans_straight_line_reaches_goal_in_crowdnav_time():
    w = KinematicWorld(WorldConfig(scenario=ScenarioConfig(num_humans=0), num_envs=1, autoreset=False))
    obs = w.reset(seed=0)
    while not w.all_done:
        obs, r, te, tr, info = w.step(StraightPolicy().act(obs))
    rec = info["episodes"][0]
    # 8 m at 1 m/s; the goal counts as reached when the end position is within the 0.3 m radius.
    assert rec.success and rec.time_to_goal_s == pytest.approx(7.75)
    # Only the final step is rewarded: gamma^(t dt v_pref) with t = 30.
    assert rec.discounted_return == pytest.approx(0.9 ** (30 * 0.25))
    assert rec.path_length_m == pytest.approx(7.75)


def test_timeout_at_crowdnav_24_seconds():
    w = KinematicWorld(WorldConfig(scenario=ScenarioConfig(num_humans=0), num_envs=1, autoreset=False))
    w.reset(seed=0)
    steps = 0
    while not w.all_done:
        _, r, te, tr, info = w.step(np.zeros((1, 2)))
        steps += 1
    assert tr[0] and not te[0] and r[0] == 0.0
    assert steps == 97 and info["episodes"][0].timeout  # times 0, 0.25, ..., 24.0 -> 97 steps


def _head_on_world(visible):
    w = KinematicWorld(WorldConfig(scenario=ScenarioConfig(num_humans=1), num_envs=1, autoreset=False,
                                   visibility="visible" if visible else "invisible"))
    w.reset(seed=0)
    w.human_pos[:] = [[0.0, 0.5]]  # 1 m straight ahead of... the robot is placed right behind
    w.robot_pos[:] = [[0.0, -0.5]]
    w.human_goal[:] = [[0.0, -4.0]]
    return w


def test_collision_beats_goal_and_is_penalised():
    w = _head_on_world(visible=False)
    w.robot_goal[:] = [[0.0, -0.2]]  # goal would be reached, but the human is hit on the way
    w.human_pos[:] = [[0.0, 0.05]]  # surface gap 0 - 0.05 m: a collision during the step
    w.robot_vel[:] = 0.0
    _, r, te, tr, info = w.step(np.array([[0.0, 1.0]]))
    assert te[0] and r[0] == -0.25 and info["episodes"][0].collision


def test_discomfort_reward_is_paper_eq1():
    w = _head_on_world(visible=False)
    # Surface distance 0.1 m, nobody moves: reward -0.1 + 0.1/2 = -0.05.
    w.human_pos[:] = [[0.0, 0.2]]
    w.robot_pos[:] = [[0.0, -0.5]]
    w.human_vel[:] = 0.0
    _, r, te, tr, _ = w.step(np.zeros((1, 2)))
    assert r[0] == pytest.approx(-0.1 + 0.1 / 2) and not te[0]


def test_actions_are_clipped_to_v_pref_and_validated():
    w = KinematicWorld(WorldConfig(scenario=ScenarioConfig(num_humans=0), num_envs=1))
    w.reset(seed=0)
    w.step(np.array([[3.0, 4.0]]))
    np.testing.assert_allclose(w.robot_vel, [[0.6, 0.8]])
    with pytest.raises(ValueError, match="shape"):
        w.step(np.zeros((2, 2)))
    with pytest.raises(ValueError, match="NaN"):
        w.step(np.array([[np.nan, 0.0]]))


def test_autoreset_returns_first_observation_and_final_obs():
    w = KinematicWorld(WorldConfig(scenario=ScenarioConfig(num_humans=0), num_envs=2, autoreset=True))
    obs = w.reset(seed=0)
    for _ in range(40):
        obs, r, te, tr, info = w.step(StraightPolicy().act(obs))
        if te.any():
            break
    assert te.all()
    assert np.allclose(info["final_obs"].goal_dist, 0.25)
    assert np.allclose(obs.goal_dist, 8.0)  # new episodes start 8 m from the goal
    assert sorted(w.episode_id.tolist()) == [2, 3]


def test_navstate_is_goal_aligned():
    w = KinematicWorld(WorldConfig(scenario=ScenarioConfig(num_humans=3), num_envs=1))
    obs = w.reset(seed=0)
    w.robot_pos[:] = [[1.0, 1.0]]
    w.robot_goal[:] = [[1.0, 3.0]]  # goal straight "north": goal-frame x = world y
    w.human_pos[0, 0] = [0.0, 1.0]  # 1 m "west" of the robot -> goal frame (0, +1)
    obs = w.observe()
    assert obs.goal_dist[0] == pytest.approx(2.0)
    np.testing.assert_allclose(obs.human_pos[0, 0], [0.0, 1.0], atol=1e-6)
    assert joint_features(obs).shape == (1, 3, 13)


def test_orca_robot_reproduces_crowdnav_visible_and_invisible():
    """CrowdNav's ORCA robot: invisible 0.43 success, visible 1.00 (500 episodes there; 200 here)."""
    from twin.eval.runner import evaluate

    inv = evaluate(OrcaPolicy(), WorldConfig(visibility="invisible"), episodes=200, seed=0, progress=False)
    vis = evaluate(OrcaPolicy(), WorldConfig(visibility="visible"), episodes=200, seed=0, progress=False)
    lo, hi = inv.summary["success_rate"]["ci95"]
    assert lo <= 0.43 <= hi  # CrowdNav's figure inside our 95% interval, not widened (200 here: [0.335, 0.469])
    assert vis.summary["success_rate"]["mean"] >= 0.99


def test_fused_step_matches_the_public_human_model():
    """The world's compiled step moves humans exactly as twin.crowd.humans.human_velocities says."""
    from twin.crowd.humans import HumanModel, human_velocities

    for visibility in ("visible", "invisible"):
        w = KinematicWorld(WorldConfig(scenario=ScenarioConfig(num_humans=7), num_envs=6, visibility=visibility))
        obs = w.reset(seed=9)
        for _ in range(12):
            act = OrcaPolicy().act(obs)
            gt = w.ground_truth()
            expected = human_velocities(HumanModel(), gt.robot_pos, gt.robot_vel, gt.human_pos, gt.human_vel,
                                        gt.human_goal, gt.robot_visible, w.human_radius, w.robot_radius)
            obs, r, te, tr, info = w.step(act)
            keep = ~(te | tr)
            np.testing.assert_allclose(w.human_vel[keep], expected[keep], atol=1e-12)
