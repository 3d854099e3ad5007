"""ORCA against RVO2 (pyrvo), ORCA properties, and input validation."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from twin.crowd.orca import compute_velocities

pyrvo = pytest.importorskip("pyrvo", reason="pyrvo (RVO2) is the reference ORCA; install the dev extra")

KW = dict(time_step=0.25, neighbor_dist=10.0, max_neighbors=10, time_horizon=5.0)


def rvo2_velocities(pos, vel, pref, radii, speeds, *, time_step, neighbor_dist, max_neighbors, time_horizon):
    sim = pyrvo.RVOSimulator()
    sim.set_time_step(time_step)
    for i in range(len(pos)):
        sim.add_agent(tuple(pos[i]), neighbor_dist, max_neighbors, time_horizon, time_horizon,
                      float(radii[i]), float(speeds[i]), tuple(vel[i]))
        sim.set_agent_pref_velocity(i, tuple(pref[i]))
    sim.do_step()
    return np.array([[sim.get_agent_velocity(i).x, sim.get_agent_velocity(i).y] for i in range(len(pos))])


def random_states(count, seed):
    """Random states of 2-30 agents; the 1 m spread packs agents densely, with many overlaps."""
    rng = np.random.default_rng(seed)
    for _ in range(count):
        n = int(rng.integers(2, 31))
        spread = rng.choice([1.0, 3.0, 8.0])
        yield (rng.uniform(-spread, spread, (n, 2)), rng.uniform(-1, 1, (n, 2)), rng.uniform(-1.5, 1.5, (n, 2)),
               rng.uniform(0.2, 0.5, n), rng.uniform(0.5, 1.5, n))


def test_matches_rvo2_on_random_states():
    errors, infeasible, speeds_ok = [], [], []
    n_overlapping = 0
    for pos, vel, pref, radii, speeds in random_states(300, seed=0):
        ours, inf = compute_velocities(pos, vel, pref, radii, speeds, **KW, return_infeasible=True)
        ref = rvo2_velocities(pos, vel, pref, radii, speeds, **KW)
        errors.append(np.linalg.norm(ours - ref, axis=1))
        infeasible.append(inf)
        speeds_ok.append(np.linalg.norm(ref, axis=1) <= speeds * (1 + 1e-5))
        d = np.linalg.norm(pos[:, None] - pos[None], axis=-1) + np.eye(len(pos)) * 1e9
        n_overlapping += int(np.any(d < radii[:, None] + radii[None]))
    err, inf, ref_ok = map(np.concatenate, (errors, infeasible, speeds_ok))
    assert n_overlapping > 50, "the state distribution must include overlapping agents"
    assert np.mean(err <= 1e-4) >= 0.99
    # Every larger difference is an infeasible program solved by linearProgram3 (dense overlaps),
    # which is ill-conditioned: RVO2's float32 arithmetic drifts there, and sometimes even leaves
    # its own speed disc. Bound those: within the two speed discs unless RVO2 broke its limit.
    beyond = err > 1e-4
    assert np.all(inf[beyond]), "a feasible ORCA program differed from RVO2 by more than 1e-4"
    assert np.mean(beyond[inf]) < 0.02
    assert np.all(err[beyond & ref_ok] <= 2 * 1.5)


def test_matches_rvo2_batched_equals_single():
    states = list(random_states(8, seed=1))
    n = min(len(s[0]) for s in states)
    batch = [np.stack([s[k][:n] for s in states]) for k in range(5)]
    out = compute_velocities(*batch, **KW)
    for b in range(len(states)):
        single = compute_velocities(*[x[b] for x in batch], **KW)
        np.testing.assert_array_equal(out[b], single)


def test_neighbor_limit_and_distance_follow_rvo2():
    pos, vel, pref, radii, speeds = next(random_states(1, seed=7))
    for nd, mn in ((2.0, 3), (10.0, 1), (0.5, 10), (10.0, 0)):
        kw = dict(KW, neighbor_dist=nd, max_neighbors=mn)
        np.testing.assert_allclose(compute_velocities(pos, vel, pref, radii, speeds, **kw),
                                   rvo2_velocities(pos, vel, pref, radii, speeds, **kw), atol=1e-4)


def test_no_neighbours_gives_preferred_velocity_clipped():
    pos = np.array([[0.0, 0.0], [50.0, 0.0]])
    pref = np.array([[3.0, 4.0], [0.1, 0.2]])
    out = compute_velocities(pos, np.zeros((2, 2)), pref, np.full(2, 0.3), np.ones(2), **KW)
    np.testing.assert_allclose(out, [[0.6, 0.8], [0.1, 0.2]])


def test_hidden_agent_is_ignored_by_others():
    pos = np.array([[0.0, 0.0], [1.0, 0.0]])
    pref = np.array([[1.0, 0.0], [-1.0, 0.0]])
    out = compute_velocities(pos, np.zeros((2, 2)), pref, np.full(2, 0.3), np.ones(2), **KW,
                             visible_to_others=np.array([False, True]))
    np.testing.assert_allclose(out[1], [-1.0, 0.0])  # agent 1 does not see agent 0
    assert out[0][0] < 1.0  # agent 0 still avoids agent 1


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(2, 12))
def test_speed_never_exceeds_max_speed(seed, n):
    rng = np.random.default_rng(seed)
    speeds = rng.uniform(0.2, 1.5, n)
    out = compute_velocities(rng.uniform(-2, 2, (n, 2)), rng.uniform(-1, 1, (n, 2)), rng.uniform(-3, 3, (n, 2)),
                             rng.uniform(0.1, 0.5, n), speeds, **KW)
    assert np.all(np.linalg.norm(out, axis=1) <= speeds * (1 + 1e-9))


@settings(max_examples=40, deadline=None)
@given(offset=st.floats(-0.25, 0.25), gap=st.floats(2.0, 8.0), speed=st.floats(0.3, 1.5))
def test_two_agents_head_on_never_overlap(offset, gap, speed):
    pos = np.array([[-gap / 2, 0.0], [gap / 2, offset]])
    goal = -pos
    vel = np.zeros((2, 2))
    radii = np.full(2, 0.3)
    dt = 0.25
    for _ in range(int(3 * gap / speed / dt)):
        to_goal = goal - pos
        dist = np.linalg.norm(to_goal, axis=1, keepdims=True)
        pref = np.where(dist > 1e-9, to_goal / np.maximum(dist, 1e-9) * speed, 0.0)
        vel = compute_velocities(pos, vel, pref, radii, np.full(2, speed), **dict(KW, time_step=dt))
        pos = pos + vel * dt
        assert np.linalg.norm(pos[0] - pos[1]) >= 0.6 - 1e-6


@pytest.mark.parametrize(
    "field, value, match",
    [
        ("positions", np.zeros((3, 3)), "positions"),
        ("velocities", np.zeros((2, 2)), "velocities"),
        ("radii", -np.ones(3), "radii"),
        ("max_speeds", np.ones(2), "max_speeds"),
        ("preferred_velocities", np.full((3, 2), np.nan), "preferred_velocities"),
        ("positions", np.array([[0, 0], [1, np.inf], [2, 2]], float), "positions"),
    ],
)
def test_bad_input_names_the_argument(field, value, match):
    args = dict(positions=np.zeros((3, 2)) + np.arange(3)[:, None], velocities=np.zeros((3, 2)),
                preferred_velocities=np.zeros((3, 2)), radii=np.full(3, 0.3), max_speeds=np.ones(3))
    args[field] = value
    with pytest.raises(ValueError, match=match):
        compute_velocities(**args, **KW)


def test_bad_parameters_raise():
    args = (np.zeros((2, 2)), np.zeros((2, 2)), np.zeros((2, 2)), np.full(2, 0.3), np.ones(2))
    for bad in (dict(KW, time_step=0.0), dict(KW, time_horizon=-1.0), dict(KW, max_neighbors=-1),
                dict(KW, neighbor_dist=-1.0)):
        with pytest.raises(ValueError):
            compute_velocities(*args, **bad)
