"""Person detection in one 2D scan: segmentation on range jumps, circle fitting, size gating (no ground truth).

Two looks of people (``DetectorConfig.look``): "body", one circle per person at the scan height
(steps 1-4 below), and "legs", two leg circles paired into a person (the "Legs" steps after them).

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

*Legs* (``look="legs"``, for pedestrians that show the LiDAR two legs at the scan height,
``twin.world.pedestrians``; no ground truth either):

1. Points and mixed pixels as above; segments cut at ``leg_segment_gap_m`` (0.12 m: one leg partly
   behind the other is often less than 0.2 m behind it; 0.2 m missed 2.0% of the eligible people
   at 20 pedestrians on two development episodes, 0.12 m 0.8%); only segments wider than two legs
   (``leg_blob_max_width_m``) are split at notches (``leg_split_depth_m``).
2. A segment at most ``leg_max_width_m`` wide across the beams is a leg when a circle of
   ``leg_radius_m`` fits it within ``leg_max_residual_m`` (started and pulled as for bodies). A
   segment up to ``leg_blob_max_width_m`` wide (or a narrower one whose single fit failed) is two
   legs in one segment: the split point whose two leg fits (from their centroids, each partly
   hidden by the other) have the smallest worse residual, when both pass. Every leg is at most
   ``leg_max_length_m`` end to end and at most ``leg_max_elongation_m`` longer end to end than
   across the beams (a grazing wall's pieces are narrow across the beams but long: this cut false
   legs on corridor walls 1.2 m and 2 m beside the robot from 90 and 104 to 22 and 47 per 100
   noisy scans). Widths across the beams are the angular span at the nearest range, which a mixed
   pixel behind a leg's edge does not stretch.
3. Pairing: legs at most ``leg_pair_max_m`` apart may be one person. Within each group of legs
   linked that way the pairing has as many pairs as possible, then the least sum of squared pair
   distances (exact over subsets for up to 12 legs, nearest pair first beyond). Nearest-first
   everywhere pairs a leg with a neighbour's closer leg and leaves both people's other legs alone
   (42% more false detections at 20 pedestrians). A pair is a person at its midpoint; a leg left
   alone is a person at the leg, flagged ``partial`` (its other leg is hidden, by the first one
   or by someone else: its centre is off by up to the leg's offset, 0.14 m median). A lone leg
   within ``leg_merge_m`` of a paired person is dropped (a piece of that person: 22% fewer false
   detections).

Limits of the legs mode: the settings were chosen on the crossing crowd of development seed 1 at
20 pedestrians (legs of the twin's gait, at most 0.45 m apart at 0.4 m height when walking at 1
m/s; 0.5 m pairs them, 0.6 m mispaired more). Walls are its weak side: the background seen
between a person's legs and the pieces of a wall at a corner or a grazing angle pass as lone legs
(about one false leg per scan with walls 4 m away on three sides, where the body mode has none);
the benchmark's open arena has none of them.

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
from twin.validation import require_choice, require_int, require_non_negative, require_positive

LOOKS = ("body", "legs")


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
    #: What people look like at the scan height: "body" (one circle of ``person_radius_m``) or "legs" (two
    #: leg circles of ``leg_radius_m``, paired into people; module docstring, "Legs").
    look: str = "body"
    leg_radius_m: float = 0.07
    #: The legs mode's segmentation gap: a person's two legs, one partly behind the other, are often less than
    #: ``segment_gap_m`` apart in range.
    leg_segment_gap_m: float = 0.12
    leg_min_points: int = 3
    #: A segment at most this wide is one leg (a 0.14 m leg plus edge effects) ...
    leg_max_width_m: float = 0.2
    #: ... one up to this wide two legs in one segment (touching, or one partly behind the other).
    leg_blob_max_width_m: float = 0.45
    #: ... and at most this long end to end (a grazing wall's pieces are narrow across the beams but long).
    leg_max_length_m: float = 0.25
    #: ... and at most this much longer end to end than across the beams.
    leg_max_elongation_m: float = 0.1
    leg_max_residual_m: float = 0.03
    #: Notch depth that splits a segment wider than ``leg_blob_max_width_m``.
    leg_split_depth_m: float = 0.08
    #: Two legs whose centres are at most this far apart are one person (ours: up to 0.51 m at 0.4 m height).
    leg_pair_max_m: float = 0.5
    #: A lone leg this close to a paired person is a piece of that person (0: keep it).
    leg_merge_m: float = 0.3

    def __post_init__(self) -> None:
        require_positive(self, "segment_gap_m", "person_radius_m", "min_width_m", "max_width_m", "max_residual_m",
                         "split_depth_m", "max_range_m", "leg_radius_m", "leg_max_width_m", "leg_blob_max_width_m",
                         "leg_max_residual_m", "leg_split_depth_m", "leg_pair_max_m", "leg_segment_gap_m",
                         "leg_max_length_m", "leg_max_elongation_m")
        require_choice(self, "look", LOOKS)
        require_non_negative(self, "leg_merge_m")
        require_int(self, "leg_min_points", minimum=2)
        if self.leg_max_width_m >= self.leg_blob_max_width_m:
            raise ValueError(f"DetectorConfig.leg_max_width_m ({self.leg_max_width_m}) must be below "
                             f"leg_blob_max_width_m ({self.leg_blob_max_width_m})")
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
    if c.look == "legs":
        pos, radius, width, count, partial = _legs_kernel(
            np.ascontiguousarray(scan.ranges, dtype=np.float64), float(scan.angle_min), float(scan.angle_increment),
            float(scan.range_min), float(min(scan.range_max, c.max_range_m)), c.leg_segment_gap_m,
            c.max_missing_beams, c.leg_min_points, c.leg_max_width_m, c.leg_blob_max_width_m, c.leg_max_residual_m,
            c.leg_split_depth_m, c.leg_radius_m, c.fit_iterations, c.prior_weight, c.edge_margin_beams,
            c.mixed_pixel_m, c.mixed_pixel_max_range_m, c.leg_pair_max_m, c.leg_merge_m, c.leg_max_length_m,
            c.leg_max_elongation_m,
        )
        return Detections(stamp=scan.stamp, pos_robot=pos, radius=radius, width=width, num_points=count,
                          partial=partial)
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
def _points(ranges, angle_min, inc, range_min, range_max, gap_m, mixed, mixed_range):
    """Valid beams as sensor-frame points (x, y, range, beam index; the first m rows), mixed pixels dropped."""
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
    return px, py, pr, beam, m


@njit(cache=True)
def _segments(px, py, pr, beam, m, gap_m, max_missing, min_points, max_width, split_depth):
    """Segments [seg_a[s], seg_b[s]) of the m points, s < k: cut at gaps, wide ones split at deep notches."""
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
    return seg_a, seg_b, k


@njit(cache=True)
def _fit_circle(px, py, a, b, radius, c0x, c0y, w, iterations):
    """Gauss-Newton fit of a circle of `radius` to points [a, b) from (c0x, c0y), pulled toward it with weight
    `w` (in points); returns the centre, the RMS and the mean of the point-to-circle distances."""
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
    count = b - a
    return cx, cy, math.sqrt(se / count), sum_e / count


@njit(cache=True)
def _fit_start(px, py, pr, beam, m, a, b, n, radius, gap_m, max_missing, edge_margin, prior_weight):
    """Where the fit of segment [a, b) starts, its prior weight, whether it is partial (cut by the field of
    view or by a nearer object beside it) and its nearest range (module docstring, step 3)."""
    count = b - a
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
        return mx * scale, my * scale, 0.0, True, nearest
    a0 = math.atan2(py[a], px[a])
    a1 = math.atan2(py[b - 1], px[b - 1])
    da = (a1 - a0 + math.pi) % (2.0 * math.pi) - math.pi
    bearing = a0 + 0.5 * da
    return (nearest + radius) * math.cos(bearing), (nearest + radius) * math.sin(bearing), prior_weight, False, \
        nearest


@njit(cache=True)
def _detect_kernel(ranges, angle_min, inc, range_min, range_max, gap_m, max_missing, min_points, min_width,
                   max_width, max_residual, split_depth, radius, iterations, prior_weight, edge_margin, mixed,
                   mixed_range):
    n = ranges.shape[0]
    px, py, pr, beam, m = _points(ranges, angle_min, inc, range_min, range_max, gap_m, mixed, mixed_range)
    seg_a, seg_b, k = _segments(px, py, pr, beam, m, gap_m, max_missing, min_points, max_width, split_depth)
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
        c0x, c0y, w, partial, nearest = _fit_start(px, py, pr, beam, m, a, b, n, radius, gap_m, max_missing,
                                                   edge_margin, prior_weight)
        cx, cy, rms, mean_e = _fit_circle(px, py, a, b, radius, c0x, c0y, w, iterations)
        if rms > max_residual or math.hypot(cx, cy) <= nearest:
            continue
        out_pos[found, 0], out_pos[found, 1] = cx, cy
        out_rad[found] = radius + mean_e
        out_w[found] = width
        out_n[found] = count
        out_partial[found] = partial
        found += 1
    return out_pos[:found], out_rad[:found], out_w[:found], out_n[:found], out_partial[:found]


@njit(cache=True)
def _legs_kernel(ranges, angle_min, inc, range_min, range_max, gap_m, max_missing, min_points, leg_width,
                 blob_width, max_residual, split_depth, radius, iterations, prior_weight, edge_margin, mixed,
                 mixed_range, pair_max, merge, max_length, elongation):
    """The "legs" look (module docstring): leg circles from the segments, then legs paired into people."""
    n = ranges.shape[0]
    px, py, pr, beam, m = _points(ranges, angle_min, inc, range_min, range_max, gap_m, mixed, mixed_range)
    # Only segments wider than two legs are split at notches: two legs in one segment are separated below, and
    # notch splits on a noisy flat wall would cut it into leg-sized pieces.
    seg_a, seg_b, k = _segments(px, py, pr, beam, m, gap_m, max_missing, min_points, blob_width, split_depth)
    # Legs: centre, fitted radius, end points (for the width), points, partial.
    cap = 2 * k + 1
    lx = np.empty(cap)
    ly = np.empty(cap)
    lr = np.empty(cap)
    la = np.empty(cap, np.int64)
    lb = np.empty(cap, np.int64)
    lpart = np.empty(cap, np.bool_)
    nl = 0
    for s in range(k):
        a, b = seg_a[s], seg_b[s]
        count = b - a
        if count < min_points:
            continue
        width = _lateral_width(pr, beam, a, b, inc)
        if width <= leg_width:
            c0x, c0y, w, partial, nearest = _fit_start(px, py, pr, beam, m, a, b, n, radius, gap_m, max_missing,
                                                       edge_margin, prior_weight)
            cx, cy, rms, mean_e = _fit_circle(px, py, a, b, radius, c0x, c0y, w, iterations)
            if rms <= max_residual and math.hypot(cx, cy) > nearest and _leg_like(px, py, pr, beam, inc, a, b,
                                                                                   max_length, elongation):
                lx[nl], ly[nl], lr[nl], la[nl], lb[nl], lpart[nl] = cx, cy, radius + mean_e, a, b, partial
                nl += 1
                continue
        if width <= blob_width and count >= 2 * min_points:
            # Two legs in one segment with no notch between them (one partly behind the other): the split
            # whose two leg fits (from their centroids, each hiding part of the other) leave the least error.
            best, best_cost = -1, np.inf
            bx0, by0, bx1, by1, br0, br1 = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
            for cut in range(a + min_points, b - min_points + 1):
                if max(_lateral_width(pr, beam, a, cut, inc), _lateral_width(pr, beam, cut, b, inc)) > leg_width:
                    continue
                x0, y0 = _centroid_start(px, py, a, cut, radius)
                x1, y1 = _centroid_start(px, py, cut, b, radius)
                cx0, cy0, rms0, e0 = _fit_circle(px, py, a, cut, radius, x0, y0, 0.0, iterations)
                cx1, cy1, rms1, e1 = _fit_circle(px, py, cut, b, radius, x1, y1, 0.0, iterations)
                cost = max(rms0, rms1)
                if cost < best_cost and _leg_like(px, py, pr, beam, inc, a, cut, max_length, elongation) \
                        and _leg_like(px, py, pr, beam, inc, cut, b, max_length, elongation):
                    best, best_cost = cut, cost
                    bx0, by0, bx1, by1, br0, br1 = cx0, cy0, cx1, cy1, radius + e0, radius + e1
            if best >= 0 and best_cost <= max_residual:
                lx[nl], ly[nl], lr[nl], la[nl], lb[nl], lpart[nl] = bx0, by0, br0, a, best, True
                lx[nl + 1], ly[nl + 1], lr[nl + 1], la[nl + 1], lb[nl + 1], lpart[nl + 1] = bx1, by1, br1, best, b, True
                nl += 2
    mate = _pair_legs(lx[:nl], ly[:nl], pair_max)
    out_pos = np.empty((nl, 2))
    out_rad = np.empty(nl)
    out_w = np.empty(nl)
    out_n = np.empty(nl, np.int64)
    out_partial = np.empty(nl, np.bool_)
    found = 0
    for i in range(nl):
        j = mate[i]
        if 0 <= j < i:
            continue  # reported with its mate
        if j < 0:  # one leg (the other hidden, or out of range): a person, flagged partial
            out_pos[found, 0], out_pos[found, 1] = lx[i], ly[i]
            out_rad[found] = lr[i]
            out_w[found] = math.hypot(px[lb[i] - 1] - px[la[i]], py[lb[i] - 1] - py[la[i]])
            out_n[found] = lb[i] - la[i]
            out_partial[found] = True
        else:
            out_pos[found, 0], out_pos[found, 1] = 0.5 * (lx[i] + lx[j]), 0.5 * (ly[i] + ly[j])
            out_rad[found] = 0.5 * (lr[i] + lr[j])
            w = 0.0
            for u in (la[i], lb[i] - 1):
                for v in (la[j], lb[j] - 1):
                    w = max(w, math.hypot(px[u] - px[v], py[u] - py[v]))
            out_w[found] = w
            out_n[found] = lb[i] - la[i] + lb[j] - la[j]
            out_partial[found] = False
        found += 1
    keep = np.ones(found, np.bool_)
    if merge > 0.0:
        for i in range(found):
            if out_partial[i]:
                for j in range(found):
                    if not out_partial[j] and math.hypot(out_pos[i, 0] - out_pos[j, 0],
                                                         out_pos[i, 1] - out_pos[j, 1]) <= merge:
                        keep[i] = False
                        break
    return out_pos[:found][keep], out_rad[:found][keep], out_w[:found][keep], out_n[:found][keep], \
        out_partial[:found][keep]


@njit(cache=True)
def _leg_like(px, py, pr, beam, inc, a, b, max_length, max_elongation):
    """Whether points [a, b) have a leg's extent: at most `max_length` end to end, and at most `max_elongation`
    longer end to end than across the line of sight (a piece of a wall seen at a grazing angle is narrow
    across the beams but long along them)."""
    length = math.hypot(px[b - 1] - px[a], py[b - 1] - py[a])
    return length <= max_length and length <= _lateral_width(pr, beam, a, b, inc) + max_elongation


@njit(cache=True)
def _lateral_width(pr, beam, a, b, inc):
    """Width of points [a, b) across the line of sight: their angular span at the nearest range (a mixed
    pixel or a grazing edge, which stretch a leg's end-to-end width along the beams, do not widen it)."""
    nearest = np.inf
    for j in range(a, b):
        nearest = min(nearest, pr[j])
    return nearest * (beam[b - 1] - beam[a]) * inc


@njit(cache=True)
def _centroid_start(px, py, a, b, radius):
    """The centroid of points [a, b), pushed 0.8 radius further from the sensor (a partial silhouette's start)."""
    mx, my = 0.0, 0.0
    for j in range(a, b):
        mx += px[j]
        my += py[j]
    mx /= b - a
    my /= b - a
    scale = 1.0 + 0.8 * radius / math.hypot(mx, my)
    return mx * scale, my * scale


#: Largest group of mutually reachable legs paired exactly (2^12 subsets); larger ones are paired greedily.
_EXACT_PAIRING_LEGS = 12


@njit(cache=True)
def _pair_legs(x, y, pair_max):
    """Each leg's mate (-1: none). Legs at most `pair_max` apart may pair. Within each group of legs linked by
    such pairs: as many pairs as possible, then the least sum of squared pair distances (exact, over subsets,
    for groups of up to _EXACT_PAIRING_LEGS legs; nearest pair first beyond that). Taking the nearest pair
    first everywhere would pair a leg with a neighbour's nearer leg and leave both people's other legs alone."""
    n = x.shape[0]
    mate = np.full(n, -1, np.int64)
    comp = np.full(n, -1, np.int64)
    stack = np.empty(n, np.int64)
    members = np.empty(n, np.int64)
    for start in range(n):
        if comp[start] >= 0:
            continue
        comp[start] = start
        stack[0] = start
        top, size = 1, 0
        while top > 0:
            top -= 1
            i = stack[top]
            members[size] = i
            size += 1
            for j in range(n):
                if comp[j] < 0 and math.hypot(x[i] - x[j], y[i] - y[j]) <= pair_max:
                    comp[j] = start
                    stack[top] = j
                    top += 1
        if size < 2:
            continue
        if size <= _EXACT_PAIRING_LEGS:
            _pair_exact(x, y, members[:size].copy(), pair_max, mate)
        else:
            _pair_greedy(x, y, members[:size].copy(), pair_max, mate)
    return mate


@njit(cache=True)
def _pair_exact(x, y, idx, pair_max, mate):
    """Best pairing of legs `idx` (see _pair_legs) by dynamic programming over subsets; writes `mate`."""
    c = idx.shape[0]
    full = (1 << c) - 1
    d2 = np.full((c, c), np.inf)
    for i in range(c):
        for j in range(c):
            d = math.hypot(x[idx[i]] - x[idx[j]], y[idx[i]] - y[idx[j]])
            if i != j and d <= pair_max:
                d2[i, j] = d * d
    pairs = np.zeros(full + 1, np.int64)
    cost = np.zeros(full + 1)
    choice = np.full(full + 1, -1, np.int64)  # the lowest leg's mate in the best pairing of the subset, -1 alone
    for mask in range(1, full + 1):
        i = 0
        while not (mask >> i) & 1:
            i += 1
        rest = mask & ~(1 << i)
        best_p, best_c, best_j = pairs[rest], cost[rest], -1
        for j in range(i + 1, c):
            if (rest >> j) & 1 and d2[i, j] < np.inf:
                sub = rest & ~(1 << j)
                p_, c_ = pairs[sub] + 1, cost[sub] + d2[i, j]
                if p_ > best_p or (p_ == best_p and c_ < best_c):
                    best_p, best_c, best_j = p_, c_, j
        pairs[mask], cost[mask], choice[mask] = best_p, best_c, best_j
    mask = full
    while mask:
        i = 0
        while not (mask >> i) & 1:
            i += 1
        j = choice[mask]
        mask &= ~(1 << i)
        if j >= 0:
            mask &= ~(1 << j)
            mate[idx[i]], mate[idx[j]] = idx[j], idx[i]


@njit(cache=True)
def _pair_greedy(x, y, idx, pair_max, mate):
    """Nearest pair first among legs `idx`; writes `mate`."""
    c = idx.shape[0]
    pd = np.empty(c * (c - 1) // 2)
    pi = np.empty(pd.shape[0], np.int64)
    pj = np.empty(pd.shape[0], np.int64)
    q = 0
    for a in range(c):
        for b in range(a + 1, c):
            d = math.hypot(x[idx[a]] - x[idx[b]], y[idx[a]] - y[idx[b]])
            if d <= pair_max:
                pd[q], pi[q], pj[q] = d, idx[a], idx[b]
                q += 1
    for t in np.argsort(pd[:q], kind="mergesort"):
        i, j = pi[t], pj[t]
        if mate[i] < 0 and mate[j] < 0:
            mate[i], mate[j] = j, i
