"""The Policy protocol and the registry that builds policies by name.

A policy maps a batched ``NavState`` to world-frame velocity commands (B, 2) in m/s. Stochastic
policies take their randomness from an explicit generator or from caller-supplied noise, so a
test that passes fixed noise gets an exact answer.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any, Protocol, runtime_checkable

import numpy as np

from twin.contracts import NavState


@runtime_checkable
class Policy(Protocol):
    """What every policy offers the evaluation loop and the twin."""

    #: Registry name, e.g. "orca" or "teacher_qsm".
    name: str
    #: Network function evaluations per action (0 for analytic policies).
    nfe: int

    def act(
        self,
        state: NavState,
        *,
        generator: np.random.Generator | Any | None = None,
        noise: np.ndarray | None = None,
    ) -> np.ndarray:
        """World-frame velocities (B, 2), m/s, for the B scenes of `state`."""
        ...


# name -> "module:factory". Factories take keyword options and return a Policy. Entries are
# imported lazily so that asking for "orca" never imports torch.
_REGISTRY: dict[str, str] = {
    "straight": "policies.baselines:StraightPolicy",
    "orca": "policies.baselines:OrcaPolicy",
    "teacher_qsm": "policies.teacher.policy:load_teacher",
}


def register(name: str, target: str) -> None:
    """Register `target` ("module:factory") under `name`; re-registering the same target is a no-op."""
    if name in _REGISTRY and _REGISTRY[name] != target:
        raise ValueError(f"policy {name!r} is already registered as {_REGISTRY[name]!r}")
    _REGISTRY[name] = target


def available_policies() -> list[str]:
    return sorted(_REGISTRY)


def make_policy(name: str, **options: Any) -> Policy:
    """Build the policy registered as `name` with keyword `options` (e.g. nfe=3, device="cpu")."""
    if name not in _REGISTRY:
        raise ValueError(f"unknown policy {name!r}; available: {', '.join(available_policies())}")
    module_name, factory_name = _REGISTRY[name].split(":")
    factory: Callable[..., Policy] = getattr(importlib.import_module(module_name), factory_name)
    return factory(**options)
