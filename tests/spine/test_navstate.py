"""The public NavState builder equals the kinematic world's observations bit for bit."""

import numpy as np
import pytest

from twin.contracts import NavState
from twin.crowd.kinematic import KinematicWorld, WorldConfig
from twin.crowd.scenarios import ScenarioConfig
from twin.navstate import build_navstate

_FIELDS = ("goal_dist", "v_pref", "robot_radius", "robot_vel", "goal_heading",
           "human_pos", "human_vel", "human_radius", "human_mask")


def _legacy_observe(world: KinematicWorld) -> NavState:
    """The kinematic world's private ``_observe`` as it was before the public builder (frozen copy)."""
    robot_pos, robot_goal, robot_vel = world.robot_pos, world.robot_goal, world.robot_vel
    b, n, h = robot_pos.shape[0], world.human_pos.shape[1], world.config.max_humans or world.human_pos.shape[1]
    to_goal = robot_goal - robot_pos
    heading = np.arctan2(to_goal[:, 1], to_goal[:, 0])
    c, s = np.cos(heading), np.sin(heading)

    def rot(v):
        shape = (b,) + (1,) * (v.ndim - 2)
        cc, ss = c.reshape(shape), s.reshape(shape)
        return np.stack([cc * v[..., 0] + ss * v[..., 1], -ss * v[..., 0] + cc * v[..., 1]], axis=-1)

    human_pos = np.zeros((b, h, 2), np.float32)
    human_vel = np.zeros((b, h, 2), np.float32)
    human_radius = np.zeros((b, h), np.float32)
    mask = np.zeros((b, h), bool)
    if n:
        human_pos[:, :n] = rot(world.human_pos - robot_pos[:, None, :])
        human_vel[:, :n] = rot(world.human_vel)
        human_radius[:, :n] = world.human_radius
        mask[:, :n] = True
    return NavState(
        goal_dist=np.linalg.norm(to_goal, axis=1).astype(np.float32),
        v_pref=np.full(b, world.config.v_pref_mps, np.float32),
        robot_radius=np.full(b, world.robot_radius, np.float32),
        robot_vel=rot(robot_vel).astype(np.float32), goal_heading=heading,
        human_pos=human_pos, human_vel=human_vel, human_radius=human_radius, human_mask=mask,
    )


def _assert_identical(a: NavState, b: NavState) -> None:
    for name in _FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype, name
        assert x.shape == y.shape, name
        assert np.array_equal(x, y), name  # bit for bit, not allclose


@pytest.mark.parametrize("kind,humans,max_humans", [("circle", 5, None), ("square", 12, 20), ("circle", 0, 3)])
def test_builder_equals_world_observations_on_random_rollouts(kind, humans, max_humans):
    world = KinematicWorld(WorldConfig(scenario=ScenarioConfig(kind=kind, num_humans=humans), num_envs=64,
                                       max_humans=max_humans, visibility="mixed"))
    obs = world.reset(seed=11)
    rng = np.random.default_rng(3)
    for _ in range(30):
        gt = world.ground_truth()
        built = build_navstate(gt.robot_pos, gt.robot_vel, gt.robot_goal, gt.human_pos, gt.human_vel,
                               world.human_radius, v_pref=world.config.v_pref_mps,
                               robot_radius=world.robot_radius, max_humans=max_humans)
        _assert_identical(built, _legacy_observe(world))
        _assert_identical(obs, _legacy_observe(world))
        obs, *_ = world.step(rng.uniform(-1.2, 1.2, size=(64, 2)))


def test_unbatched_input_gives_a_batch_of_one_and_masks_zero_their_slots():
    s = build_navstate([0.0, -4.0], [0.0, 1.0], [0.0, 4.0], [[1.0, 0.0], [-2.0, 1.0]], [[0.0, -1.0], [0.5, 0.0]],
                       [0.3, 0.4], [True, False], v_pref=1.0, robot_radius=0.3, max_humans=4)
    assert s.batch_size == 1 and s.max_humans == 4
    # Goal straight ahead along +y: the goal frame's x is world +y, its y is world -x.
    np.testing.assert_allclose(s.human_pos[0, 0], [4.0, -1.0], atol=1e-6)
    np.testing.assert_allclose(s.robot_vel[0], [1.0, 0.0], atol=1e-6)
    assert s.goal_dist[0] == pytest.approx(8.0)
    assert s.human_mask[0].tolist() == [True, False, False, False]
    assert not s.human_pos[0, 1:].any() and not s.human_radius[0, 1:].any()


def test_builder_rejects_bad_input():
    with pytest.raises(ValueError, match="max_humans"):
        build_navstate([0, 0], [0, 0], [0, 1], np.zeros((3, 2)), np.zeros((3, 2)), np.full(3, 0.3),
                       v_pref=1.0, robot_radius=0.3, max_humans=2)
    with pytest.raises(ValueError, match="human_vel_world"):
        build_navstate([0, 0], [0, 0], [0, 1], np.zeros((3, 2)), np.zeros((2, 2)), np.full(3, 0.3),
                       v_pref=1.0, robot_radius=0.3)
    with pytest.raises(ValueError, match="NaN"):
        build_navstate([0, np.nan], [0, 0], [0, 1], np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0),
                       v_pref=1.0, robot_radius=0.3)
