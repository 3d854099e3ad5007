"""Wheel velocity controller: per-wheel PI on speed with torque and speed limits and anti-windup.

Gains live in a JSON file (``assets/rover/controller_gains.json`` by default) that the gain tuner
writes; limits are motor properties and come from the rover design. The controller runs at the
physics rate and is the only writer of the rover's actuator controls.

    tau = clip(kp * e + ki * integral(e) + kd_ff * w_ref, +-torque_limit),  e = w_ref - w_measured

The target speed is first clipped to +-speed_limit. The integral is frozen while the output
saturates in the direction of the error (conditional integration). Like a motor driver, the
controller measures wheel speed itself from the encoder: count increment over one period.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numba
import numpy as np

from twin.rover.encoders import EncoderConfig, count
from twin.validation import require_non_negative, require_positive

GAINS_FILE = Path(__file__).resolve().parents[2] / "assets" / "rover" / "controller_gains.json"


@dataclass(frozen=True, kw_only=True)
class WheelGains:
    """PI gains of one wheel speed loop (the same for all four wheels)."""

    kp_nm_s_per_rad: float = 0.8
    ki_nm_per_rad: float = 15.0
    kff_nm_s_per_rad: float = 0.0  # viscous feed-forward on the target speed

    def __post_init__(self) -> None:
        require_non_negative(self, "kp_nm_s_per_rad", "ki_nm_per_rad", "kff_nm_s_per_rad")


@dataclass(frozen=True, kw_only=True)
class WheelControllerConfig:
    """Gains plus the motor limits the controller enforces."""

    gains: WheelGains = WheelGains()
    torque_limit_nm: float = 1.5
    speed_limit_rad_s: float = 30.0

    def __post_init__(self) -> None:
        require_positive(self, "torque_limit_nm", "speed_limit_rad_s")


def load_gains(path: Path = GAINS_FILE) -> WheelGains:
    """Gains from the JSON file (keys are the WheelGains fields; other keys are provenance)."""
    data = json.loads(Path(path).read_text())
    fields = WheelGains.__dataclass_fields__
    unknown = set(data.get("gains", {})) - set(fields)
    if unknown:
        raise ValueError(f"{path}: unknown gain fields {sorted(unknown)}")
    return WheelGains(**data["gains"])


def save_gains(gains: WheelGains, path: Path, provenance: dict | None = None) -> None:
    """Write gains (and where they came from) in the format load_gains reads."""
    payload = {"gains": asdict(gains), "provenance": provenance or {}}
    Path(path).write_text(json.dumps(payload, indent=2) + "\n")


@numba.njit(cache=True, inline="always")
def _pi(i, ref, measured, integral, kp, ki, kff, torque_limit, speed_limit, dt, out):
    ref = min(max(ref, -speed_limit), speed_limit)
    err = ref - measured
    unsat = kp * err + ki * (integral[i] + err * dt) + kff * ref
    if (unsat < torque_limit or err < 0.0) and (unsat > -torque_limit or err > 0.0):
        integral[i] += err * dt
    tau = kp * err + ki * integral[i] + kff * ref
    out[i] = min(max(tau, -torque_limit), torque_limit)


@numba.njit(cache=True)
def _pi_update(target, measured, integral, kp, ki, kff, torque_limit, speed_limit, dt, out):
    for i in range(target.shape[0]):
        _pi(i, target[i], measured[i], integral, kp, ki, kff, torque_limit, speed_limit, dt, out)


# Packed controller state (one float64 array, so the compiled physics loop takes few arguments):
# the last encoder counts, the integrals and the targets of the four wheels.
COUNTS, INTEGRAL, TARGET = slice(0, 4), slice(4, 8), slice(8, 12)
#: Packed parameters: kp, ki, kff, torque limit, speed limit, dt, counts per radian.
NUM_PARAMS = 7


@numba.njit(cache=True)
def encoder_pi_step(angles, noise, state, params, out):
    """One physics-rate step: read the encoders, estimate speeds, write torques into `out` (4,).

    `angles` (4,) true wheel angles (rad); `noise` (4,) count noise or an empty array; `state`
    and `params` packed as above. Callable from other compiled code.
    """
    kp, ki, kff, torque_limit, speed_limit, dt, counts_per_rad = (
        params[0], params[1], params[2], params[3], params[4], params[5], params[6]
    )
    integral = state[4:8]
    for i in range(4):
        new = count(angles[i], counts_per_rad, noise[i] if noise.shape[0] else 0.0)
        measured = (new - state[i]) / (counts_per_rad * dt)
        state[i] = new
        _pi(i, state[8 + i], measured, integral, kp, ki, kff, torque_limit, speed_limit, dt, out)


class WheelController:
    """Four PI speed loops with their encoder speed estimate (see the module docstring)."""

    def __init__(self, config: WheelControllerConfig, dt_s: float, encoder: EncoderConfig = EncoderConfig()):
        if not (dt_s > 0.0):
            raise ValueError(f"dt_s must be positive, got {dt_s!r}")
        self.config = config
        self.encoder = encoder
        self.dt_s = float(dt_s)
        self.state = np.zeros(12)
        self._torque = np.zeros(4)
        g = config.gains
        self.params = np.array([
            g.kp_nm_s_per_rad, g.ki_nm_per_rad, g.kff_nm_s_per_rad,
            config.torque_limit_nm, config.speed_limit_rad_s, self.dt_s, 1.0 / encoder.rad_per_count,
        ])
        self._args = tuple(self.params[:6])

    def reset(self, counts: np.ndarray | None = None) -> None:
        """Zero integrals and targets; `counts` (4,) are the encoder readings now."""
        self.state[:] = 0.0
        if counts is not None:
            self.state[COUNTS] = counts
        self._torque[:] = 0.0

    def set_target(self, target_rad_s: np.ndarray) -> None:
        """Wheel speed targets (4,) rad/s for the following physics steps."""
        self.state[TARGET] = target_rad_s

    def update(self, target_rad_s: np.ndarray, measured_rad_s: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Torques (4,) for target and measured wheel speeds (4,) rad/s, written into `out` if given.

        Passing the simulator's control buffer as `out` is how the twin applies them.
        """
        out = self._torque if out is None else out
        _pi_update(np.asarray(target_rad_s, float), np.asarray(measured_rad_s, float), self.state[INTEGRAL],
                   *self._args, out)
        return out

    def step(self, wheel_angles_rad: np.ndarray, noise_counts: np.ndarray, out: np.ndarray) -> None:
        """Encoder read + PI for the current targets; torques into `out` (the simulator's controls)."""
        encoder_pi_step(wheel_angles_rad, noise_counts, self.state, self.params, out)

    @property
    def counts(self) -> np.ndarray:
        """(4,) the last encoder readings (integer-valued floats), a copy."""
        return self.state[COUNTS].copy()

    @property
    def integral(self) -> np.ndarray:
        return self.state[INTEGRAL].copy()
