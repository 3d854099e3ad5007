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


def _edit_json(stem, edit):
    meta_path = stem.with_name(stem.name + ".json")
    meta = json.loads(meta_path.read_text())
    edit(meta)
    meta_path.write_text(json.dumps(meta, indent=2))


@pytest.mark.parametrize("field, edit", [
    ("teacher_config", lambda m: m["teacher_config"]["schedule"].update(beta_max=20.0)),
    ("teacher_config", lambda m: m["teacher_config"]["schedule"].update(num_timesteps=50)),
    ("normalisation", lambda m: m["normalisation"].update(action_space="box_clip")),
    ("normalisation", lambda m: m["normalisation"].pop("action_space")),
    ("policy", lambda m: m.update(policy="other")),
])
def test_every_behaviour_defining_field_is_protected(tmp_path, field, edit):
    actor = Actor(tiny_config())
    stem = tmp_path / "teacher"
    save_checkpoint(stem, {f"actor.{k}": v for k, v in actor.state_dict().items()},
                    {"policy": "teacher_qsm", "teacher_config": actor.config.to_dict(),
                     "normalisation": {"action_space": "disk"}})
    saved = (tmp_path / "teacher.json").read_text()
    _edit_json(stem, edit)
    with pytest.raises(CheckpointError, match=f"changed after saving: {field}"):
        load_teacher(checkpoint=stem)
    (tmp_path / "teacher.json").write_text(saved)
    load_teacher(checkpoint=stem)  # restored: loads again
    _edit_json(stem, lambda m: m.update(sampler_override="ddim"))
    with pytest.raises(CheckpointError, match="added after saving .*: sampler_override"):
        load_teacher(checkpoint=stem)


def test_provenance_is_not_protected_and_the_protection_record_is(tmp_path):
    actor = Actor(tiny_config())
    stem = tmp_path / "teacher"
    save_checkpoint(stem, {f"actor.{k}": v for k, v in actor.state_dict().items()},
                    {"teacher_config": actor.config.to_dict(), "evaluation": {"success": 0.5}, "command": "x"})
    _edit_json(stem, lambda m: m.update(evaluation={"success": 0.9}, command="re-measured"))
    load_teacher(checkpoint=stem)  # provenance may be refreshed
    _edit_json(stem, lambda m: m["protected_sha256"].update(teacher_config="0" * 64))
    with pytest.raises(CheckpointError, match="changed after saving: teacher_config"):
        load_teacher(checkpoint=stem)


def test_stored_normalisation_must_match_the_code(tmp_path):
    from policies.nets import FEATURE_SCALE

    actor = Actor(tiny_config())
    stem = tmp_path / "teacher"
    scale = list(FEATURE_SCALE)
    for stored, ok in ((scale, True), ([*scale[:-1], 0.7], False), (scale[:-1], False)):
        save_checkpoint(stem, {f"actor.{k}": v for k, v in actor.state_dict().items()},
                        {"teacher_config": actor.config.to_dict(),
                         "normalisation": {"action_space": "disk", "joint_feature_scale": stored}})
        if ok:
            load_teacher(checkpoint=stem)
        else:
            with pytest.raises(CheckpointError, match="joint_feature_scale .* but this code uses"):
                load_teacher(checkpoint=stem)


def test_format_1_is_refused_with_the_upgrade_command_which_keeps_the_weights(tmp_path):
    import hashlib

    from policies.checkpoint import upgrade_checkpoint

    stem = _save(tmp_path, Actor(tiny_config()))
    weights = (tmp_path / "teacher.safetensors").read_bytes()
    # a format 1 file as the old code wrote it: weights hash only
    _edit_json(stem, lambda m: [m.pop(k) for k in ("protected_sha256", "checkpoint_sha256")] and
               m.update(format_version=1))
    with pytest.raises(CheckpointError, match="python -m policies.checkpoint upgrade"):
        load_teacher(checkpoint=stem)
    upgrade_checkpoint(stem)
    load_teacher(checkpoint=stem)
    assert (tmp_path / "teacher.safetensors").read_bytes() == weights
    meta = json.loads((tmp_path / "teacher.json").read_text())
    assert meta["weights_sha256"] == hashlib.sha256(weights).hexdigest() and meta["format_version"] == 2


def test_shipped_teachers_are_format_2_with_their_original_weights():
    from policies.checkpoint import read_metadata
    from policies.teacher.earlier import C5_CHECKPOINT
    from policies.teacher.policy import DEFAULT_CHECKPOINT

    c5, mix = read_metadata(C5_CHECKPOINT), read_metadata(DEFAULT_CHECKPOINT)
    assert c5["format_version"] == mix["format_version"] == 2
    assert c5["weights_sha256"] == "032a8435f66dc474a304109b74a761fdbb51024aa0b8ac435a814e1b1bf0680f"
    assert mix["weights_sha256"] == "b082d4bc1774cb92c66ff93780ad40fd7d6511ddeb70bce6f6cb9ca7a152159f"
    assert set(c5["protected_sha256"]) == {"policy", "teacher_config", "normalisation"}


def test_rename_moves_a_checkpoint_with_identical_weights_and_refuses_to_overwrite(tmp_path):
    from policies.checkpoint import rename_checkpoint

    stem = save_checkpoint(tmp_path / "a", {"w": torch.arange(4.0)}, {"policy": "a", "command": "x"})
    weights = (tmp_path / "a.safetensors").read_bytes()
    save_checkpoint(tmp_path / "c", {"w": torch.zeros(1)}, {"policy": "c"})
    with pytest.raises(CheckpointError, match="overwrite"):
        rename_checkpoint(stem, tmp_path / "c", policy="b", note="n")
    rename_checkpoint(tmp_path / "a", tmp_path / "b", policy="b", note="why")
    assert not (tmp_path / "a.json").exists() and not (tmp_path / "a.safetensors").exists()
    tensors, meta = load_checkpoint(tmp_path / "b")
    assert (tmp_path / "b.safetensors").read_bytes() == weights and meta["policy"] == "b"
    assert meta["renamed"] == [{"from": "a", "policy": "a", "note": "why"}] and meta["command"] == "x"
