"""The shipped crowd-mix teacher loads by name and carries its command, commit and per-cell evaluation."""

from __future__ import annotations

import numpy as np
from conftest import random_state

from policies.base import make_policy


def test_teacher_qsm_mix_loads_and_records_its_training_and_evaluation():
    policy = make_policy("teacher_qsm_mix", nfe=3)
    meta = policy.metadata
    assert policy.name == "teacher_qsm_mix" and meta["policy"] == "teacher_qsm_mix"
    assert "--mix" in meta["commands"][-1] and "--init-actor policies/checkpoints/teacher_qsm" in meta["commands"][-1]
    assert len(meta["git_commit"]) == 40
    cells = meta["evaluation"]
    assert len(cells) == 16 and all(c["episodes"] == 500 and c["seed"] == 0 for c in cells.values())
    for name, c in cells.items():  # issue 14: not below ORCA beyond the paired interval on the same scenes
        assert c["paired_diff_vs_orca"][2] >= 0.0, name
    actions = policy.act(random_state(4, 30, np.random.default_rng(0)), generator=np.random.default_rng(1))
    assert actions.shape == (4, 2) and np.all(np.linalg.norm(actions, axis=1) <= 1.0 + 1e-5)
