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
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numba
import numpy as np

from twin.rover.encoders import EncoderConfig, count

GAINS_FILE = Path(__file__).resolve().parents[2] / "assets" / "rover" / "controller_gains.json"


@dataclass(frozen=True, kw_only=True)
class WheelGains:
    """PI gains of one wheel speed loop (the same for all four wheels)."""

    kp_nm_s_per_rad: float = 0.8
    ki_nm_per_rad: float = 15.0
    kff_nm_s_per_rad: float = 0.0  # viscous feed-forward on the target speed

    def __post_init__(self) -> None:
        for name in ("kp_nm_s_per_rad", "ki_nm_per_rad", "kff_nm_s_per_rad"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"WheelGains.{name} must be finite and >= 0, got {value!r}")


@dataclass(frozen=True, kw_only=True)
class WheelControllerConfig:
    """Gains plus the motor limits the controller enforces."""

    gains: WheelGains = WheelGains()
    torque_limit_nm: float = 1.5
    speed_limit_rad_s: float = 30.0

    def __post_init__(self) -> None:
        for name in ("torque_limit_nm", "speed_limit_rad_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"WheelControllerConfig.{name} must be positive, got {value!r}")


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


@numba.njit(cache=True)
def _encoder_pi_update(
    angles, noise, counts, counts_per_rad, target, integral, kp, ki, kff, torque_limit, speed_limit, dt, out
):
    for i in range(target.shape[0]):
        new = count(angles[i], counts_per_rad, noise[i] if noise.shape[0] else 0.0)
        measured = (new - counts[i]) / (counts_per_rad * dt)
        counts[i] = new
        _pi(i, target[i], measured, integral, kp, ki, kff, torque_limit, speed_limit, dt, out)


class WheelController:
    """Four PI speed loops; `update` returns the motor torques (N m) for one physics step."""

    def __init__(self, config: WheelControllerConfig, dt_s: float, num_wheels: int = 4):
        if not (dt_s > 0.0):
            raise ValueError(f"dt_s must be positive, got {dt_s!r}")
        self.config = config
        self.dt_s = float(dt_s)
        self._integral = np.zeros(num_wheels)
        self._torque = np.zeros(num_wheels)
        g = config.gains
        self._args = (
            g.kp_nm_s_per_rad, g.ki_nm_per_rad, g.kff_nm_s_per_rad,
            config.torque_limit_nm, config.speed_limit_rad_s, self.dt_s,
        )

    def reset(self) -> None:
        self._integral[:] = 0.0
        self._torque[:] = 0.0

    def update(self, target_rad_s: np.ndarray, measured_rad_s: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Torques (4,) for target and measured wheel speeds (4,) rad/s, written into `out` if given.

        Passing the simulator's control buffer as `out` is how the twin applies them.
        """
        out = self._torque if out is None else out
        _pi_update(target_rad_s, measured_rad_s, self._integral, *self._args, out)
        return out

    def update_from_encoders(
        self,
        target_rad_s: np.ndarray,
        wheel_angles_rad: np.ndarray,
        noise_counts: np.ndarray,
        counts: np.ndarray,
        encoder: EncoderConfig,
        out: np.ndarray,
    ) -> None:
        """Read the encoders, estimate speeds from the count increments and write torques into `out`.

        `counts` (4,) float holds the previous readings and is updated in place; `noise_counts` is
        this reading's count noise (4,) or an empty array. This is the physics-rate entry point:
        one compiled call per step.
        """
        _encoder_pi_update(
            wheel_angles_rad, noise_counts, counts, 1.0 / encoder.rad_per_count, target_rad_s,
            self._integral, *self._args, out,
        )

    @property
    def integral(self) -> np.ndarray:
        return self._integral.copy()
