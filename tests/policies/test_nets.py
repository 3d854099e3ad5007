"""The SARL-style state encoder: CrowdNav layout, masking, permutation invariance."""

from __future__ import annotations

import numpy as np
import torch
from conftest import random_state

from policies.nets import EncoderConfig, StateEncoder, joint_features, joint_state, state_tensors


def test_joint_state_matches_navstate_layout(rng):
    state = random_state(7, 4, rng)
    np.testing.assert_allclose(joint_state(state_tensors(state)).numpy(), joint_features(state), rtol=1e-6, atol=1e-6)


def test_padded_slots_and_order_do_not_matter(rng):
    enc = StateEncoder(EncoderConfig())
    state = random_state(5, 6, rng)
    s = state_tensors(state)
    base = enc(s)
    garbage = s.humans.clone()
    garbage[~s.mask] = 123.0  # padded slots hold junk: must be ignored
    perm = torch.randperm(6, generator=torch.Generator().manual_seed(1))
    from policies.nets import StateTensors

    junk = enc(StateTensors(robot=s.robot, humans=garbage, mask=s.mask))
    permuted = enc(StateTensors(robot=s.robot, humans=garbage[:, perm], mask=s.mask[:, perm]))
    torch.testing.assert_close(junk, base)
    torch.testing.assert_close(permuted, base, rtol=1e-5, atol=1e-5)


def test_variable_crowd_size_and_empty_scene(rng):
    enc = StateEncoder(EncoderConfig())
    for humans in (0, 1, 30):
        state = random_state(3, humans, rng)
        out = enc(state_tensors(state))
        assert out.shape == (3, 128) and torch.isfinite(out).all()
    empty = random_state(2, 5, rng, masked=1.1)  # every slot padded
    assert torch.isfinite(enc(state_tensors(empty))).all()


def test_teacher_config_round_trips_the_critic_layernorm_and_defaults_it_for_old_configs():
    import torch

    from policies.teacher.model import TeacherConfig, TwinCritic

    cfg = TeacherConfig(critic_layernorm=True)
    d = cfg.to_dict()
    assert TeacherConfig.from_dict(d) == cfg
    d.pop("critic_layernorm")  # configs written before the option existed
    assert TeacherConfig.from_dict(d).critic_layernorm is False
    critic = TwinCritic(cfg)
    assert any(isinstance(m, torch.nn.LayerNorm) for m in critic.q1.modules())
    assert not any(isinstance(m, torch.nn.LayerNorm) for m in TwinCritic(TeacherConfig()).q1.modules())
