"""Shared fixtures of the policy tests: small random NavStates and a tiny teacher config."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from policies.nets import EncoderConfig
from policies.teacher.model import TeacherConfig
from twin.contracts import NavState

# One thread: the machine's second core is busy with other work, and tiny nets gain nothing from two.
torch.set_num_threads(1)


def random_state(batch: int, humans: int, rng: np.random.Generator, *, masked: float = 0.3) -> NavState:
    mask = rng.random((batch, humans)) > masked
    pos = rng.uniform(-5, 5, (batch, humans, 2)).astype(np.float32)
    vel = rng.uniform(-1, 1, (batch, humans, 2)).astype(np.float32)
    radius = np.full((batch, humans), 0.3, np.float32)
    pos[~mask] = 0.0
    vel[~mask] = 0.0
    radius[~mask] = 0.0
    return NavState(
        goal_dist=rng.uniform(0.5, 8.0, batch).astype(np.float32),
        v_pref=np.ones(batch, np.float32),
        robot_radius=np.full(batch, 0.3, np.float32),
        robot_vel=rng.uniform(-1, 1, (batch, 2)).astype(np.float32),
        goal_heading=rng.uniform(-np.pi, np.pi, batch),
        human_pos=pos, human_vel=vel, human_radius=radius, human_mask=mask,
    )


def tiny_config(num_timesteps: int = 100) -> TeacherConfig:
    from policies.teacher.diffusion import ScheduleConfig

    enc = EncoderConfig(human_hidden=16, attention_hidden=16, feature_dim=16, embed_dim=16)
    return TeacherConfig(actor_encoder=enc, critic_encoder=enc, actor_hidden=(32, 32), critic_hidden=(32, 32),
                         time_embed_dim=8, schedule=ScheduleConfig(num_timesteps=num_timesteps))


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(0)


@pytest.fixture(autouse=True)
def _seed_torch_init():
    # Network initialisation draws from torch's global generator; pin it so tests are repeatable.
    torch.manual_seed(0)
    yield
