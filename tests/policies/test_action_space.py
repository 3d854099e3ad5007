"""The action domain: radial projection onto the speed disk (no favoured heading) and the legacy box."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from policies.action_space import from_velocity, project, to_velocity
from policies.teacher.diffusion import Schedule, ScheduleConfig, ddpm_sample


def test_disk_projection_is_radial_and_keeps_inside_points():
    x = np.array([[2.0, 0.0], [3.0, 4.0], [0.3, -0.4]])
    np.testing.assert_allclose(project(x, "disk"), [[1.0, 0.0], [0.6, 0.8], [0.3, -0.4]])
    np.testing.assert_allclose(project(torch.as_tensor(x), "disk").numpy(), project(x, "disk"))
    np.testing.assert_allclose(project(x, "box_clip"), [[1.0, 0.0], [1.0, 1.0], [0.3, -0.4]])


def test_disk_projection_commutes_with_rotation():
    rng = np.random.default_rng(0)
    x = rng.normal(0, 2, (200, 2))
    a = rng.uniform(-np.pi, np.pi)
    rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    np.testing.assert_allclose(project(x @ rot.T, "disk"), project(x, "disk") @ rot.T, atol=1e-12)


@pytest.mark.parametrize("space", ["disk", "box_clip"])
def test_velocity_round_trip(space):
    rng = np.random.default_rng(1)
    b = 500
    v_pref = rng.uniform(0.5, 1.5, b)
    heading = rng.uniform(-np.pi, np.pi, b)
    radius = np.sqrt(rng.uniform(0, 1, b)) * (1.0 if space == "disk" else 2**-0.5)
    angle = rng.uniform(-np.pi, np.pi, b)
    v = np.stack([np.cos(angle), np.sin(angle)], 1) * (radius * v_pref)[:, None]
    x = from_velocity(v, v_pref, heading, space)
    np.testing.assert_allclose(to_velocity(x, v_pref, heading, space), v, atol=1e-9)


def test_a_constant_outward_push_parks_box_samples_in_corners_but_not_disk_samples():
    """The failure of the first teacher in miniature: a denoiser whose output pushes every sample
    outward in its own direction (as a normalised Q-gradient asking for speed does) ends on the
    domain boundary; the clamped box turns that into its four corners, the disk keeps every heading."""
    sch = Schedule(ScheduleConfig())
    noise = torch.as_tensor(np.random.default_rng(2).standard_normal((2000, 100, 2)), dtype=torch.float32)

    def push(x, t):  # eps = -2 x / |x|: x moves outward along itself at every step
        return -2.0 * x / x.norm(dim=-1, keepdim=True).clamp_min(1e-6)

    box = ddpm_sample(push, noise, sch, 100, space="box_clip").numpy()
    disk = ddpm_sample(push, noise, sch, 100, space="disk").numpy()
    corner = np.all(np.abs(box) > 0.999, axis=1).mean()
    assert corner > 0.7  # measured 0.81
    assert np.quantile(np.linalg.norm(disk, axis=1), 0.01) > 0.999  # on the full-speed circle
    heading = np.degrees(np.arctan2(disk[:, 1], disk[:, 0]))
    counts, _ = np.histogram(heading, bins=12, range=(-180, 180))
    assert counts.min() > 0.5 * counts.mean()  # roughly uniform headings


def test_unknown_action_space_is_refused():
    with pytest.raises(ValueError, match="action space"):
        to_velocity(np.zeros((1, 2)), np.ones(1), np.zeros(1), "square")
