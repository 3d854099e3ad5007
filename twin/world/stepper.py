"""The physics-rate inner loop: encoders -> wheel controller -> mj_step, compiled to avoid Python per step.

``mj_step`` of the MuJoCo shared library is called from numba through ctypes with the raw
mjModel/mjData pointers of the Python bindings; the controller kernel
(``twin.rover.controller.encoder_pi_step``) writes the rover's controls in between. After every
step the loop checks MuJoCo's warning counters and the finiteness of qpos/qacc and stops at the
first sign of divergence, so no garbage steps follow. Where the library cannot be loaded, the
same loop runs in Python (slower, same results).
"""

from __future__ import annotations

import ctypes
import glob
import math
import os
from functools import lru_cache

import mujoco
import numba
import numpy as np

from twin.rover.controller import encoder_pi_step


@lru_cache(maxsize=1)
def compiled_loop():
    """The compiled loop, or None where libmujoco cannot be loaded (built once per process)."""
    folder = os.path.dirname(mujoco.__file__)
    candidates = sorted(glob.glob(os.path.join(folder, "libmujoco.so*")))
    candidates += sorted(glob.glob(os.path.join(folder, "libmujoco*.dylib")))
    if not candidates:
        return None
    try:
        lib = ctypes.CDLL(candidates[0])
    except OSError:
        return None
    mj_step = lib.mj_step
    mj_step.argtypes = (ctypes.c_void_p, ctypes.c_void_p)
    mj_step.restype = None

    @numba.njit
    def run(model_ptr, data_ptr, num_steps, angles, noise, state, params, ctrl, warnings, qpos, qacc):
        """Steps taken; negated when the last of them diverged."""
        for i in range(num_steps):
            encoder_pi_step(angles, noise[i], state, params, ctrl)
            mj_step(model_ptr, data_ptr)
            if warnings.sum() > 0 or not np.isfinite(qacc.sum() + qpos.sum()):
                return -(i + 1)
        return num_steps

    return run


def run_physics(model, data, num_steps, angles, noise, controller, ctrl, compiled=True) -> tuple[int, bool]:
    """Advance up to `num_steps` physics steps, the wheel controller closing the loop at every step.

    `angles` and `ctrl` are views into `data` (the rover's actuator lengths and controls); `noise`
    is (num_steps, 4) encoder count noise (zeros for a noiseless encoder). Returns the number of
    steps taken and whether the physics diverged (then it stopped right after that step).
    """
    warnings = data.warning.number
    loop = compiled_loop() if compiled else None
    # The raw struct pointers are a private attribute of the bindings: fall back if it goes away.
    if loop is not None and hasattr(model, "_address") and hasattr(data, "_address"):
        done = loop(
            model._address, data._address, num_steps, angles, noise, controller.state, controller.params, ctrl,
            warnings, data.qpos, data.qacc,
        )
        return (-done, True) if done < 0 else (done, False)
    for i in range(num_steps):
        controller.step(angles, noise[i], ctrl)
        mujoco.mj_step(model, data)
        if warnings.sum() > 0 or not math.isfinite(data.qacc.sum() + data.qpos.sum()):
            return i + 1, True
    return num_steps, False
