"""Mecanum kinematics: property tests against an independent derivation from the roller axes."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from twin.rover.kinematics import (
    ROLLER_SIGNS,
    MecanumGeometry,
    forward_kinematics,
    inverse_kinematics,
    wheel_matrix,
)

speeds = st.floats(-2.0, 2.0, allow_nan=False)
geometries = st.builds(
    MecanumGeometry,
    wheel_radius_m=st.floats(0.02, 0.2),
    half_wheelbase_m=st.floats(0.05, 0.5),
    half_track_m=st.floats(0.05, 0.5),
)


def contact_constraint_speeds(body, geometry):
    """Wheel speeds from first principles: the wheel drives the contact velocity along its roller axis."""
    vx, vy, wz = body
    out = []
    for (px, py), s in zip(geometry.wheel_positions_robot, ROLLER_SIGNS, strict=True):
        v_wheel = np.array([vx - wz * py, vy + wz * px])
        axis = np.array([1.0, s]) / np.sqrt(2.0)
        # Rim speed w * r along +x, projected on the roller axis, must equal the wheel-centre velocity's.
        out.append((v_wheel @ axis) / (geometry.wheel_radius_m * axis[0]))
    return np.array(out)


@settings(max_examples=200, deadline=None)
@given(vx=speeds, vy=speeds, wz=speeds, geometry=geometries)
def test_inverse_kinematics_matches_roller_constraints(vx, vy, wz, geometry):
    body = np.array([vx, vy, wz])
    np.testing.assert_allclose(inverse_kinematics(body, geometry), contact_constraint_speeds(body, geometry), atol=1e-9)


@settings(max_examples=200, deadline=None)
@given(vx=speeds, vy=speeds, wz=speeds, geometry=geometries)
def test_forward_inverts_inverse(vx, vy, wz, geometry):
    body = np.array([vx, vy, wz])
    np.testing.assert_allclose(forward_kinematics(inverse_kinematics(body, geometry), geometry), body, atol=1e-9)


@settings(max_examples=100, deadline=None)
@given(w=st.lists(st.floats(-50, 50), min_size=4, max_size=4), geometry=geometries)
def test_forward_is_least_squares(w, geometry):
    w = np.array(w)
    body = forward_kinematics(w, geometry)
    residual = inverse_kinematics(body, geometry) - w
    # Least squares: the residual is orthogonal to every achievable wheel-speed pattern.
    np.testing.assert_allclose(wheel_matrix(geometry).T @ residual, 0.0, atol=1e-6 * (1 + np.abs(w).max()))


def test_batched_shapes():
    g = MecanumGeometry()
    body = np.random.default_rng(0).normal(size=(7, 5, 3))
    assert inverse_kinematics(body, g).shape == (7, 5, 4)
    np.testing.assert_allclose(forward_kinematics(inverse_kinematics(body, g), g), body, atol=1e-12)


def test_sign_patterns():
    g = MecanumGeometry()
    r = g.wheel_radius_m
    np.testing.assert_allclose(inverse_kinematics([1.0, 0, 0], g), np.full(4, 1 / r))
    # Left strafe: front-left and rear-right turn backward (X roller pattern).
    np.testing.assert_allclose(inverse_kinematics([0, 1.0, 0], g), np.array([-1, 1, 1, -1]) / r)
    k = g.half_wheelbase_m + g.half_track_m
    np.testing.assert_allclose(inverse_kinematics([0, 0, 1.0], g), np.array([-1, 1, -1, 1]) * k / r)


@pytest.mark.parametrize("field", ["wheel_radius_m", "half_wheelbase_m", "half_track_m"])
def test_geometry_validation_names_field(field):
    with pytest.raises(ValueError, match=field):
        MecanumGeometry(**{field: -1.0})


def test_effective_geometry_keeps_proportions():
    g = MecanumGeometry().with_yaw_lever(0.4).with_wheel_radius(0.049)
    assert g.yaw_lever_m == pytest.approx(0.4)
    assert g.half_wheelbase_m / g.half_track_m == pytest.approx(0.17 / 0.18)
    assert g.wheel_radius_m == 0.049
