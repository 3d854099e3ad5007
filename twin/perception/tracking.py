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

Filter: state (x, y, vx, vy); white-acceleration process noise of spectral density
``accel_std_m_s2 ** 2`` (the pedestrians' velocities change every 0.25 s, by up to 1 m/s);
measurement noise ``meas_std_m`` per axis (``partial_meas_std_m`` for a partial silhouette).
Everything is batched over tracks in numpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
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

    # -- filter -----------------------------------------------------------------------------------------

    def _predict(self, dt: float) -> None:
        if dt <= 0.0 or len(self._x) == 0:
            return
        x, p = self._x, self._p
        x[:, 0:2] += dt * x[:, 2:4]
        # P <- F P F^T + Q, F = [[I, dt I], [0, I]], written out (faster than batched matmuls).
        pxx, pxv, pvv = p[:, 0:2, 0:2], p[:, 0:2, 2:4], p[:, 2:4, 2:4]
        pxv_t = np.swapaxes(pxv, 1, 2)
        q = self.config.accel_std_m_s2 ** 2
        new_xx = pxx + dt * (pxv + pxv_t) + dt * dt * pvv
        new_xv = pxv + dt * pvv
        p[:, 0:2, 0:2] = new_xx
        p[:, 0:2, 2:4] = new_xv
        p[:, 2:4, 0:2] = np.swapaxes(new_xv, 1, 2)
        idx = np.arange(2)
        p[:, idx, idx] += q * dt ** 3 / 3.0
        p[:, idx, idx + 2] += q * dt ** 2 / 2.0
        p[:, idx + 2, idx] += q * dt ** 2 / 2.0
        p[:, idx + 2, idx + 2] += q * dt

    def _innovation_inverse(self, meas_var: np.ndarray) -> np.ndarray:
        """(T, D, 2, 2) inverse of S = P_xx + R_d for every track t and detection d (R_d = var_d I)."""
        pxx = self._p[:, None, 0:2, 0:2]
        a = pxx[..., 0, 0] + meas_var[None, :]
        d = pxx[..., 1, 1] + meas_var[None, :]
        b = pxx[..., 0, 1]
        det = a * d - b * b
        inv = np.empty(a.shape + (2, 2))
        inv[..., 0, 0] = d / det
        inv[..., 1, 1] = a / det
        inv[..., 0, 1] = inv[..., 1, 0] = -b / det
        return inv

    def _correct(self, rows: np.ndarray, z: np.ndarray, s_inv: np.ndarray) -> None:
        """Kalman update of tracks `rows` with measurements `z` (m, 2), `s_inv` (m, 2, 2)."""
        p = self._p[rows]
        k = p[:, :, 0:2] @ s_inv  # (m, 4, 2)
        innov = z - self._x[rows, 0:2]
        self._x[rows] += np.einsum("mij,mj->mi", k, innov)
        self._p[rows] = p - k @ p[:, 0:2, :]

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
            s_inv = self._innovation_inverse(meas_var)
            diff = z[None, :, :] - self._x[:, None, 0:2]  # (T, D, 2)
            d2 = np.einsum("tdi,tdij,tdj->td", diff, s_inv, diff)
            ok = (d2 < cfg.gate_chi2) & (np.einsum("tdi,tdi->td", diff, diff) < cfg.gate_m ** 2)
            cost = np.where(ok, d2, _BIG)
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
                self._correct(rows, z[cols], s_inv[rows, cols])
                self._hits[rows] += 1
                self._last_hit[rows] = time_s
        # Track life: confirm, drop tentative misses, stale coasts and visibly empty places.
        self._confirmed |= self._hits >= cfg.confirm_hits
        self._empty[matched_trk] = 0
        if scan is not None:
            coasting = np.flatnonzero(~matched_trk & self._confirmed)
            if coasting.size:
                empty = self._seen_through(scan, coasting, x0, y0, c, s)
                self._empty[coasting] = np.where(empty, self._empty[coasting] + 1, 0)
        alive = np.where(self._confirmed, time_s - self._last_hit <= cfg.max_coast_s, matched_trk)
        alive &= self._empty < cfg.max_seen_empty_scans
        self._keep(alive)
        self._birth(z[~matched_det], time_s)
        self._merge()
        return self.tracks()

    def _seen_through(self, scan: LaserScan, rows: np.ndarray, x0: float, y0: float, c: float, s: float
                      ) -> np.ndarray:
        """For tracks `rows`: do the three beams nearest their bearing all reach past their centre?

        A person there would stop them about one radius short of it; a dropped beam (nan) is no evidence.
        """
        dx, dy = self._x[rows, 0] - x0, self._x[rows, 1] - y0
        xr, yr = c * dx + s * dy, -s * dx + c * dy
        dist = np.hypot(xr, yr)
        n = len(scan.ranges)
        i = np.rint((np.arctan2(yr, xr) - scan.angle_min) / scan.angle_increment).astype(np.int64)
        in_view = (i >= 1) & (i <= n - 2)
        r = scan.ranges[np.clip(i, 1, n - 2)[:, None] + np.arange(-1, 2)].astype(np.float64)
        r[np.isnan(r)] = -np.inf
        return in_view & (r > dist[:, None]).all(axis=1)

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
        n = len(self._x)
        if n < 2:
            return
        d = self._x[:, None, 0:2] - self._x[None, :, 0:2]
        close = np.einsum("abi,abi->ab", d, d) < self.config.merge_dist_m ** 2
        np.fill_diagonal(close, False)
        if not close.any():
            return
        drop = np.zeros(n, bool)
        # Older (then confirmed) tracks win: visit in order of seniority.
        order = np.lexsort((self._ids, ~self._confirmed))
        for i in order:
            if drop[i]:
                continue
            drop |= close[i] & (np.arange(n) != i) & ~drop
            drop[i] = False
        self._keep(~drop)

    def tracks(self) -> Tracks:
        """All live tracks now (copies)."""
        t = 0.0 if self._time is None else self._time
        return Tracks(
            stamp=t, ids=self._ids.copy(), pos_world=self._x[:, 0:2].copy(), vel_world=self._x[:, 2:4].copy(),
            cov=self._p.copy(), confirmed=self._confirmed.copy(), age_s=t - self._born, coast_s=t - self._last_hit,
        )
