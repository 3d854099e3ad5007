"""The physics-rate inner loop: encoders -> wheel controller -> mj_step, compiled to avoid Python per step.

``mj_step`` of the MuJoCo shared library is called from numba through ctypes with the raw
mjModel/mjData pointers of the Python bindings; the controller kernel
(``twin.rover.controller.encoder_pi_step``) writes the rover's controls in between. Where the
library cannot be found, the same loop runs in Python (slower, same results).
"""

from __future__ import annotations

import ctypes
import glob
import os
from functools import lru_cache

import mujoco
import numba

from twin.rover.controller import encoder_pi_step


@lru_cache(maxsize=1)
def compiled_loop():
    """The compiled loop, or None where libmujoco cannot be loaded (built once per process)."""
    candidates = sorted(glob.glob(os.path.join(os.path.dirname(mujoco.__file__), "libmujoco.so*")))
    candidates += sorted(glob.glob(os.path.join(os.path.dirname(mujoco.__file__), "libmujoco*.dylib")))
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
    def run(model_ptr, data_ptr, num_steps, angles, noise, state, params, ctrl):
        for i in range(num_steps):
            encoder_pi_step(angles, noise[i], state, params, ctrl)
            mj_step(model_ptr, data_ptr)

    return run


def run_physics(model, data, num_steps, angles, noise, controller, ctrl, compiled=True) -> None:
    """Advance `num_steps` physics steps with the wheel controller closing the loop at every step.

    `angles` and `ctrl` are views into `data` (the rover's actuator lengths and controls); `noise`
    is (num_steps, 4) encoder count noise (zeros for a noiseless encoder).
    """
    loop = compiled_loop() if compiled else None
    if loop is not None:
        loop(model._address, data._address, num_steps, angles, noise, controller.state, controller.params, ctrl)
        return
    for i in range(num_steps):
        controller.step(angles, noise[i], ctrl)
        mujoco.mj_step(model, data)
