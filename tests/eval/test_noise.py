"""Per-(seed, episode, step) policy noise and the shared draw_noise."""

import numpy as np
import pytest
import torch

from policies.batch_invariance import padded_rows
from policies.noise import draw_noise
from twin.noise import EpisodeNoise, check_seed


def test_a_row_depends_only_on_its_seed_episode_and_step():
    batch = EpisodeNoise(5, np.arange(40), 7).standard_normal((100, 2))
    assert batch.shape == (40, 100, 2) and batch.dtype == np.float32
    alone = EpisodeNoise(5, np.array([13]), 7).standard_normal((100, 2))
    mixed = EpisodeNoise(5, np.array([2, 13, 39]), np.array([7, 7, 3])).standard_normal((100, 2))
    np.testing.assert_array_equal(alone[0], batch[13])
    np.testing.assert_array_equal(mixed[1], batch[13])
    np.testing.assert_array_equal(mixed[0], batch[2])
    assert not np.array_equal(mixed[2], batch[39])  # another step
    assert not np.array_equal(EpisodeNoise(6, [13], 7).standard_normal((100, 2))[0], batch[13])  # another seed
    assert not np.array_equal(batch[0], batch[1])


def test_successive_draws_differ_and_replay():
    a = EpisodeNoise(1, np.arange(3), 0)
    first, second = a.standard_normal(4), a.standard_normal(4)
    assert not np.array_equal(first, second)
    b = EpisodeNoise(1, np.arange(3), 0)
    np.testing.assert_array_equal(b.standard_normal(4), first)
    np.testing.assert_array_equal(b.standard_normal(4), second)


def test_draws_are_standard_normal():
    x = EpisodeNoise(0, np.arange(500), 3).standard_normal((100, 2)).astype(np.float64).ravel()
    assert abs(x.mean()) < 0.01 and abs(x.std() - 1.0) < 0.01
    assert abs(np.mean(np.abs(x) < 1.0) - 0.6827) < 0.005
    # consecutive values are uncorrelated (Box-Muller pairs included)
    assert abs(np.corrcoef(x[0::2], x[1::2])[0, 1]) < 0.01


@pytest.mark.parametrize("seed", [-1, 2**63, 2**64, 1.5, "3", True])
def test_seeds_outside_the_keyed_range_are_refused(seed):
    with pytest.raises(ValueError, match="seed"):
        check_seed(seed)


def test_seed_range_edges_are_distinct():
    assert check_seed(0) == 0 and check_seed(2**63 - 1) == 2**63 - 1
    top = EpisodeNoise(2**63 - 1, [0], 0).standard_normal(8)
    assert not np.array_equal(top, EpisodeNoise(0, [0], 0).standard_normal(8))


def test_draw_noise_accepts_every_generator_kind():
    rows = EpisodeNoise(2, np.arange(4), 1)
    t = draw_noise((4, 3, 2), rows)
    assert t.dtype == torch.float32 and t.shape == (4, 3, 2)
    np.testing.assert_array_equal(t.numpy(), EpisodeNoise(2, np.arange(4), 1).standard_normal((3, 2)))
    with pytest.raises(ValueError, match="rows"):
        draw_noise((5, 3, 2), EpisodeNoise(2, np.arange(4), 1))
    assert torch.equal(draw_noise((2, 3), 7), draw_noise((2, 3), np.random.default_rng(7)))
    assert torch.equal(draw_noise((2, 3), torch.Generator().manual_seed(1)),
                       torch.randn((2, 3), generator=torch.Generator().manual_seed(1)))
    with pytest.raises(TypeError, match="generator"):
        draw_noise((2, 3), "seed")


def test_padded_rows():
    assert padded_rows(1).tolist() == [0] * 16
    assert padded_rows(16).tolist() == list(range(16))
    rows = padded_rows(17)
    assert len(rows) == 32 and rows[:17].tolist() == list(range(17)) and set(rows[17:]) == {16}
