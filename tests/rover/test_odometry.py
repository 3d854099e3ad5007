"""Encoders and wheel odometry: exact integration of consistent motion, quantisation, seeded noise."""

import numpy as np
import pytest

from twin.rover.encoders import EncoderConfig, draw_noise, read_counts
from twin.rover.kinematics import MecanumGeometry, inverse_kinematics
from twin.rover.odometry import WheelOdometry


def run(body_velocity, seconds, encoder=EncoderConfig(), dt=0.01, start=(0.0, 0.0, 0.0)):
    g = MecanumGeometry()
    odo = WheelOdometry(g, encoder)
    angles = np.zeros(4)
    odo.reset(np.array(start), read_counts(angles, encoder))
    w = inverse_kinematics(np.array(body_velocity), g)
    for _ in range(round(seconds / dt)):
        angles = angles + w * dt
        odo.update(read_counts(angles, encoder), dt)
    return odo


def test_straight_and_sideways():
    odo = run([0.5, 0.0, 0.0], 4.0, start=(1.0, 2.0, np.pi / 2))
    np.testing.assert_allclose(odo.pose_world, [1.0, 4.0, np.pi / 2], atol=1e-4)
    odo = run([0.0, 0.5, 0.0], 2.0)
    np.testing.assert_allclose(odo.pose_world, [0.0, 1.0, 0.0], atol=1e-4)
    np.testing.assert_allclose(odo.velocity_robot, [0.0, 0.5, 0.0], atol=1e-3)


def test_circle_closes():
    # Forward at 0.5 m/s while turning at 0.5 rad/s: one full circle of radius 1 m in 4 pi s.
    odo = run([0.5, 0.0, 0.5], 4 * np.pi, dt=0.005)
    np.testing.assert_allclose(odo.pose_world[:2], [0.0, 0.0], atol=2e-3)


def test_quantisation():
    enc = EncoderConfig(counts_per_rev=1000)
    counts = read_counts(np.array([0.0, 2 * np.pi * 1.0005, -1e-9, 2 * np.pi / 1000 * 0.999]), enc)
    assert counts.tolist() == [0, 1000, -1, 0]


def test_noise_is_seeded_and_optional():
    enc = EncoderConfig(count_noise_std=2.0)
    a = draw_noise(enc, np.random.default_rng(3), (5, 4))
    b = draw_noise(enc, np.random.default_rng(3), (5, 4))
    np.testing.assert_array_equal(a, b)
    assert a.std() > 0.5
    assert draw_noise(EncoderConfig(), np.random.default_rng(3), (5, 4)) is None


def test_validation_names_field():
    with pytest.raises(ValueError, match="counts_per_rev"):
        EncoderConfig(counts_per_rev=0)
    with pytest.raises(ValueError, match="count_noise_std"):
        EncoderConfig(count_noise_std=-1.0)
