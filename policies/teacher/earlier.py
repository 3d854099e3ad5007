"""Earlier teachers behind the registry, so that results made with them stay reproducible.

``teacher_qsm`` is the crowd-mix teacher of issue 14 (``policies/checkpoints/teacher_qsm``).
``teacher_qsm_c5`` is the first teacher, trained on circle crossing with 5 humans only, which was
``teacher_qsm`` until the crowd-mix teacher replaced it. ``teacher_qsm_mix`` is the crowd-mix
teacher's old name, kept as an alias of ``teacher_qsm``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

#: The first teacher's weights (stem of the .safetensors/.json pair).
C5_CHECKPOINT = Path(__file__).resolve().parent.parent / "checkpoints" / "teacher_qsm_c5"


def load_teacher_c5(*, checkpoint: str | os.PathLike | None = None, **options: Any):
    """Registry factory of ``teacher_qsm_c5``: ``load_teacher`` on the first (circle 5) teacher's checkpoint."""
    from policies.teacher.policy import load_teacher

    policy = load_teacher(checkpoint=checkpoint if checkpoint is not None else C5_CHECKPOINT, **options)
    policy.name = "teacher_qsm_c5"
    return policy


def load_teacher_mix(**options: Any):
    """Registry factory of ``teacher_qsm_mix``: the crowd-mix teacher under its old name (= ``teacher_qsm``)."""
    from policies.teacher.policy import load_teacher

    policy = load_teacher(**options)
    policy.name = "teacher_qsm_mix"
    return policy
