"""The shipped teacher: provenance in its JSON, loadable by name, and (heavy) its success rate."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import random_state

from policies.base import make_policy
from policies.checkpoint import read_metadata
from policies.teacher.policy import DEFAULT_CHECKPOINT


def test_shipped_teacher_is_the_crowd_mix_teacher_with_its_provenance_and_evaluation():
    meta = read_metadata(DEFAULT_CHECKPOINT)
    for key in ("teacher_config", "normalisation", "command", "git_commit", "training", "evaluation", "selection"):
        assert key in meta, key
    assert meta["policy"] == "teacher_qsm" and meta["renamed"][-1]["from"] == "teacher_qsm_mix"
    assert "--mix" in meta["commands"][-1] and len(meta["git_commit"]) == 40
    assert meta["training"]["wall_clock_minutes"] <= 120.0 and meta["weights_bytes"] < 4_000_000
    cells = meta["evaluation"]
    assert len(cells) == 16 and all(c["episodes"] == 500 and c["seed"] == 0 for c in cells.values())
    for name, c in cells.items():  # issue 14: not below ORCA beyond the paired interval on the same scenes
        assert c["paired_diff_vs_orca"][2] >= 0.0, name
    policy = make_policy("teacher_qsm", nfe=100)
    assert policy.name == "teacher_qsm"
    state = random_state(3, 30, np.random.default_rng(0))
    a = policy.act(state, generator=np.random.default_rng(1))
    np.testing.assert_array_equal(a, policy.act(state, generator=np.random.default_rng(1)))
    assert a.shape == (3, 2) and np.all(np.linalg.norm(a, axis=1) <= 1.0 + 1e-5)


def test_earlier_teachers_stay_loadable_under_their_names():
    c5 = make_policy("teacher_qsm_c5", nfe=3)
    meta = c5.metadata
    assert c5.name == "teacher_qsm_c5" and meta["policy"] == "teacher_qsm_c5"
    assert meta["renamed"][-1]["from"] == "teacher_qsm" and meta["training"]["wall_clock_minutes"] <= 60.0
    for name, ev in meta["evaluation"].items():
        assert ev["episodes"] == 500 and len(ev["success_rate"]["ci95"]) == 2, name
    assert meta["weights_sha256"] != read_metadata(DEFAULT_CHECKPOINT)["weights_sha256"]
    alias = make_policy("teacher_qsm_mix", nfe=3)
    assert alias.name == "teacher_qsm_mix"
    assert alias.metadata["weights_sha256"] == read_metadata(DEFAULT_CHECKPOINT)["weights_sha256"]


@pytest.mark.heavy
@pytest.mark.parametrize("visibility,minimum", [("visible", 0.97), ("invisible", 0.97)])
def test_shipped_teacher_succeeds_in_circle_crossing(visibility, minimum):
    from twin.crowd.kinematic import WorldConfig
    from twin.crowd.scenarios import ScenarioConfig
    from twin.eval.runner import evaluate

    cfg = WorldConfig(scenario=ScenarioConfig(kind="circle", num_humans=5), visibility=visibility)
    summary = evaluate(make_policy("teacher_qsm", nfe=100), cfg, episodes=100, seed=0, progress=False).summary
    assert summary["success_rate"]["mean"] >= minimum
