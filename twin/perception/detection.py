"""Person detection in one 2D scan: segmentation on range jumps, circle fitting, size gating (no ground truth).

API::

    detections = detect(scan, DetectorConfig())   # twin.contracts.Detections, robot frame

1. *Segmentation.* Valid beams become points in the sensor frame (the LiDAR sits on the robot's
   vertical axis, so the sensor frame is the robot frame). A new segment starts where consecutive
   points are more than ``segment_gap_m`` apart or more than ``max_missing_beams`` invalid beams
   lie between them. Two people standing shoulder to shoulder give one wide segment with a deep
   notch between the two arcs: a segment wider than ``max_width_m`` is split at its deepest interior
   range maximum when that notch is ``split_depth_m`` deep (people, not walls, have notches).
2. *Circle fit.* Each segment gets a circle of the known body radius ``person_radius_m``
   (the detector's prior about people; the pedestrians' capsule radius at the scan height), by a
   few Gauss-Newton steps on the point-to-circle distances, all segments at once (numpy
   ``reduceat``, no per-beam Python). The start is the symmetric-silhouette guess: on the bearing
   halfway between the segment's end beams, ``person_radius_m`` behind the nearest point; a weak
   pull (``prior_weight``, in points) toward it keeps the ill-determined direction of short arcs
   from wandering.
3. *Gating.* A segment is a person when it has ``min_points`` points, its end-to-end width lies in
   ``[min_width_m, max_width_m]``, the RMS distance of its points to the circle is at most
   ``max_residual_m`` (a flat wall piece does not fit a 0.3 m circle) and the centre lies behind the
   surface. A segment cut by the field of view's ends (``edge_margin_beams``) has no symmetric
   silhouette: its fit starts from the centroid, one radius further out, without the prior pull.
   Walls and the arena's edges are long segments and fail the width gate.
4. *Partial silhouettes* (cut by the field of view, or by a nearer object just beside the segment)
   are flagged ``partial``: their centres are biased as the occluder slides over them, and the
   tracker trusts them less.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from twin.contracts import Detections, LaserScan
from twin.validation import require_int, require_non_negative, require_positive


@dataclass(frozen=True, kw_only=True)
class DetectorConfig:
    """Segmentation, fitting and gating settings (m)."""

    segment_gap_m: float = 0.2
    max_missing_beams: int = 3
    person_radius_m: float = 0.3
    min_points: int = 4
    min_width_m: float = 0.1
    max_width_m: float = 0.8
    max_residual_m: float = 0.06
    split_depth_m: float = 0.08
    max_range_m: float = 20.0
    fit_iterations: int = 4
    prior_weight: float = 1.0
    #: A segment within this many beams of the scan's ends is cut by the field of view: its
    #: silhouette is not symmetric, so its fit starts from the centroid and has no prior pull.
    edge_margin_beams: int = 2

    def __post_init__(self) -> None:
        require_positive(self, "segment_gap_m", "person_radius_m", "min_width_m", "max_width_m", "max_residual_m",
                         "split_depth_m", "max_range_m")
        require_non_negative(self, "prior_weight")
        require_int(self, "max_missing_beams", minimum=0)
        require_int(self, "min_points", minimum=2)
        require_int(self, "fit_iterations", minimum=0)
        require_int(self, "edge_margin_beams", minimum=0)
        if self.min_width_m >= self.max_width_m:
            raise ValueError(f"DetectorConfig.min_width_m ({self.min_width_m}) must be below max_width_m "
                             f"({self.max_width_m})")


def _empty(stamp: float) -> Detections:
    return Detections(stamp=stamp, pos_robot=np.zeros((0, 2)), radius=np.zeros(0), width=np.zeros(0),
                      num_points=np.zeros(0, np.int64), partial=np.zeros(0, bool))


def segment_starts(scan: LaserScan, config: DetectorConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(beam index, points (M, 2), segment start offsets into the M points) of the valid beams."""
    ranges = scan.ranges.astype(np.float64)
    with np.errstate(invalid="ignore"):
        valid = (ranges >= scan.range_min) & (ranges < min(scan.range_max, config.max_range_m))
    beam = np.flatnonzero(valid)
    if beam.size == 0:
        return beam, np.zeros((0, 2)), np.zeros(0, np.int64)
    angle = scan.angle_min + scan.angle_increment * beam
    r = ranges[beam]
    pts = np.stack([r * np.cos(angle), r * np.sin(angle)], axis=1)
    step = np.hypot(*(pts[1:] - pts[:-1]).T)
    cut = (step > config.segment_gap_m) | (np.diff(beam) > config.max_missing_beams + 1)
    starts = np.concatenate([[0], np.flatnonzero(cut) + 1])
    starts = _split_wide(pts, r, starts, config)
    return beam, pts, starts


def _split_wide(pts: np.ndarray, r: np.ndarray, starts: np.ndarray, config: DetectorConfig) -> np.ndarray:
    """Split segments wider than max_width_m at their deepest notch (people side by side); rare, so a loop."""
    ends = np.append(starts[1:], len(pts)) - 1
    width = np.hypot(*(pts[ends] - pts[starts]).T)
    wide = np.flatnonzero((width > config.max_width_m) & (ends - starts >= 2 * config.min_points))
    if wide.size == 0:
        return starts
    extra = []
    for k in wide:
        extra.extend(_notches(pts, r, int(starts[k]), int(ends[k]) + 1, config))
    return np.unique(np.concatenate([starts, np.array(extra, np.int64)])) if extra else starts


def _notches(pts: np.ndarray, r: np.ndarray, a: int, b: int, config: DetectorConfig) -> list[int]:
    """Split offsets inside [a, b): recursively at the deepest interior range maximum."""
    if b - a < 2 * config.min_points or np.hypot(*(pts[b - 1] - pts[a])) <= config.max_width_m:
        return []
    seg = r[a:b]
    m = config.min_points
    inner = np.arange(m, b - a - m)
    if inner.size == 0:
        return []
    # Depth of a candidate notch: how far it lies behind the nearer of the two sides' closest points.
    left = np.minimum.accumulate(seg)[inner - 1]
    right = np.minimum.accumulate(seg[::-1])[::-1][inner + 1]
    depth = seg[inner] - np.maximum(left, right)
    best = int(np.argmax(depth))
    if depth[best] < config.split_depth_m:
        return []
    cut = a + int(inner[best])
    return _notches(pts, r, a, cut, config) + [cut] + _notches(pts, r, cut, b, config)


def detect(scan: LaserScan, config: DetectorConfig = DetectorConfig()) -> Detections:
    """Person candidates of `scan` in the robot frame (see the module docstring)."""
    beam, pts, starts = segment_starts(scan, config)
    if pts.shape[0] == 0:
        return _empty(scan.stamp)
    m = pts.shape[0]
    ends = np.append(starts[1:], m) - 1
    count = ends - starts + 1
    width = np.hypot(*(pts[ends] - pts[starts]).T)
    keep = (count >= config.min_points) & (width >= config.min_width_m) & (width <= config.max_width_m)
    margin = config.edge_margin_beams
    cut_by_fov = ((beam[starts] < margin) | (beam[ends] > len(scan.ranges) - 1 - margin))[keep]
    # Occluded side: the point just outside the segment (within the missing-beam allowance) is nearer.
    r_all = np.hypot(pts[:, 0], pts[:, 1])
    gap = config.max_missing_beams + 1
    before, after = np.maximum(starts - 1, 0), np.minimum(ends + 1, m - 1)
    jump = config.segment_gap_m
    occ_before = (starts > 0) & (beam[starts] - beam[before] <= gap) & (r_all[before] < r_all[starts] - jump)
    occ_after = (ends < m - 1) & (beam[after] - beam[ends] <= gap) & (r_all[after] < r_all[ends] - jump)
    partial = cut_by_fov | (occ_before | occ_after)[keep]
    if not keep.any():
        return _empty(scan.stamp)
    # Work on the kept segments only: re-index their points contiguously.
    seg_of_point = np.repeat(np.arange(len(starts)), count)
    sel = keep[seg_of_point]
    pts_k = pts[sel]
    count_k = count[keep]
    starts_k = np.concatenate([[0], np.cumsum(count_k)[:-1]])
    ends_k = starts_k + count_k - 1
    seg = np.repeat(np.arange(len(count_k)), count_k)
    rng_k = np.hypot(pts_k[:, 0], pts_k[:, 1])
    radius = config.person_radius_m

    # Start: on the bisecting bearing of the end beams, one radius behind the nearest point.
    a_first = np.arctan2(pts_k[starts_k, 1], pts_k[starts_k, 0])
    a_last = np.arctan2(pts_k[ends_k, 1], pts_k[ends_k, 0])
    bearing = a_first + 0.5 * np.angle(np.exp(1j * (a_last - a_first)))
    nearest = np.minimum.reduceat(rng_k, starts_k)
    c0 = (nearest + radius)[:, None] * np.stack([np.cos(bearing), np.sin(bearing)], axis=1)
    if cut_by_fov.any():
        centroid = np.add.reduceat(pts_k, starts_k, axis=0)[cut_by_fov] / count_k[cut_by_fov, None]
        dist = np.hypot(centroid[:, 0], centroid[:, 1])[:, None]
        c0[cut_by_fov] = centroid * (1.0 + 0.8 * radius / dist)
    c = c0.copy()
    w = np.where(cut_by_fov, 0.0, config.prior_weight)
    for _ in range(config.fit_iterations):
        d = pts_k - c[seg]
        n = np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)
        u = d / n[:, None]
        e = n - radius
        sxx = np.add.reduceat(u[:, 0] * u[:, 0], starts_k) + w
        sxy = np.add.reduceat(u[:, 0] * u[:, 1], starts_k)
        syy = np.add.reduceat(u[:, 1] * u[:, 1], starts_k) + w
        bx = np.add.reduceat(u[:, 0] * e, starts_k) - w * (c[:, 0] - c0[:, 0])
        by = np.add.reduceat(u[:, 1] * e, starts_k) - w * (c[:, 1] - c0[:, 1])
        det = sxx * syy - sxy * sxy
        c[:, 0] += (syy * bx - sxy * by) / det
        c[:, 1] += (sxx * by - sxy * bx) / det
    d = pts_k - c[seg]
    e = np.hypot(d[:, 0], d[:, 1]) - radius
    rms = np.sqrt(np.add.reduceat(e * e, starts_k) / count_k)
    behind = np.hypot(c[:, 0], c[:, 1]) > nearest
    ok = (rms <= config.max_residual_m) & behind
    return Detections(
        stamp=scan.stamp, pos_robot=c[ok], radius=(radius + np.add.reduceat(e, starts_k) / count_k)[ok],
        width=width[keep][ok], num_points=count_k[ok].astype(np.int64), partial=partial[ok],
    )
