"""Schedule, samplers and the shared time convention of the teacher."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import random_state, tiny_config

from policies.nets import state_tensors
from policies.teacher.diffusion import (
    Schedule,
    ScheduleConfig,
    ddim_sample,
    ddpm_sample,
    sampling_timesteps,
)
from policies.teacher.model import Actor
from policies.teacher.policy import sample_actions


def test_sampling_timesteps_cover_the_chain():
    assert sampling_timesteps(100, 100) == list(range(99, -1, -1))
    assert sampling_timesteps(2, 100) == [99, 0]
    for k in (2, 3, 4, 5, 10, 37):
        levels = sampling_timesteps(k, 100)
        assert len(set(levels)) == k and levels[0] == 99 and levels[-1] == 0
        assert all(a > b for a, b in zip(levels, levels[1:], strict=False))
    with pytest.raises(ValueError, match="num_steps"):
        sampling_timesteps(0, 100)


def test_schedule_is_the_vp_chain():
    sch = Schedule(ScheduleConfig())
    assert sch.alpha_bar_np[0] > 0.99 and sch.alpha_bar_np[-1] < 0.01
    assert np.all(np.diff(sch.alpha_bar_np) < 0)


@pytest.mark.parametrize("k", [1, 2, 3, 5, 100])
def test_time_convention_oracle_recovers_the_data_point(k):
    """Training noises with add_noise(a, eps, t); an oracle eps for a point mass, evaluated with the
    samplers' t, must lead every sampler exactly back to that point (any off-by-one breaks it)."""
    sch = Schedule(ScheduleConfig())
    a0 = torch.tensor([[0.4, -0.7]]).repeat(6, 1)
    t = torch.arange(6) * 19
    eps = torch.randn((6, 2), generator=torch.Generator().manual_seed(0))
    x_t = sch.add_noise(a0, eps, t)

    def oracle(x, tt):
        ab = sch.alpha_bar[tt][:, None]
        return (x - ab.sqrt() * a0[: x.shape[0]]) / (1 - ab).sqrt()

    torch.testing.assert_close(oracle(x_t, t), eps)  # same convention as training
    noise = torch.randn((6, k, 2), generator=torch.Generator().manual_seed(1)) * 0.5
    torch.testing.assert_close(ddim_sample(oracle, noise, sch, k), a0, atol=1e-5, rtol=0)
    torch.testing.assert_close(ddpm_sample(oracle, noise, sch, k), a0, atol=1e-5, rtol=0)


@pytest.mark.parametrize("sampler,k", [("ddpm", 100), ("ddpm", 3), ("ddim", 100), ("ddim", 2)])
def test_sampler_shapes_box_and_determinism(rng, sampler, k):
    cfg = tiny_config()
    actor = Actor(cfg)
    sch = Schedule(cfg.schedule)
    s = state_tensors(random_state(9, 5, rng))
    noise = torch.randn((9, k, 2), generator=torch.Generator().manual_seed(2)) * 3.0
    a = sample_actions(actor, sch, s, noise, nfe=k, sampler=sampler)
    b = sample_actions(actor, sch, s, noise.clone(), nfe=k, sampler=sampler)
    assert a.shape == (9, 2) and a.abs().max() <= 1.0
    assert torch.equal(a, b)
    other = sample_actions(actor, sch, s, noise + 0.5, nfe=k, sampler=sampler)
    assert not torch.equal(a, other)


def test_ddpm_rejects_wrong_noise_shape():
    sch = Schedule(ScheduleConfig())
    with pytest.raises(ValueError, match="noise"):
        ddpm_sample(lambda x, t: x, torch.zeros(4, 3, 2), sch, 5)


def test_split_first_layer_equals_forward(rng):
    cfg = tiny_config()
    actor = Actor(cfg)
    s = state_tensors(random_state(4, 3, rng))
    x = torch.rand(4, 2) * 2 - 1
    t = torch.tensor([0, 5, 50, 99])
    z = actor.encode(s)
    torch.testing.assert_close(actor(s, x, t), actor.eps_from(actor.condition(z), x, t, actor.time_table()))
