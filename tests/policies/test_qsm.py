"""QSM losses: the gradient sign on a toy Q with a known maximum, the critic target, the RMS."""

from __future__ import annotations

import copy

import numpy as np
import torch
from conftest import random_state, tiny_config
from torch import nn

from policies.nets import state_tensors
from policies.teacher.diffusion import Schedule
from policies.teacher.model import Actor, TwinCritic
from policies.teacher.policy import sample_actions
from policies.teacher.qsm import RunningRMS, critic_loss, q_gradient, qsm_actor_loss

A_STAR = torch.tensor([0.5, -0.3])


class ToyCritic(nn.Module):
    """Q(s, a) = -|a - a*|^2 for every state (maximum at a*), with the TwinCritic interface."""

    def __init__(self) -> None:
        super().__init__()
        self.dummy = nn.Parameter(torch.zeros(()))

    def encoder(self, s):
        return torch.zeros((s.batch_size, 1))

    def heads(self, z, a):
        q = -((a - A_STAR) ** 2).sum(-1) + 0.0 * self.dummy
        return q, q


def test_q_gradient_points_to_the_maximum():
    s = state_tensors(random_state(4, 2, np.random.default_rng(0)))
    x = torch.tensor([[0.0, 0.0], [1.0, 1.0], [-1.0, 0.5], [0.5, -0.3]])
    g = q_gradient(ToyCritic(), s, x)
    torch.testing.assert_close(g, -2.0 * (x - A_STAR))


def _train(bc_coef: float, steps: int = 200) -> tuple[torch.Tensor, torch.Tensor]:
    cfg = tiny_config()
    actor = Actor(cfg)
    sch = Schedule(cfg.schedule)
    opt = torch.optim.Adam(actor.parameters(), lr=3e-3)
    s = state_tensors(random_state(64, 2, np.random.default_rng(1)))
    gen = torch.Generator().manual_seed(3)
    rms = RunningRMS()
    critic = ToyCritic()
    for _ in range(steps):
        buffer_actions = torch.rand((64, 2), generator=gen) * 2 - 1  # uniform behaviour in the box
        loss, _ = qsm_actor_loss(actor, critic, sch, s, buffer_actions, rms, q_coef=2.0, bc_coef=bc_coef,
                                 generator=gen)
        opt.zero_grad()
        loss.backward()
        opt.step()
    noise = torch.randn((64, 100, 2), generator=torch.Generator().manual_seed(4))
    return sample_actions(actor, sch, s, noise, nfe=100, sampler="ddpm"), buffer_actions


def test_qsm_moves_samples_toward_the_q_maximum():
    for bc_coef in (1.0, 0.0):
        actions, behaviour = _train(bc_coef)
        before = (behaviour - A_STAR).norm(dim=-1).mean()
        after = (actions - A_STAR).norm(dim=-1).mean()
        assert after < 0.5 * before, (bc_coef, float(after), float(before))
        # the mean action lies on the side of a*: the sign of the update is right
        assert actions[:, 0].mean() > 0.2 and actions[:, 1].mean() < -0.1


def test_critic_target_respects_termination():
    cfg = tiny_config()
    critic = TwinCritic(cfg)
    target = copy.deepcopy(critic)
    s = state_tensors(random_state(16, 3, np.random.default_rng(2)))
    a = torch.zeros((16, 2))
    ret = torch.linspace(-0.25, 1.0, 16)
    with torch.no_grad():
        q1, q2 = critic(s, a)
    # Critic == target and discount 0: the loss is the squared error to the rewards alone.
    loss, _ = critic_loss(critic, target, s, a, ret, torch.zeros(16), s, a)
    expected = ((q1 - ret) ** 2).mean() + ((q2 - ret) ** 2).mean()
    torch.testing.assert_close(loss, expected)


def test_running_rms():
    rms = RunningRMS(0.9)
    assert rms.value == 1.0
    for _ in range(50):
        rms.update(torch.full((10, 2), 3.0))
    assert abs(rms.value - 3.0 * 2**0.5) < 1e-6
    other = RunningRMS()
    other.load_state_dict(rms.state_dict())
    assert other.value == rms.value
