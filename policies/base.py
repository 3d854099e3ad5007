"""The registry that builds policies by name (the Policy protocol itself is ``twin.contracts.Policy``).

A policy maps a batched ``NavState`` to world-frame velocity commands (B, 2) in m/s. Stochastic
policies take their randomness from an explicit generator or from caller-supplied noise, so a
test that passes fixed noise gets an exact answer.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any

from twin.contracts import Policy

__all__ = ["Policy", "available_policies", "make_policy", "policy_options", "register"]


# name -> "module:factory". Factories take keyword options and return a Policy. Entries are
# imported lazily so that asking for "orca" never imports torch.
_REGISTRY: dict[str, str] = {
    "straight": "policies.baselines:StraightPolicy",
    "orca": "policies.baselines:OrcaPolicy",
    "teacher_qsm": "policies.teacher.policy:load_teacher",  # the crowd-mix teacher (issue 14)
    "teacher_qsm_c5": "policies.teacher.earlier:load_teacher_c5",  # the first teacher (circle 5), teacher_qsm before
    "teacher_qsm_mix": "policies.teacher.earlier:load_teacher_mix",  # old name of the crowd-mix teacher
    # Students distilled from the teacher (policies/students, issue 10).
    "student_flow": "policies.students.policy:load_student_flow",
    "rectified_flow": "policies.students.policy:load_rectified_flow",
    "consistency": "policies.students.policy:load_consistency",
    "bc_gaussian": "policies.students.policy:load_bc_gaussian",
    "student_flow_onnx": "policies.students.onnx_export:load_student_flow_onnx",  # ONNX Runtime
}


def register(name: str, target: str) -> None:
    """Register `target` ("module:factory") under `name`; re-registering the same target is a no-op."""
    if name in _REGISTRY and _REGISTRY[name] != target:
        raise ValueError(f"policy {name!r} is already registered as {_REGISTRY[name]!r}")
    _REGISTRY[name] = target


def available_policies() -> list[str]:
    return sorted(_REGISTRY)


def _factory(name: str) -> Callable[..., Policy]:
    if name not in _REGISTRY:
        raise ValueError(f"unknown policy {name!r}; available: {', '.join(available_policies())}")
    module_name, factory_name = _REGISTRY[name].split(":")
    return getattr(importlib.import_module(module_name), factory_name)


def policy_options(name: str) -> frozenset[str]:
    """The keyword options the factory of `name` takes (e.g. {"nfe", "sampler", ...}, or "runtime" for students)."""
    import inspect

    params = inspect.signature(_factory(name)).parameters.values()
    return frozenset(p.name for p in params if p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD))


def make_policy(name: str, **options: Any) -> Policy:
    """Build the policy registered as `name` with keyword `options` (e.g. nfe=3, device="cpu")."""
    return _factory(name)(**options)
