"""The box-to-disk action map: a smooth bijection, boundary onto the circle, exact inverses, no favoured heading."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from policies.action_space import box_to_disk, box_to_velocity, disk_to_box, velocity_to_box

unit = st.floats(-1.0, 1.0, allow_nan=False)


@settings(max_examples=300, deadline=None)
@given(unit, unit)
def test_box_to_disk_is_a_bijection_onto_the_unit_disk(a, b):
    x = np.array([a, b])
    u = box_to_disk(x)
    assert np.linalg.norm(u) <= 1.0 + 1e-12
    np.testing.assert_allclose(disk_to_box(u), x, atol=1e-6)


def test_the_box_boundary_is_the_full_speed_circle_in_every_direction():
    s = np.linspace(-1.0, 1.0, 401)
    one = np.ones_like(s)
    boundary = np.concatenate([np.stack(p, 1) for p in ((one, s), (-one, s), (s, one), (s, -one))])
    u = box_to_disk(boundary)
    np.testing.assert_allclose(np.linalg.norm(u, axis=1), 1.0, atol=1e-12)
    heading = np.sort(np.degrees(np.arctan2(u[:, 1], u[:, 0])))
    assert np.max(np.diff(heading)) < 1.0  # no heading is missing from the full-speed set
    # corners are the 45-degree full-speed headings, edge midpoints the axes (not sqrt(2) v_pref)
    np.testing.assert_allclose(box_to_disk(np.array([[1.0, 1.0], [1.0, 0.0]])),
                               [[2**-0.5, 2**-0.5], [1.0, 0.0]], atol=1e-12)


def test_disk_to_box_scales_points_outside_the_disk_onto_the_circle():
    np.testing.assert_allclose(disk_to_box(np.array([[2.0, 0.0], [0.0, -3.0]])), [[1.0, 0.0], [0.0, -1.0]])


def test_numpy_and_torch_agree():
    x = np.random.default_rng(0).uniform(-1, 1, (1000, 2))
    t = torch.as_tensor(x)
    np.testing.assert_allclose(box_to_disk(t).numpy(), box_to_disk(x), atol=1e-12)
    np.testing.assert_allclose(disk_to_box(box_to_disk(t)).numpy(), x, atol=1e-6)


@pytest.mark.parametrize("space", ["disk", "box_clip"])
def test_velocity_round_trip(space):
    rng = np.random.default_rng(1)
    b = 500
    v_pref = rng.uniform(0.5, 1.5, b)
    heading = rng.uniform(-np.pi, np.pi, b)
    radius = np.sqrt(rng.uniform(0, 1, b)) * (1.0 if space == "disk" else 2**-0.5)
    angle = rng.uniform(-np.pi, np.pi, b)
    v = np.stack([np.cos(angle), np.sin(angle)], 1) * (radius * v_pref)[:, None]
    x = velocity_to_box(v, v_pref, heading, space)
    assert np.all(np.abs(x) <= 1.0)
    np.testing.assert_allclose(box_to_velocity(x, v_pref, heading, space), v, atol=1e-6)


def test_unknown_action_space_is_refused():
    with pytest.raises(ValueError, match="action space"):
        box_to_velocity(np.zeros((1, 2)), np.ones(1), np.zeros(1), "square")
