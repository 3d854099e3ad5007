"""Train the QSM diffusion teacher: ``python scripts/train_teacher.py --help``.

The run, phase by phase (ORCA demonstrations, behaviour cloning, critic pre-training, online QSM),
is ``policies/training/teacher.py`` (``main``); the run folder, logs, evaluation and shipping it
uses are ``policies.training``. The shipped teacher was trained with (the defaults)::

    python scripts/train_teacher.py --max-minutes 55 --critic-layernorm --actor-ema 0.9995 \
        --explore-noise 0.1 --explore-noise-final 0.0 --out-dir runs/teacher_ln --ship runs/teacher_ln/shipped
"""

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's twin and policies, not an installed copy's

from policies.training.teacher import main

if __name__ == "__main__":
    main()
