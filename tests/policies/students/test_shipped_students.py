"""The shipped students: they load (weights and teacher hash checked), reproduce their recorded actions, count NFE."""

from __future__ import annotations

import numpy as np
import pytest

from policies.base import make_policy
from policies.checkpoint import read_metadata
from policies.students.policy import CHECKPOINTS, reference_inputs
from tests.policies.students.test_students import count_calls

SHIPPED = ("student_flow", "rectified_flow", "consistency", "bc_gaussian")
NFE = {"student_flow": 4, "rectified_flow": 3, "consistency": 3, "bc_gaussian": 1}


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_student_reproduces_its_recorded_actions(name):
    policy = make_policy(name)
    meta = read_metadata(CHECKPOINTS / name)
    assert meta["teacher"]["weights_sha256"] == read_metadata(CHECKPOINTS / "teacher_qsm")["weights_sha256"]
    state, noise = reference_inputs(policy)
    recorded = np.asarray(meta["reference"]["actions_mps"])
    np.testing.assert_allclose(policy.act(state, noise=noise), recorded, atol=1e-5)
    np.testing.assert_allclose(make_policy(name, runtime="numpy").act(state, noise=noise), recorded, atol=1e-5)
    calls = count_calls(policy.model)
    policy.act(state, generator=np.random.default_rng(0))
    assert calls[0] == policy.nfe == NFE[name]
