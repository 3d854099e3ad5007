"""Perception metrics against ground truth: detection precision/recall, track RMSE, identity switches, MOTA.

Ground truth enters perception only here (and the caller hands it over as plain arrays).

API::

    acc = PerceptionMetrics(MetricsConfig())
    acc.add(dt_s=0.025, det_pos_robot=detections.pos_robot, gt_pos_robot=..., visible_fraction=...,
            tracks=tracks, gt_pos_world=..., gt_vel_world=..., robot_pos_world=true_xy)
    acc.summary()   # dict; PerceptionMetrics.combine([...]) aggregates episodes

Definitions (per scan; sums over scans, then ratios):

* Detections match pedestrians one to one (Hungarian on distance) within ``match_dist_m`` (0.3 m).
  *Recall*: matched / pedestrians within ``near_m`` (8 m) of the sensor with at least
  ``min_visible_fraction`` (half) of their width unoccluded. *recall_all*: matched / all pedestrians.
  *Precision*: matched / detections within ``near_m``.
* Confirmed tracks match pedestrians one to one within ``track_match_dist_m`` (0.5 m, the usual
  CLEAR-MOT threshold for people tracked on the ground plane). As in CLEAR-MOT, a pair of the
  previous scan is kept while it stays within the threshold; the others are matched by the
  Hungarian method. *position_rmse_m* over matched tracks;
  *velocity_rmse_m_s* over matched tracks older than ``min_track_age_s`` (1 s).
* *Identity switch*: a pedestrian matched to a track id different from the one it was last
  matched to. Reported per 100 track-seconds (confirmed tracks x scan period).
* *MOTA* (CLEAR-MOT, Bernardin & Stiefelhagen 2008): 1 - (FN + FP + IDSW) / GT, where GT and FN
  count the eligible pedestrians (near and half visible, as for recall), FP the confirmed tracks
  within ``near_m`` matched to no pedestrian; a track on an occluded pedestrian is neither.

``visible_fraction`` turns the LiDAR's noise-free per-beam hit ids into each pedestrian's
unoccluded share of its angular width. ``visible_fraction_legs`` does the same for pedestrians in
the "legs" look (``twin.world.pedestrians``), whose LiDAR-visible geoms are two legs: the share of
the union of the two legs' angular widths (at the scan height) that their own surfaces fill, so a
leg hidden behind the other leg of the same person does not count as occluded (nothing stands in
front of that person), and a person is "half visible" when other people or objects hide at most
half of its silhouette, as in the body look. ``twin.sensors.visibility.PedestrianVisibility`` picks
the one of a scene's look and feeds it from a LiDAR's last scan.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit
from scipy.optimize import linear_sum_assignment

from twin.contracts import Tracks
from twin.validation import require_in_range, require_non_negative, require_positive


@dataclass(frozen=True, kw_only=True)
class MetricsConfig:
    match_dist_m: float = 0.3
    track_match_dist_m: float = 0.5
    near_m: float = 8.0
    min_visible_fraction: float = 0.5
    min_track_age_s: float = 1.0

    def __post_init__(self) -> None:
        require_positive(self, "match_dist_m", "track_match_dist_m", "near_m")
        require_in_range(self, "min_visible_fraction", 0.0, 1.0)
        require_non_negative(self, "min_track_age_s")


def visible_fraction(
    true_geom: np.ndarray, angle_increment: float, ped_geom: np.ndarray,
    ped_pos_sensor: np.ndarray, ped_radius: float,
) -> np.ndarray:
    """(N,) share of each pedestrian's angular width that its own surface fills in a noise-free scan.

    `true_geom`: (n,) geom id hit by each beam; `ped_geom`: (N,) each pedestrian's geom id;
    `ped_pos_sensor`: (N, 2) centres in the sensor frame. Outside the field of view counts as hidden.
    """
    return _visible_fraction(np.ascontiguousarray(true_geom, np.int64), float(angle_increment),
                             np.ascontiguousarray(ped_geom, np.int64), np.ascontiguousarray(ped_pos_sensor, np.float64),
                             float(ped_radius))


@njit(cache=True)
def _beams_on(true_geom, geoms):
    """(N,) beams that hit any of pedestrian i's geoms `geoms[i]` ((N, K) geom ids), from the per-beam hit ids."""
    n = geoms.shape[0]
    top = -1
    for i in range(n):
        for k in range(geoms.shape[1]):
            top = max(top, geoms[i, k])
    who = np.full(top + 2, -1, np.int64)  # geom id -> pedestrian index
    for i in range(n):
        for k in range(geoms.shape[1]):
            who[geoms[i, k]] = i
    hits = np.zeros(n)
    for g in true_geom:
        if 0 <= g <= top and who[g] >= 0:
            hits[who[g]] += 1.0
    return hits


@njit(cache=True)
def _visible_fraction(true_geom, angle_increment, ped_geom, ped_pos_sensor, ped_radius):
    n = ped_geom.shape[0]
    hits = _beams_on(true_geom, ped_geom.reshape(n, 1))
    out = np.empty(n)
    for i in range(n):
        d = math.hypot(ped_pos_sensor[i, 0], ped_pos_sensor[i, 1])
        half = math.asin(min(max(ped_radius / max(d, 1e-9), 0.0), 1.0))
        # Beams the full, unoccluded silhouette spans; beams outside the field of view never hit, so
        # a pedestrian half outside it counts half hidden.
        expected = max(2.0 * half / angle_increment, 1.0)
        out[i] = min(max(hits[i] / expected, 0.0), 1.0)
    return out


def visible_fraction_legs(
    true_geom: np.ndarray, angle_increment: float, leg_geom: np.ndarray, leg_pos_sensor: np.ndarray,
    leg_radius: float,
) -> np.ndarray:
    """(N,) share of the union of each pedestrian's two legs' angular widths that the legs fill (module docstring).

    `leg_geom`: (N, 2) geom ids of each pedestrian's legs; `leg_pos_sensor`: (N, 2, 2) the legs' centres at the
    scan height in the sensor frame. Outside the field of view counts as hidden.
    """
    return _visible_fraction_legs(np.ascontiguousarray(true_geom, np.int64), float(angle_increment),
                                  np.ascontiguousarray(leg_geom, np.int64),
                                  np.ascontiguousarray(leg_pos_sensor, np.float64), float(leg_radius))


@njit(cache=True)
def _visible_fraction_legs(true_geom, angle_increment, leg_geom, leg_pos, leg_radius):
    n = leg_geom.shape[0]
    hits = _beams_on(true_geom, leg_geom)
    out = np.empty(n)
    for i in range(n):
        lo = np.empty(2)
        hi = np.empty(2)
        for k in range(2):
            d = math.hypot(leg_pos[i, k, 0], leg_pos[i, k, 1])
            half = math.asin(min(max(leg_radius / max(d, 1e-9), 0.0), 1.0))
            bearing = math.atan2(leg_pos[i, k, 1], leg_pos[i, k, 0])
            lo[k], hi[k] = bearing - half, bearing + half
        # The second interval relative to the first, on the short way round.
        shift = (0.5 * (lo[1] + hi[1]) - 0.5 * (lo[0] + hi[0]) + math.pi) % (2.0 * math.pi) - math.pi
        c = 0.5 * (lo[0] + hi[0]) + shift
        h1 = 0.5 * (hi[1] - lo[1])
        lo1, hi1 = c - h1, c + h1
        overlap = max(0.0, min(hi[0], hi1) - max(lo[0], lo1))
        width = (hi[0] - lo[0]) + (hi1 - lo1) - overlap
        expected = max(width / angle_increment, 1.0)
        out[i] = min(max(hits[i] / expected, 0.0), 1.0)
    return out


def _match(a: np.ndarray, b: np.ndarray, max_dist: float) -> tuple[np.ndarray, np.ndarray]:
    """Minimum-distance one-to-one matching of rows of `a` to rows of `b` within `max_dist` (pairs sorted by row).

    When no gated candidate competes with another (every row and column has at most one pair within
    `max_dist`, the usual case at 0.3-0.5 m), the assignment is those pairs and the Hungarian call is skipped.
    """
    if len(a) == 0 or len(b) == 0:
        return _NO_PAIRS, _NO_PAIRS
    r, c, conflict, d = _gated_pairs_kernel(np.ascontiguousarray(a, np.float64), np.ascontiguousarray(b, np.float64),
                                            max_dist)
    if not conflict:
        return r, c
    r, c = linear_sum_assignment(d)
    ok = d[r, c] <= max_dist
    return r[ok], c[ok]


_NO_PAIRS = np.zeros(0, np.int64)


@njit(cache=True)
def _gated_pairs_kernel(a, b, max_dist):
    """The pairs within `max_dist` when none competes with another (conflict False); else no pairs, conflict
    True and the cost matrix for the Hungarian method (distance where gated, 1e6 elsewhere)."""
    n, m = a.shape[0], b.shape[0]
    d = np.empty((n, m))
    row_hits = np.zeros(n, np.int64)
    col_hits = np.zeros(m, np.int64)
    conflict = False
    for i in range(n):
        for j in range(m):
            dij = math.hypot(a[i, 0] - b[j, 0], a[i, 1] - b[j, 1])
            d[i, j] = dij
            if dij <= max_dist:
                row_hits[i] += 1
                col_hits[j] += 1
                if row_hits[i] > 1 or col_hits[j] > 1:
                    conflict = True
    k = 0
    if conflict:
        for i in range(n):
            for j in range(m):
                if d[i, j] > max_dist:
                    d[i, j] = 1e6
        return np.zeros(0, np.int64), np.zeros(0, np.int64), True, d
    r = np.empty(n, np.int64)
    c = np.empty(n, np.int64)
    for i in range(n):
        if row_hits[i]:
            for j in range(m):
                if d[i, j] <= max_dist:
                    r[k], c[k] = i, j
                    k += 1
    return r[:k], c[:k], False, d


@njit(cache=True)
def _within(pos: np.ndarray, centre_x: float, centre_y: float, radius: float) -> np.ndarray:
    """(n,) whether each row of `pos` lies within `radius` of the centre."""
    out = np.empty(pos.shape[0], np.bool_)
    for i in range(pos.shape[0]):
        out[i] = math.hypot(pos[i, 0] - centre_x, pos[i, 1] - centre_y) <= radius
    return out


@dataclass
class PerceptionMetrics:
    """Accumulates scans of one or more episodes (see the module docstring)."""

    config: MetricsConfig = field(default_factory=MetricsConfig)
    counts: dict = field(default_factory=lambda: dict.fromkeys(
        ("eligible", "eligible_matched", "gt", "gt_matched", "det_near", "det_near_matched", "fp", "fn",
         "id_switches", "pos_n", "vel_n"), 0))
    sums: dict = field(default_factory=lambda: {"pos_se": 0.0, "vel_se": 0.0, "track_s": 0.0})
    _last_id: dict = field(default_factory=dict)
    _prev_pairs: dict = field(default_factory=dict)

    def new_episode(self) -> None:
        """Forget identities (track ids restart with a new tracker)."""
        self._last_id = {}
        self._prev_pairs = {}

    def add(self, *, dt_s: float, det_pos_robot: np.ndarray, gt_pos_robot: np.ndarray,
            visible_fraction: np.ndarray, tracks: Tracks, gt_pos_world: np.ndarray, gt_vel_world: np.ndarray,
            robot_pos_world: np.ndarray) -> None:
        cfg, n = self.config, self.counts
        det_pos_robot = np.ascontiguousarray(det_pos_robot, np.float64)
        gt_pos_robot = np.ascontiguousarray(gt_pos_robot, np.float64)
        near = _within(gt_pos_robot, 0.0, 0.0, cfg.near_m)
        eligible = near & (visible_fraction >= cfg.min_visible_fraction)
        di, gi = _match(det_pos_robot, gt_pos_robot, cfg.match_dist_m)
        det_near = _within(det_pos_robot, 0.0, 0.0, cfg.near_m)
        n["eligible"] += int(np.count_nonzero(eligible))
        n["eligible_matched"] += int(np.count_nonzero(eligible[gi]))
        n["gt"] += len(gt_pos_robot)
        n["gt_matched"] += len(gi)
        n["det_near"] += int(np.count_nonzero(det_near))
        n["det_near_matched"] += int(np.count_nonzero(det_near[di]))

        conf = np.flatnonzero(tracks.confirmed)
        t_pos, t_vel = tracks.pos_world[conf], tracks.vel_world[conf]
        conf_ids = tracks.ids[conf]
        ti, gj = self._track_pairs(conf_ids, t_pos, gt_pos_world)
        self.sums["track_s"] += len(conf) * dt_s
        err = t_pos[ti] - gt_pos_world[gj]
        self.sums["pos_se"] += float(np.einsum("ij,ij->", err, err))
        n["pos_n"] += len(ti)
        old = tracks.age_s[conf][ti] >= cfg.min_track_age_s
        verr = (t_vel[ti] - gt_vel_world[gj])[old]
        self.sums["vel_se"] += float(np.einsum("ij,ij->", verr, verr))
        n["vel_n"] += int(np.count_nonzero(old))
        gl, ids = gj.tolist(), conf_ids[ti].tolist()
        last_id = self._last_id
        for g, tid in zip(gl, ids, strict=True):
            last = last_id.get(g)
            if last is not None and last != tid:
                n["id_switches"] += 1
            last_id[g] = tid
        self._prev_pairs = dict(zip(gl, ids, strict=True))
        matched_gt = np.zeros(len(gt_pos_world), bool)
        matched_gt[gj] = True
        n["fn"] += int(np.count_nonzero(eligible & ~matched_gt))
        unmatched = np.ones(len(conf), bool)
        unmatched[ti] = False
        if len(conf):
            track_near = _within(np.ascontiguousarray(t_pos, np.float64), float(robot_pos_world[0]),
                                 float(robot_pos_world[1]), cfg.near_m)
            n["fp"] += int(np.count_nonzero(unmatched & track_near))

    def _track_pairs(self, ids: np.ndarray, t_pos: np.ndarray, gt_pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """CLEAR-MOT correspondence: last scan's pairs are kept while still within the threshold,
        the rest are matched by the Hungarian method on distance."""
        thr = self.config.track_match_dist_m
        keep_t, keep_g = [], []
        if self._prev_pairs and len(ids):
            row = {tid: i for i, tid in enumerate(ids.tolist())}
            tp, gp = t_pos.tolist(), gt_pos.tolist()
            for g, tid in self._prev_pairs.items():
                i = row.get(tid)
                if i is not None and g < len(gp) and math.hypot(tp[i][0] - gp[g][0], tp[i][1] - gp[g][1]) <= thr:
                    keep_t.append(i)
                    keep_g.append(g)
        if not keep_t:
            return _match(t_pos, gt_pos, thr)
        free_t, free_g = np.ones(len(t_pos), bool), np.ones(len(gt_pos), bool)
        free_t[keep_t] = False
        free_g[keep_g] = False
        free_t, free_g = np.flatnonzero(free_t), np.flatnonzero(free_g)
        r, c = _match(t_pos[free_t], gt_pos[free_g], thr)
        return (np.concatenate([np.asarray(keep_t, np.int64), free_t[r]]),
                np.concatenate([np.asarray(keep_g, np.int64), free_g[c]]))

    def summary(self) -> dict:
        n, s = self.counts, self.sums

        def ratio(a: float, b: float) -> float:
            return float(a / b) if b else float("nan")

        return {
            "recall": ratio(n["eligible_matched"], n["eligible"]),
            "precision": ratio(n["det_near_matched"], n["det_near"]),
            "recall_all": ratio(n["gt_matched"], n["gt"]),
            "position_rmse_m": float(np.sqrt(ratio(s["pos_se"], n["pos_n"]))),
            "velocity_rmse_m_s": float(np.sqrt(ratio(s["vel_se"], n["vel_n"]))),
            "id_switches_per_100_track_s": ratio(100.0 * n["id_switches"], s["track_s"]),
            "mota": 1.0 - ratio(n["fn"] + n["fp"] + n["id_switches"], n["eligible"]),
            "track_seconds": float(s["track_s"]),
            "counts": dict(n),
        }

    @staticmethod
    def combine(parts: list[PerceptionMetrics]) -> PerceptionMetrics:
        out = PerceptionMetrics(parts[0].config if parts else MetricsConfig())
        for p in parts:
            for k, v in p.counts.items():
                out.counts[k] += v
            for k, v in p.sums.items():
                out.sums[k] += v
        return out
