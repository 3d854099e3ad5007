"""The crowd-mix teacher (issue 14) behind the registry: ``make_policy("teacher_qsm_mix", nfe=100)``."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

#: The crowd-mix teacher's weights (stem of the .safetensors/.json pair).
MIX_CHECKPOINT = Path(__file__).resolve().parent.parent / "checkpoints" / "teacher_qsm_mix"


def load_teacher_mix(*, checkpoint: str | os.PathLike | None = None, **options: Any):
    """Registry factory of ``teacher_qsm_mix``: ``load_teacher`` on the crowd-mix checkpoint."""
    from policies.teacher.policy import load_teacher

    policy = load_teacher(checkpoint=checkpoint if checkpoint is not None else MIX_CHECKPOINT, **options)
    policy.name = "teacher_qsm_mix"
    return policy
