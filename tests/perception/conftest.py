"""Synthetic scans: exact ray-circle intersections, so perception tests need no physics."""

import math

import numpy as np
import pytest

from twin.contracts import LaserScan


def circle_scan(centres, radius=0.3, *, std=0.0, seed=0, stamp=0.0, fov_deg=270.0, res_deg=0.25, range_max=20.0,
                walls=None):
    """A LaserScan of circles at `centres` (robot frame), optionally a wall segment list [(p0, p1), ...]."""
    n = int(round(fov_deg / res_deg)) + 1
    amin = -math.radians(fov_deg) / 2
    inc = math.radians(res_deg)
    ang = amin + inc * np.arange(n)
    d = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    best = np.full(n, np.inf)
    for c in np.asarray(centres, dtype=float).reshape(-1, 2):
        b = d @ c
        disc = b * b - (c @ c - radius * radius)
        t = np.where(disc >= 0, b - np.sqrt(np.maximum(disc, 0)), np.inf)
        best = np.minimum(best, np.where(t > 0, t, np.inf))
    for p0, p1 in walls or []:
        p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
        e = p1 - p0
        den = d[:, 0] * (-e[1]) - d[:, 1] * (-e[0])
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (p0[0] * (-e[1]) - p0[1] * (-e[0])) / den
            s = (d[:, 0] * p0[1] - d[:, 1] * p0[0]) / den
        hit = (t > 0) & (s >= 0) & (s <= 1)
        best = np.minimum(best, np.where(hit, t, np.inf))
    r = best + np.random.default_rng(seed).normal(0, std, n) if std else best
    r = np.where(np.isfinite(best), r, range_max)
    return LaserScan(stamp=stamp, angle_min=amin, angle_increment=inc, time_increment=0.025 / 1440,
                     scan_time=0.025, range_min=0.06, range_max=range_max, ranges=r.astype(np.float32))


@pytest.fixture
def make_scan():
    return circle_scan
