"""Checkpoints: exact round trip of actions, refusal of truncated or tampered files, packing."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from conftest import random_state, tiny_config

from policies.base import make_policy
from policies.checkpoint import CheckpointError, load_checkpoint, pack, save_checkpoint, unpack
from policies.teacher.model import Actor
from policies.teacher.policy import TeacherPolicy, load_teacher


def _save(tmp_path, actor: Actor, action_space: str | None = "disk"):
    stem = tmp_path / "teacher"
    meta = {"teacher_config": actor.config.to_dict()}
    if action_space is not None:
        meta["normalisation"] = {"action_space": action_space}
    save_checkpoint(stem, {f"actor.{k}": v for k, v in actor.state_dict().items()}, meta)
    return stem


@pytest.mark.parametrize("sampler,nfe", [("ddpm", 100), ("ddpm", 3), ("ddim", 5)])
def test_round_trip_reproduces_actions_exactly(tmp_path, rng, sampler, nfe):
    actor = Actor(tiny_config())
    stem = _save(tmp_path, actor)
    state = random_state(11, 5, rng)
    original = TeacherPolicy(actor, nfe=nfe, sampler=sampler)
    loaded = load_teacher(checkpoint=stem, nfe=nfe, sampler=sampler)
    assert loaded.nfe == nfe
    noise = np.random.default_rng(5).standard_normal((11, nfe, 2))
    a, b = original.act(state, noise=noise), loaded.act(state, noise=noise)
    assert a.shape == (11, 2) and a.dtype == np.float64
    np.testing.assert_array_equal(a, b)
    # the same seeded generator gives the same actions; the speed is within v_pref
    np.testing.assert_array_equal(original.act(state, generator=np.random.default_rng(7)),
                                  loaded.act(state, generator=np.random.default_rng(7)))
    np.testing.assert_array_equal(original.act(state, generator=torch.Generator().manual_seed(7)),
                                  loaded.act(state, generator=torch.Generator().manual_seed(7)))
    assert np.all(np.linalg.norm(a, axis=1) <= state.v_pref + 1e-6)


def test_checkpoints_without_an_action_space_load_as_the_legacy_box_clip(tmp_path, rng):
    actor = Actor(tiny_config())
    legacy = load_teacher(checkpoint=_save(tmp_path, actor, action_space=None), nfe=3)
    assert legacy.action_space == "box_clip"
    state = random_state(7, 3, rng)
    noise = np.random.default_rng(1).standard_normal((7, 3, 2))
    box = legacy.act_normalised(state, torch.as_tensor(noise, dtype=torch.float32)).astype(np.float64)
    c, s = np.cos(state.goal_heading), np.sin(state.goal_heading)
    expected = np.stack([c * box[:, 0] - s * box[:, 1], s * box[:, 0] + c * box[:, 1]], axis=1) * state.v_pref[:, None]
    np.testing.assert_allclose(legacy.act(state, noise=noise), expected, rtol=1e-6, atol=1e-7)


def test_actions_are_world_frame(rng):
    actor = Actor(tiny_config())
    policy = TeacherPolicy(actor, nfe=2, sampler="ddim")
    state = random_state(3, 2, rng)
    noise = np.random.default_rng(0).standard_normal((3, 2, 2))
    world = policy.act(state, noise=noise)
    goal = policy.act_normalised(state, torch.as_tensor(noise, dtype=torch.float32)).astype(np.float64)
    assert np.all(np.linalg.norm(goal, axis=1) <= 1.0 + 1e-6)
    c, s = np.cos(state.goal_heading), np.sin(state.goal_heading)
    expected = np.stack([c * goal[:, 0] - s * goal[:, 1], s * goal[:, 0] + c * goal[:, 1]], axis=1)
    np.testing.assert_allclose(world, expected * state.v_pref[:, None], rtol=1e-6, atol=1e-7)


def test_registry_builds_the_teacher(tmp_path):
    stem = _save(tmp_path, Actor(tiny_config()))
    policy = make_policy("teacher_qsm", nfe=4, checkpoint=stem)
    assert policy.name == "teacher_qsm" and policy.nfe == 4


def test_truncated_and_tampered_files_are_refused(tmp_path):
    stem = _save(tmp_path, Actor(tiny_config()))
    weights = tmp_path / "teacher.safetensors"
    blob = weights.read_bytes()
    weights.write_bytes(blob[: len(blob) // 2])
    with pytest.raises(CheckpointError, match="truncated"):
        load_teacher(checkpoint=stem)
    tampered = bytearray(blob)
    tampered[-3] ^= 0xFF
    weights.write_bytes(bytes(tampered))
    with pytest.raises(CheckpointError, match="modified"):
        load_teacher(checkpoint=stem)
    weights.write_bytes(blob)
    load_teacher(checkpoint=stem)  # intact again
    meta = tmp_path / "teacher.json"
    meta.write_text(meta.read_text()[:20])
    with pytest.raises(CheckpointError, match="not valid JSON"):
        load_teacher(checkpoint=stem)
    with pytest.raises(CheckpointError, match="does not exist"):
        load_checkpoint(tmp_path / "missing")


def test_pack_round_trips_optimizer_state(tmp_path):
    net = torch.nn.Linear(3, 2)
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    net(torch.ones(4, 3)).sum().backward()
    opt.step()
    tree, tensors = pack({"opt": opt.state_dict(), "gen": torch.Generator().manual_seed(3).get_state()})
    save_checkpoint(tmp_path / "state", tensors, {"tree": tree})
    tensors2, meta = load_checkpoint(tmp_path / "state")
    json.dumps(meta)
    state = unpack(meta["tree"], tensors2)
    opt2 = torch.optim.Adam(torch.nn.Linear(3, 2).parameters(), lr=1e-3)
    opt2.load_state_dict(state["opt"])
    for k, v in opt.state_dict()["state"][0].items():
        torch.testing.assert_close(opt2.state_dict()["state"][0][k], v)
    g = torch.Generator()
    g.set_state(state["gen"])
    assert torch.equal(torch.rand(3, generator=g), torch.rand(3, generator=torch.Generator().manual_seed(3)))
