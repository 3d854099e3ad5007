"""n-step transitions from auto-resetting batched environments."""

from __future__ import annotations

import numpy as np

from policies.teacher.replay import NStepAccumulator, ReplayBuffer


def _state(value: float, envs: int = 1):
    return (np.full((envs, 6), value, np.float32), np.full((envs, 2, 5), value, np.float32), np.ones((envs, 2), bool))


def _run(term_last: bool):
    acc = NStepAccumulator(1, n_step=3)
    g = np.array([0.5])
    out = []
    rewards = [1.0, 2.0, 3.0, 4.0]
    for i, r in enumerate(rewards):
        last = i == len(rewards) - 1
        b = acc.step(_state(i), np.array([[i, 0]], np.float32), np.array([r]), g,
                     np.array([last and term_last]), np.array([last and not term_last]),
                     _state(100 + i) if last else _state(i + 1), _state(i + 1))
        if b is not None:
            out.append(b)
    return out


def test_nstep_returns_and_bootstrap():
    out = _run(term_last=True)
    # step 2 completes the transition of step 0; step 3 ends the episode and flushes steps 1..3.
    assert [len(b) for b in out] == [1, 3]
    first = out[0]
    np.testing.assert_allclose(first.ret, [1 + 0.5 * 2 + 0.25 * 3])
    np.testing.assert_allclose(first.discount, [0.125])
    assert first.next_robot[0, 0] == 3.0
    flush = out[1]
    np.testing.assert_allclose(flush.ret, [2 + 0.5 * 3 + 0.25 * 4, 3 + 0.5 * 4, 4])
    np.testing.assert_allclose(flush.discount, [0, 0, 0])  # terminated: no bootstrap
    assert np.all(flush.next_robot[:, 0] == 4.0)  # the final observation, not the reset one


def test_timeout_keeps_bootstrap():
    flush = _run(term_last=False)[1]
    np.testing.assert_allclose(flush.discount, [0.125, 0.25, 0.5])


def test_buffer_ring_and_save_load(tmp_path):
    buf = ReplayBuffer(5, 2)
    for out in _run(True) + _run(False):
        buf.add(out)
    assert len(buf) == 5
    buf.save(tmp_path / "r.npz")
    other = ReplayBuffer(5, 2)
    other.load(tmp_path / "r.npz")
    a = buf.sample(8, np.random.default_rng(0))
    b = other.sample(8, np.random.default_rng(0))
    np.testing.assert_array_equal(a.ret, b.ret)
    np.testing.assert_array_equal(a.humans, b.humans)
