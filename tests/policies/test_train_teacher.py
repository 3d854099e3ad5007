"""Tiny real runs of the teacher's training (policies.training.teacher, scripts/train_teacher.py)."""

from __future__ import annotations

import json

import numpy as np
from conftest import random_state

from policies.teacher.policy import load_teacher
from policies.training import teacher


def _module():
    return teacher


def test_smoke_run_writes_a_loadable_teacher_and_resumes(tmp_path):
    mod = _module()
    out = tmp_path / "run"
    argv = ["--smoke", "--out-dir", str(out), "--online-updates", "20", "--ship", str(tmp_path / "shipped")]
    mod.main(argv)
    for name in ("metrics.csv", "eval.csv", "resume.json", "teacher_final.json", "learning_curve.png"):
        assert (out / name).is_file(), name
    replay = json.loads((out / "resume.json").read_text())["files"]["replay.npz"]
    assert (out / replay).is_file() and len(list(out.glob("replay.*"))) == 1  # the previous saves' files are gone
    policy = load_teacher(checkpoint=tmp_path / "shipped", nfe=3)
    meta = policy.metadata
    assert meta["training"]["updates"] > 0 and meta["training"]["episodes"] > 0
    assert "scripts/train_teacher.py --smoke" in meta["command"]
    assert set(meta["evaluation"]) == {"circle_5_visible_nfe5_ddpm", "circle_5_invisible_nfe5_ddpm"}  # --smoke: NFE 5
    actions = policy.act(random_state(4, 5, np.random.default_rng(0)), generator=np.random.default_rng(1))
    assert actions.shape == (4, 2) and np.all(np.isfinite(actions))
    # A second invocation finds the finished run and only re-exports it.
    updates = json.loads((out / "resume.json").read_text())["updates"]
    mod.main(["--smoke", "--out-dir", str(out), "--online-updates", "20"])
    assert json.loads((out / "resume.json").read_text())["updates"] == updates


def test_parse_args_types_and_flags():
    args = _module().parse_args(["--num-envs", "7", "--q-coef", "1.5", "--no-resume", "--visibility", "visible"])
    assert args.num_envs == 7 and args.q_coef == 1.5 and args.resume is False and args.visibility == "visible"


def test_weight_average_is_what_gets_evaluated_and_saved(tmp_path):
    """With --actor-ema the saved teacher is the running average, not the live actor; the options of
    the shipped recipe (LayerNorm critic, decaying exploration noise) run end to end."""
    import torch

    from policies.checkpoint import load_checkpoint, unpack

    mod = _module()
    out = tmp_path / "run"
    mod.main(["--smoke", "--out-dir", str(out), "--online-updates", "10", "--actor-ema", "0.9",
              "--critic-layernorm", "--explore-noise", "0.2", "--explore-noise-final", "0"])
    tensors, meta = load_checkpoint(out / "resume")
    state = unpack(meta["tree"], tensors)
    final, final_meta = load_checkpoint(out / "teacher_final")
    assert final_meta["teacher_config"]["critic_layernorm"] is True
    assert final_meta["normalisation"]["action_space"] == "disk"
    ema = state["ema_actor"]
    live = state["actor"]
    assert any(not torch.equal(ema[k], live[k]) for k in ema)  # the average lags the live weights
    for k, v in ema.items():
        torch.testing.assert_close(final[f"actor.{k}"], v, rtol=0, atol=0)
    with open(out / "metrics.csv") as f:
        header = f.readline().strip().split(",")
    assert "explore_std" in header
