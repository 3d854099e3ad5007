"""Person detection in one 2D scan: segmentation on range jumps, circle fitting, size gating (no ground truth).

API::

    detections = detect(scan, DetectorConfig())   # twin.contracts.Detections, robot frame

1. *Segmentation.* Valid beams become points in the sensor frame (the LiDAR sits on the robot's
   vertical axis, so the sensor frame is the robot frame). A *mixed pixel* is dropped first: a point
   within ``mixed_pixel_max_range_m`` whose range lies between its two neighbours' and more than
   ``mixed_pixel_m`` from each, while the next beams out on both sides are flat (the echo of a beam
   straddling an edge, averaged between the two surfaces). Left in, such a point bridges the range
   jump between a person and whoever stands behind, and the two become one segment; dropping it
   raised precision at 20 pedestrians from 0.996 to 0.999 and cut identity switches by 16% (16
   development episodes). A grazing wall, whose ranges ramp steadily, is left alone: the two steps
   beyond each neighbour must be flat, the jump across the point must exceed ``segment_gap_m``, and
   beyond 10 m the rule stops. A new
   segment starts where consecutive points are more than ``segment_gap_m`` apart or more than
   ``max_missing_beams`` invalid beams lie between them. Two people standing shoulder to shoulder
   give one wide segment with a deep notch between the two arcs: a segment wider than
   ``max_width_m`` is split at its deepest interior range maximum when that notch is
   ``split_depth_m`` deep (people, not walls, have notches), both on the raw ranges and, at half
   that depth, on ranges smoothed by a 3-point median (a noisy flat wall has single-beam notches).
2. *Circle fit.* Each segment gets a circle of the known body radius ``person_radius_m``
   (the detector's prior about people; the pedestrians' capsule radius at the scan height), by a
   few Gauss-Newton steps on the point-to-circle distances. The start is the symmetric-silhouette guess: on the bearing
   halfway between the segment's end beams, ``person_radius_m`` behind the nearest point; a weak
   pull (``prior_weight``, in points) toward it keeps the ill-determined direction of short arcs
   from wandering.
3. *Gating.* A segment is a person when it has ``min_points`` points, its end-to-end width lies in
   ``[min_width_m, max_width_m]``, the RMS distance of its points to the circle is at most
   ``max_residual_m`` (a flat wall piece does not fit a 0.3 m circle) and the centre lies behind the
   surface. A segment cut by the field of view's ends (``edge_margin_beams``) or by a nearer object
   beside it has no symmetric silhouette: its fit starts from the centroid, one radius further
   out, without the prior pull (on 8 episodes of 20 pedestrians this cut the tracks' position RMSE
   from 0.15 to 0.12 m and left their velocity error unchanged).
   Walls and the arena's edges are long segments and fail the width gate.
4. *Partial silhouettes* (cut by the field of view, or by a nearer object just beside the segment)
   are flagged ``partial``: their centres are biased as the occluder slides over them, and the
   tracker trusts them less.

The whole pass over the beams is one numba-compiled kernel (``cache=True``; the first call in a
fresh environment compiles it for a few seconds), about 50 us per scan instead of the ~300 us of
the numpy version it replaced (same results; both measured on the shared, loaded 2-core machine).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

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
    mixed_pixel_m: float = 0.05
    mixed_pixel_max_range_m: float = 10.0

    def __post_init__(self) -> None:
        require_positive(self, "segment_gap_m", "person_radius_m", "min_width_m", "max_width_m", "max_residual_m",
                         "split_depth_m", "max_range_m")
        require_non_negative(self, "prior_weight", "mixed_pixel_m", "mixed_pixel_max_range_m")
        require_int(self, "max_missing_beams", minimum=0)
        require_int(self, "min_points", minimum=2)
        require_int(self, "fit_iterations", minimum=0)
        require_int(self, "edge_margin_beams", minimum=0)
        if self.min_width_m >= self.max_width_m:
            raise ValueError(f"DetectorConfig.min_width_m ({self.min_width_m}) must be below max_width_m "
                             f"({self.max_width_m})")


def detect(scan: LaserScan, config: DetectorConfig = DetectorConfig()) -> Detections:
    """Person candidates of `scan` in the robot frame (see the module docstring)."""
    c = config
    pos, radius, width, count, partial = _detect_kernel(
        np.ascontiguousarray(scan.ranges, dtype=np.float64), float(scan.angle_min), float(scan.angle_increment),
        float(scan.range_min), float(min(scan.range_max, c.max_range_m)), c.segment_gap_m, c.max_missing_beams,
        c.min_points, c.min_width_m, c.max_width_m, c.max_residual_m, c.split_depth_m, c.person_radius_m,
        c.fit_iterations, c.prior_weight, c.edge_margin_beams, c.mixed_pixel_m,
        c.mixed_pixel_max_range_m,
    )
    return Detections(stamp=scan.stamp, pos_robot=pos, radius=radius, width=width, num_points=count, partial=partial)


@njit(cache=True)
def _notch(r: np.ndarray, a: int, b: int, min_points: int) -> tuple[int, float]:
    """Deepest interior range maximum of points [a, b): (offset, depth below the nearer side's closest point).

    The depth is the smaller of the raw one and twice the one on ranges smoothed by a 3-point running
    median: on raw ranges a wide flat surface shows noise "notches" of about 5 sigma (its highest point
    against its lowest), which cut a wall near the robot into person-sized pieces; the notch between two
    people spans several beams and keeps most of its depth under the median."""
    length = b - a
    rs = np.empty(length)
    for j in range(length):
        lo_j, hi_j = max(a, a + j - 1), min(b, a + j + 2)
        rs[j] = np.median(r[lo_j:hi_j])
    best, best_depth = -1, -np.inf
    for src in range(2):
        v = r[a:b] if src == 0 else rs
        left = np.empty(length)
        right = np.empty(length)
        lo = np.inf
        for j in range(length):
            lo = min(lo, v[j])
            left[j] = lo
        lo = np.inf
        for j in range(length - 1, -1, -1):
            lo = min(lo, v[j])
            right[j] = lo
        if src == 0:
            for j in range(min_points, length - min_points):
                depth = v[j] - max(left[j - 1], right[j + 1])
                if depth > best_depth:
                    best, best_depth = j, depth
        elif best >= 0:
            best_depth = min(best_depth, 2.0 * (v[best] - max(left[best - 1], right[best + 1])))
    return a + best, best_depth


@njit(cache=True)
def _detect_kernel(ranges, angle_min, inc, range_min, range_max, gap_m, max_missing, min_points, min_width,
                   max_width, max_residual, split_depth, radius, iterations, prior_weight, edge_margin, mixed,
                   mixed_range):
    n = ranges.shape[0]
    px = np.empty(n)
    py = np.empty(n)
    pr = np.empty(n)
    beam = np.empty(n, np.int64)
    m = 0
    for i in range(n):
        r = ranges[i]
        if mixed > 0.0 and 2 < i < n - 3:
            ra, rb = ranges[i - 1], ranges[i + 1]
            d1, d2 = r - ra, rb - r
            step = min(abs(d1), abs(d2))
            if d1 * d2 > 0.0 and step > mixed and min(ra, rb) < mixed_range and abs(rb - ra) > gap_m and max(
                    abs(ra - ranges[i - 2]), abs(ranges[i - 2] - ranges[i - 3]), abs(ranges[i + 2] - rb),
                    abs(ranges[i + 3] - ranges[i + 2])) < 0.5 * step:
                continue  # between two flat neighbourhoods, far from both: an echo averaged over an edge
        if r >= range_min and r < range_max:  # False for nan
            a = angle_min + inc * i
            px[m] = r * math.cos(a)
            py[m] = r * math.sin(a)
            pr[m] = r
            beam[m] = i
            m += 1
    # Segments: cut at gaps; then split wide ones at deep notches (depth-first, so in order).
    raw = np.empty(m + 1, np.int64)
    ns = 0
    for j in range(m):
        jump = j > 0 and math.hypot(px[j] - px[j - 1], py[j] - py[j - 1]) > gap_m
        if j == 0 or jump or beam[j] - beam[j - 1] > max_missing + 1:
            raw[ns] = j
            ns += 1
    raw[ns] = m
    seg_a = np.empty(m + 1, np.int64)
    seg_b = np.empty(m + 1, np.int64)
    k = 0
    stack_a = np.empty(m + 1, np.int64)
    stack_b = np.empty(m + 1, np.int64)
    for s in range(ns):
        top = 0
        stack_a[0], stack_b[0] = raw[s], raw[s + 1]
        top = 1
        while top > 0:
            top -= 1
            a, b = stack_a[top], stack_b[top]
            if b - a >= 2 * min_points and math.hypot(px[b - 1] - px[a], py[b - 1] - py[a]) > max_width:
                cut, depth = _notch(pr, a, b, min_points)
                if cut > a and depth >= split_depth:
                    stack_a[top], stack_b[top] = cut, b  # right half popped after the left one
                    stack_a[top + 1], stack_b[top + 1] = a, cut
                    top += 2
                    continue
            seg_a[k], seg_b[k] = a, b
            k += 1
    out_pos = np.empty((k, 2))
    out_rad = np.empty(k)
    out_w = np.empty(k)
    out_n = np.empty(k, np.int64)
    out_partial = np.empty(k, np.bool_)
    found = 0
    for s in range(k):
        a, b = seg_a[s], seg_b[s]
        count = b - a
        if count < min_points:
            continue
        width = math.hypot(px[b - 1] - px[a], py[b - 1] - py[a])
        if width < min_width or width > max_width:
            continue
        cut_fov = beam[a] < edge_margin or beam[b - 1] > n - 1 - edge_margin
        occ = (a > 0 and beam[a] - beam[a - 1] <= max_missing + 1 and pr[a - 1] < pr[a] - gap_m) or (
            b < m and beam[b] - beam[b - 1] <= max_missing + 1 and pr[b] < pr[b - 1] - gap_m)
        nearest = np.inf
        for j in range(a, b):
            nearest = min(nearest, pr[j])
        if cut_fov or occ:
            # No symmetric silhouette: from the centroid, one radius further out, no prior pull.
            mx, my = 0.0, 0.0
            for j in range(a, b):
                mx += px[j]
                my += py[j]
            mx /= count
            my /= count
            scale = 1.0 + 0.8 * radius / math.hypot(mx, my)
            c0x, c0y = mx * scale, my * scale
            w = 0.0
        else:
            a0 = math.atan2(py[a], px[a])
            a1 = math.atan2(py[b - 1], px[b - 1])
            da = (a1 - a0 + math.pi) % (2.0 * math.pi) - math.pi
            bearing = a0 + 0.5 * da
            c0x, c0y = (nearest + radius) * math.cos(bearing), (nearest + radius) * math.sin(bearing)
            w = prior_weight
        cx, cy = c0x, c0y
        for _ in range(iterations):
            sxx, sxy, syy, bx, by = w, 0.0, w, -w * (cx - c0x), -w * (cy - c0y)
            for j in range(a, b):
                dx, dy = px[j] - cx, py[j] - cy
                d = max(math.hypot(dx, dy), 1e-9)
                ux, uy = dx / d, dy / d
                e = d - radius
                sxx += ux * ux
                sxy += ux * uy
                syy += uy * uy
                bx += ux * e
                by += uy * e
            det = sxx * syy - sxy * sxy
            cx += (syy * bx - sxy * by) / det
            cy += (sxx * by - sxy * bx) / det
        se, sum_e = 0.0, 0.0
        for j in range(a, b):
            e = math.hypot(px[j] - cx, py[j] - cy) - radius
            se += e * e
            sum_e += e
        if math.sqrt(se / count) > max_residual or math.hypot(cx, cy) <= nearest:
            continue
        out_pos[found, 0], out_pos[found, 1] = cx, cy
        out_rad[found] = radius + sum_e / count
        out_w[found] = width
        out_n[found] = count
        out_partial[found] = cut_fov or occ
        found += 1
    return out_pos[:found], out_rad[:found], out_w[:found], out_n[:found], out_partial[:found]
