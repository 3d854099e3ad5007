"""The shipped teacher: provenance in its JSON, loadable by name, and (heavy) its success rate."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import random_state

from policies.base import make_policy
from policies.checkpoint import read_metadata
from policies.teacher.policy import DEFAULT_CHECKPOINT


def test_shipped_teacher_has_provenance_and_acts():
    meta = read_metadata(DEFAULT_CHECKPOINT)
    for key in ("teacher_config", "normalisation", "command", "git_commit", "training", "evaluation", "selection"):
        assert key in meta, key
    assert meta["training"]["wall_clock_minutes"] <= 60.0
    assert meta["weights_bytes"] < 4_000_000
    for name, ev in meta["evaluation"].items():
        assert ev["episodes"] == 500 and len(ev["success_rate"]["ci95"]) == 2, name
    policy = make_policy("teacher_qsm", nfe=100)
    state = random_state(3, 5, np.random.default_rng(0))
    a = policy.act(state, generator=np.random.default_rng(1))
    np.testing.assert_array_equal(a, policy.act(state, generator=np.random.default_rng(1)))


@pytest.mark.heavy
@pytest.mark.parametrize("visibility,minimum", [("visible", 0.97), ("invisible", 0.97)])
def test_shipped_teacher_succeeds_in_circle_crossing(visibility, minimum):
    from twin.crowd.kinematic import WorldConfig
    from twin.crowd.scenarios import ScenarioConfig
    from twin.eval.runner import evaluate

    cfg = WorldConfig(scenario=ScenarioConfig(kind="circle", num_humans=5), visibility=visibility)
    summary = evaluate(make_policy("teacher_qsm", nfe=100), cfg, episodes=100, seed=0, progress=False).summary
    assert summary["success_rate"]["mean"] >= minimum
