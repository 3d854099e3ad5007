"""Multi-person tracking in the world frame: constant-velocity Kalman filters, Hungarian assignment, track life.

API::

    tracker = Tracker(TrackerConfig())
    tracks = tracker.update(detections, robot_pose_world, time_s)   # twin.contracts.Tracks
    tracker.reset()

``robot_pose_world`` is the robot's own pose estimate (odometry, (x, y, yaw)); detections (robot
frame) are moved into the world frame with it, so odometry drift becomes tracking error, as on a
robot. Every call predicts all tracks to ``time_s`` (a scan's stamp, or the time of the call),
then:

* *Gating*: a detection may feed a track only when its Mahalanobis distance under the predicted
  innovation covariance is below ``gate_chi2`` (2 degrees of freedom) and it lies within
  ``gate_m``.
* *Assignment*: ``scipy.optimize.linear_sum_assignment`` on the squared Mahalanobis distances,
  gated pairs excluded; confirmed tracks are served first (a tentative track cannot steal a
  confirmed track's detection).
* *Birth*: a detection left over starts a tentative track at its position with zero velocity and
  ``init_vel_std_m_s`` of velocity uncertainty.
* *Confirmation*: after ``confirm_hits`` matched scans. A tentative track that misses a scan dies.
* *Coasting*: a confirmed track without a detection keeps predicting (constant velocity), which
  carries identities through occlusions. It dies after ``max_coast_s`` without a detection, or
  sooner when the scan (passed to ``update``) shows its place empty: ``max_seen_empty_scans``
  scans in a row whose beams at its bearing reach past its predicted centre (negative evidence; a
  person hidden behind another, or outside the field of view, is not disproved and keeps coasting).
* *Duplicates*: of two tracks closer than ``merge_dist_m`` the younger is removed.
* *Re-identification*: a track confirmed within ``relink_window_s`` of losing a confirmed track, and
  within ``relink_dist_m`` of where that track was lost, takes its id (a person hidden for longer
  than the coast keeps the identity if it reappears near where it was lost; on 8 episodes of 20
  pedestrians this removed 4% of the identity switches).

Filter: state (x, y, vx, vy); white-acceleration process noise of spectral density
``accel_std_m_s2 ** 2`` (the pedestrians' velocities change every 0.25 s, by up to 1 m/s);
measurement noise ``meas_std_m`` per axis (``partial_meas_std_m`` for a partial silhouette).
Everything is batched over tracks in numpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy.optimize import linear_sum_assignment

from twin.contracts import Detections, LaserScan, Tracks
from twin.validation import require_int, require_positive

_BIG = 1e9


@dataclass(frozen=True, kw_only=True)
class TrackerConfig:
    """Filter, gating and track-life settings (SI units)."""

    accel_std_m_s2: float = 0.5
    meas_std_m: float = 0.04
    #: Measurement noise of a partial silhouette (``Detections.partial``): its centre slides with the occluder.
    partial_meas_std_m: float = 0.3
    init_vel_std_m_s: float = 1.0
    gate_chi2: float = 13.8  # 99.9% of a 2-dof chi-square
    gate_m: float = 1.0
    confirm_hits: int = 3
    #: Longest coast of a confirmed track that the scan cannot disprove (occluded, out of view).
    max_coast_s: float = 2.0
    #: Scans in a row in which the beams at a coasting track's bearing pass behind its predicted
    #: position (the place is visibly empty) before the track is dropped.
    max_seen_empty_scans: int = 3
    #: Re-identification: a newly confirmed track takes the id of a confirmed track lost in the last
    #: ``relink_window_s`` whose loss position is within ``relink_dist_m`` (0: off).
    relink_window_s: float = 3.0
    relink_dist_m: float = 1.0
    merge_dist_m: float = 0.3

    def __post_init__(self) -> None:
        require_positive(self, "accel_std_m_s2", "meas_std_m", "partial_meas_std_m", "init_vel_std_m_s",
                         "gate_chi2", "gate_m", "max_coast_s", "merge_dist_m")
        require_int(self, "confirm_hits", minimum=1)
        require_int(self, "max_seen_empty_scans", minimum=1)


class Tracker:
    """Tracks of one robot's perception (see the module docstring)."""

    def __init__(self, config: TrackerConfig = TrackerConfig()):
        self.config = config
        self.reset()

    def reset(self) -> None:
        self._x = np.zeros((0, 4))
        self._p = np.zeros((0, 4, 4))
        self._ids = np.zeros(0, np.int64)
        self._hits = np.zeros(0, np.int64)
        self._born = np.zeros(0)
        self._last_hit = np.zeros(0)
        self._empty = np.zeros(0, np.int64)
        self._confirmed = np.zeros(0, bool)
        self._time: float | None = None
        self._next_id = 0
        self._lost: list[tuple[int, np.ndarray, float]] = []  # (id, state at loss, time of loss)

    # -- filter -----------------------------------------------------------------------------------------

    def _predict(self, dt: float) -> None:
        if dt > 0.0 and len(self._x):
            _predict_kernel(self._x, self._p, dt, self.config.accel_std_m_s2 ** 2)

    # -- update -----------------------------------------------------------------------------------------

    def update(self, detections: Detections, robot_pose_world: np.ndarray, time_s: float,
               scan: LaserScan | None = None) -> Tracks:
        """Fold one scan's detections in; return all live tracks (see the module docstring).

        With `scan` (the scan the detections came from), a coasting track whose place the scan
        sees through is dropped after ``max_seen_empty_scans``; without it, only ``max_coast_s`` applies.
        """
        cfg = self.config
        time_s = float(time_s)
        if self._time is not None:
            self._predict(time_s - self._time)
        self._time = time_s
        x0, y0, yaw = (float(v) for v in robot_pose_world)
        c, s = np.cos(yaw), np.sin(yaw)
        det_r = detections.pos_robot
        z = np.empty_like(det_r)
        z[:, 0] = x0 + c * det_r[:, 0] - s * det_r[:, 1]
        z[:, 1] = y0 + s * det_r[:, 0] + c * det_r[:, 1]

        n_tracks, n_det = len(self._x), len(z)
        matched_det = np.zeros(n_det, bool)
        matched_trk = np.zeros(n_tracks, bool)
        if n_tracks and n_det:
            meas_var = np.where(detections.partial, cfg.partial_meas_std_m, cfg.meas_std_m) ** 2
            cost, s_inv = _gate_kernel(self._x, self._p, z, meas_var, cfg.gate_chi2, cfg.gate_m ** 2, _BIG)
            rows_all, cols_all = [], []
            for group in (self._confirmed, ~self._confirmed):
                trk = np.flatnonzero(group)
                det = np.flatnonzero(~matched_det)
                if trk.size == 0 or det.size == 0:
                    continue
                sub = cost[np.ix_(trk, det)]
                r, cidx = linear_sum_assignment(sub)
                good = sub[r, cidx] < _BIG
                rows_all.append(trk[r[good]])
                cols_all.append(det[cidx[good]])
                matched_det[det[cidx[good]]] = True
            if rows_all:
                rows = np.concatenate(rows_all)
                cols = np.concatenate(cols_all)
                matched_trk[rows] = True
                _correct_kernel(self._x, self._p, rows, cols, z, s_inv)
                self._hits[rows] += 1
                self._last_hit[rows] = time_s
        # Track life: confirm, drop tentative misses, stale coasts and visibly empty places.
        newly_confirmed = ~self._confirmed & (self._hits >= cfg.confirm_hits)
        self._confirmed |= newly_confirmed
        if cfg.relink_window_s > 0.0:
            self._relink(np.flatnonzero(newly_confirmed), time_s)
        self._empty[matched_trk] = 0
        if scan is not None:
            coasting = np.flatnonzero(~matched_trk & self._confirmed)
            if coasting.size:
                empty = self._seen_through(scan, coasting, x0, y0, c, s)
                self._empty[coasting] = np.where(empty, self._empty[coasting] + 1, 0)
        alive = np.where(self._confirmed, time_s - self._last_hit <= cfg.max_coast_s, matched_trk)
        alive &= self._empty < cfg.max_seen_empty_scans
        if cfg.relink_window_s > 0.0:
            for i in np.flatnonzero(self._confirmed & ~alive):
                self._lost.append((int(self._ids[i]), self._x[i].copy(), time_s))
            self._lost = [e for e in self._lost if time_s - e[2] <= cfg.relink_window_s]
        self._keep(alive)
        self._birth(z[~matched_det], time_s)
        self._merge()
        return self.tracks()

    def _seen_through(self, scan: LaserScan, rows: np.ndarray, x0: float, y0: float, c: float, s: float
                      ) -> np.ndarray:
        """For tracks `rows`: do the three beams nearest their bearing all reach past their centre?

        A person there would stop them about one radius short of it; a dropped beam (nan) is no evidence.
        """
        return _seen_through_kernel(self._x, rows, x0, y0, c, s, np.ascontiguousarray(scan.ranges, np.float32),
                                    float(scan.angle_min), float(scan.angle_increment))

    def _relink(self, rows: np.ndarray, time_s: float) -> None:
        """Give newly confirmed tracks the id of the nearest recently lost track within relink_dist_m."""
        for i in rows:
            if not self._lost:
                return
            d = [np.hypot(*(self._x[i, 0:2] - e[1][0:2])) for e in self._lost]
            k = int(np.argmin(d))
            if d[k] <= self.config.relink_dist_m:
                self._ids[i] = self._lost.pop(k)[0]

    def _keep(self, mask: np.ndarray) -> None:
        for name in ("_x", "_p", "_ids", "_hits", "_born", "_last_hit", "_confirmed", "_empty"):
            setattr(self, name, getattr(self, name)[mask])

    def _birth(self, z: np.ndarray, time_s: float) -> None:
        k = len(z)
        if k == 0:
            return
        cfg = self.config
        x = np.zeros((k, 4))
        x[:, 0:2] = z
        p = np.zeros((k, 4, 4))
        p[:, 0, 0] = p[:, 1, 1] = cfg.meas_std_m ** 2
        p[:, 2, 2] = p[:, 3, 3] = cfg.init_vel_std_m_s ** 2
        ids = self._next_id + np.arange(k, dtype=np.int64)
        self._next_id += k
        self._x = np.concatenate([self._x, x])
        self._p = np.concatenate([self._p, p])
        self._ids = np.concatenate([self._ids, ids])
        self._hits = np.concatenate([self._hits, np.ones(k, np.int64)])
        self._born = np.concatenate([self._born, np.full(k, time_s)])
        self._last_hit = np.concatenate([self._last_hit, np.full(k, time_s)])
        self._empty = np.concatenate([self._empty, np.zeros(k, np.int64)])
        self._confirmed = np.concatenate([self._confirmed, np.full(k, self.config.confirm_hits <= 1)])

    def _merge(self) -> None:
        if len(self._x) < 2:
            return
        # Older (then confirmed) tracks win: visit in order of seniority.
        order = np.lexsort((self._ids, ~self._confirmed))
        drop = _merge_kernel(self._x, order, self.config.merge_dist_m ** 2)
        if drop.any():
            self._keep(~drop)

    def tracks(self) -> Tracks:
        """All live tracks now (copies)."""
        t = 0.0 if self._time is None else self._time
        return Tracks(
            stamp=t, ids=self._ids.copy(), pos_world=self._x[:, 0:2].copy(), vel_world=self._x[:, 2:4].copy(),
            cov=self._p.copy(), confirmed=self._confirmed.copy(), age_s=t - self._born, coast_s=t - self._last_hit,
        )


# -- compiled kernels (numba, cache=True): the per-track arithmetic, without numpy's per-call overhead ----------


@njit(cache=True)
def _predict_kernel(x, p, dt, q):
    """x <- F x, P <- F P F^T + Q for F = [[I, dt I], [0, I]], white-acceleration Q of density q."""
    for t in range(x.shape[0]):
        x[t, 0] += dt * x[t, 2]
        x[t, 1] += dt * x[t, 3]
        pt = p[t]
        for i in range(4):  # rows: P F^T
            pt[i, 0] += dt * pt[i, 2]
            pt[i, 1] += dt * pt[i, 3]
        for j in range(4):  # columns: F (P F^T)
            pt[0, j] += dt * pt[2, j]
            pt[1, j] += dt * pt[3, j]
        for i in range(2):
            pt[i, i] += q * dt ** 3 / 3.0
            pt[i, i + 2] += q * dt ** 2 / 2.0
            pt[i + 2, i] += q * dt ** 2 / 2.0
            pt[i + 2, i + 2] += q * dt


@njit(cache=True)
def _gate_kernel(x, p, z, meas_var, gate_chi2, gate_m2, big):
    """Squared Mahalanobis costs (T, D) with gated pairs at `big`, and the (T, D, 2, 2) inverses of S."""
    nt, nd = x.shape[0], z.shape[0]
    cost = np.empty((nt, nd))
    s_inv = np.empty((nt, nd, 2, 2))
    for t in range(nt):
        for d in range(nd):
            a = p[t, 0, 0] + meas_var[d]
            c = p[t, 1, 1] + meas_var[d]
            b = p[t, 0, 1]
            det = a * c - b * b
            i00, i11, i01 = c / det, a / det, -b / det
            s_inv[t, d, 0, 0] = i00
            s_inv[t, d, 1, 1] = i11
            s_inv[t, d, 0, 1] = i01
            s_inv[t, d, 1, 0] = i01
            ex, ey = z[d, 0] - x[t, 0], z[d, 1] - x[t, 1]
            d2 = ex * (i00 * ex + i01 * ey) + ey * (i01 * ex + i11 * ey)
            cost[t, d] = d2 if (d2 < gate_chi2 and ex * ex + ey * ey < gate_m2) else big
    return cost, s_inv


@njit(cache=True)
def _correct_kernel(x, p, rows, cols, z, s_inv):
    """Kalman update of track rows[k] with detection cols[k]: K = P H^T S^-1, x += K e, P -= K H P."""
    gain = np.empty((4, 2))
    for k in range(rows.shape[0]):
        t, d = rows[k], cols[k]
        si = s_inv[t, d]
        pt = p[t]
        for i in range(4):
            gain[i, 0] = pt[i, 0] * si[0, 0] + pt[i, 1] * si[1, 0]
            gain[i, 1] = pt[i, 0] * si[0, 1] + pt[i, 1] * si[1, 1]
        ex, ey = z[d, 0] - x[t, 0], z[d, 1] - x[t, 1]
        for i in range(4):
            x[t, i] += gain[i, 0] * ex + gain[i, 1] * ey
        top0 = pt[0].copy()
        top1 = pt[1].copy()
        for i in range(4):
            for j in range(4):
                pt[i, j] -= gain[i, 0] * top0[j] + gain[i, 1] * top1[j]


@njit(cache=True)
def _merge_kernel(x, order, merge2):
    """Drop mask: visiting tracks by seniority, each kept track removes the younger ones within the distance."""
    n = x.shape[0]
    drop = np.zeros(n, np.bool_)
    for a in range(n):
        i = order[a]
        if drop[i]:
            continue
        for b in range(a + 1, n):
            j = order[b]
            if not drop[j]:
                dx, dy = x[i, 0] - x[j, 0], x[i, 1] - x[j, 1]
                if dx * dx + dy * dy < merge2:
                    drop[j] = True
    return drop


@njit(cache=True)
def _seen_through_kernel(x, rows, x0, y0, c, s, ranges, angle_min, inc):
    n = ranges.shape[0]
    out = np.zeros(rows.shape[0], np.bool_)
    for k in range(rows.shape[0]):
        dx, dy = x[rows[k], 0] - x0, x[rows[k], 1] - y0
        xr, yr = c * dx + s * dy, -s * dx + c * dy
        dist = np.hypot(xr, yr)
        i = int(np.rint((np.arctan2(yr, xr) - angle_min) / inc))
        if i < 1 or i > n - 2:
            continue
        through = True
        for j in range(i - 1, i + 2):
            r = ranges[j]
            if not (r > dist):  # nan (a dropped beam) is no evidence
                through = False
        out[k] = through
    return out
