"""Wheel PI controller: limits, anti-windup, encoder speed estimate, gains file round trip."""

import numpy as np
import pytest

from twin.rover.controller import (
    GAINS_FILE,
    WheelController,
    WheelControllerConfig,
    WheelGains,
    load_gains,
    save_gains,
)
from twin.rover.encoders import EncoderConfig, read_counts


def simulate(controller, target, steps, inertia=0.016, damping=0.01, load=0.0, dt=0.002):
    """Four independent wheels J dw/dt = tau - c w - load, speed measured exactly."""
    w = np.zeros(4)
    torques = []
    for _ in range(steps):
        tau = controller.update(np.asarray(target, float), w).copy()
        w = w + dt * (tau - damping * w - load) / inertia
        torques.append(tau)
    return w, np.array(torques)


def test_tracks_step_without_steady_error():
    ctl = WheelController(WheelControllerConfig(), dt_s=0.002)
    w, _ = simulate(ctl, [10.0, -5.0, 0.0, 20.0], steps=1500, load=0.2)
    np.testing.assert_allclose(w, [10.0, -5.0, 0.0, 20.0], atol=0.02)


def test_torque_and_speed_limits():
    config = WheelControllerConfig(torque_limit_nm=0.5, speed_limit_rad_s=12.0)
    ctl = WheelController(config, dt_s=0.002)
    w, torques = simulate(ctl, [100.0, -100.0, 5.0, 0.0], steps=3000)
    assert np.abs(torques).max() <= 0.5 + 1e-12
    np.testing.assert_allclose(w[:2], [12.0, -12.0], atol=0.05)


def test_anti_windup_limits_overshoot():
    config = WheelControllerConfig(torque_limit_nm=0.3)
    ctl = WheelController(config, dt_s=0.002)
    w = np.zeros(4)
    peak = 0.0
    for _ in range(4000):
        tau = ctl.update(np.full(4, 20.0), w)
        w = w + 0.002 * (tau - 0.01 * w) / 0.016
        peak = max(peak, w[0])
    # Saturated for a long climb; without anti-windup the integral would carry it far past 20.
    assert peak < 20.0 * 1.05


def test_encoder_speed_estimate_matches_update():
    enc = EncoderConfig()
    a = WheelController(WheelControllerConfig(), dt_s=0.002)
    b = WheelController(WheelControllerConfig(), dt_s=0.002)
    angles = np.array([0.0, 0.1, -0.2, 0.3])
    counts = read_counts(angles, enc).astype(float)
    prev = counts.copy()
    out = np.zeros(4)
    speed = np.array([3.0, -4.0, 5.0, 0.5])
    angles = angles + speed * 0.002
    target = np.array([6.0, 0.0, 5.0, -1.0])
    a.reset(counts)
    a.set_target(target)
    a.step(angles, np.zeros(4), out)
    measured = (read_counts(angles, enc) - prev) * enc.rad_per_count / 0.002
    np.testing.assert_allclose(measured, speed, atol=enc.rad_per_count / 0.002)
    np.testing.assert_allclose(out, b.update(target, measured), atol=1e-12)
    np.testing.assert_array_equal(a.counts, read_counts(angles, enc))


def test_gains_round_trip(tmp_path):
    gains = WheelGains(kp_nm_s_per_rad=1.25, ki_nm_per_rad=7.5, kff_nm_s_per_rad=0.01)
    path = tmp_path / "gains.json"
    save_gains(gains, path, {"tuner": "test"})
    assert load_gains(path) == gains


def test_shipped_gains_file_loads():
    assert isinstance(load_gains(GAINS_FILE), WheelGains)


def test_validation_names_field():
    with pytest.raises(ValueError, match="kp_nm_s_per_rad"):
        WheelGains(kp_nm_s_per_rad=-1.0)
    with pytest.raises(ValueError, match="torque_limit_nm"):
        WheelControllerConfig(torque_limit_nm=0.0)
