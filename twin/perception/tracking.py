"""Multi-person tracking in the world frame: constant-velocity Kalman filters, Hungarian assignment, track life.

API::

    tracker = Tracker(TrackerConfig())
    tracks = tracker.update(detections, robot_pose_world, time_s, scan)   # twin.contracts.Tracks
    tracker.reset()

``robot_pose_world`` is the robot's own pose estimate (odometry, (x, y, yaw)); detections (robot
frame) are moved into the world frame with it, so odometry drift becomes tracking error, as on a
robot. Every call predicts all tracks to ``time_s`` (a scan's stamp, or the time of the call),
then:

* *Gating*: a detection may feed a track only when its Mahalanobis distance under the predicted
  innovation covariance is below ``gate_chi2`` (2 degrees of freedom) and it lies within
  ``gate_m`` (0.4 m: people in a dense crowd walk 0.6-0.8 m apart, and a wider gate lets a track
  whose person is hidden jump to the neighbour; on 8 development episodes of 20 pedestrians
  going from 1 m to 0.5 m halved the identity switches and cut the velocity error by a third).
* *Assignment*: ``scipy.optimize.linear_sum_assignment`` on the negative log-likelihoods
  (squared Mahalanobis distance plus ``log det S``, so a coasting track with a wide covariance
  does not win a detection just because its gate is wide); gated pairs excluded; confirmed
  tracks are served first (a tentative track cannot steal a confirmed track's detection).
* *Birth*: a detection left over starts a tentative track at its position with zero velocity and
  ``init_vel_std_m_s`` of velocity uncertainty.
* *Confirmation*: after ``confirm_hits`` matched scans. A tentative track that misses a scan dies.
* *Coasting*: a confirmed track without a detection keeps predicting (constant velocity), which
  carries identities through occlusions. It dies after ``max_coast_s`` without a detection, or
  sooner when the scan (passed to ``update``) shows its place empty: ``max_seen_empty_scans``
  scans in a row whose beams at its bearing reach past its predicted centre (negative evidence; a
  person hidden behind another, or outside the field of view, is not disproved and keeps coasting).
* *Reporting*: ``update`` returns the tentative tracks and the confirmed tracks that had a
  detection within the last ``report_coast_s`` (0.5 s), or within ``report_occluded_s`` (1 s)
  while the beams at their bearing stop well in front of them (hidden behind someone). A confirmed
  track coasting for longer stays inside the tracker, so a detection in its gate (or
  re-identification) gives the person its id back, but it is not reported: after half a second
  unseen in a crowd its constant-velocity guess is more often wrong than right (its velocity error
  is 0.3 m/s at 20 pedestrians), so the NavState leaves that person out, as it leaves out a person
  never seen. (Reporting occluded tracks for 1 s rather than 0.5 s costs 0.02 m/s of velocity
  RMSE at 20 pedestrians and gave the closed loop 2.5 points of success, within noise; 2 s gave
  5 points but 0.16 m/s.)
* *Duplicates*: of two tracks closer than ``merge_dist_m`` the younger is removed, except that a
  coasting confirmed track and a matched confirmed track never merge (a hidden person's guess has
  drifted onto a neighbour who is seen: two people).
* *Re-identification*: a track confirmed within ``relink_window_s`` of losing a confirmed track
  takes its id when it lies within ``relink_dist_m`` of where that track was lost, or within
  ``relink_max_m`` and the ``relink_chi2`` gate of where that track's last state predicts it now
  (constant velocity, its covariance grown by the process noise).
* *Delayed, joint re-identification* (``reid_delay_s`` > 0, replaces the greedy one above): the
  candidates are the lost tracks and the confirmed tracks coasting for ``reid_coast_s`` or more
  (alive but unseen: the previous rule never looked at them, and 36% of the switches at 20
  pedestrians were a person coming back 0.4-1.4 m from its own still-coasting track). A new track
  born within ``reid_near_m`` of a candidate's guess is confirmed only once it is ``reid_delay_s``
  old, so that its velocity is known (it survives one missed scan meanwhile); the tracks
  confirmed in one update and all candidates are then assigned with ``linear_sum_assignment`` on
  the 4-D position-and-velocity negative log-likelihood, each candidate predicted at constant
  velocity with white acceleration ``reid_accel_std_m_s2`` since it was last seen. In the
  crossing, neighbours mostly walk in different directions, so velocity separates people whose
  positions the occlusion has mixed up.

Filter: state (x, y, vx, vy); white-acceleration process noise of spectral density
``accel_std_m_s2 ** 2`` (the pedestrians' velocities change every 0.25 s, by up to 1 m/s);
measurement noise ``meas_std_m`` per axis (``partial_meas_std_m`` for a partial silhouette; their
centres are off by 0.02-0.05 m RMS, so 0.1 m, not the 0.3 m used before, which let a partial
detection feed any track within a metre). The per-track arithmetic (world transform, gating,
correction, track life, negative evidence, merging) is compiled with numba, and when no gated pair
conflicts, the usual case with a 0.4 m gate, the assignment needs no Hungarian call: 0.04 ms per
scan at 20 pedestrians, half the time of the previous tracker.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from twin.contracts import Detections, LaserScan, Tracks
from twin.validation import require_int, require_non_negative, require_positive

_BIG = 1e9
_NO_RANGES = np.zeros(0, np.float32)


@dataclass(frozen=True, kw_only=True)
class TrackerConfig:
    """Filter, gating and track-life settings (SI units)."""

    accel_std_m_s2: float = 0.5
    meas_std_m: float = 0.04
    #: Measurement noise of a partial silhouette (``Detections.partial``): its centre slides with the occluder.
    partial_meas_std_m: float = 0.1
    init_vel_std_m_s: float = 1.0
    gate_chi2: float = 13.8  # 99.9% of a 2-dof chi-square
    gate_m: float = 0.4
    confirm_hits: int = 3
    #: Longest coast of a confirmed track that the scan cannot disprove (occluded, out of view).
    max_coast_s: float = 2.0
    #: Scans in a row in which the beams at a coasting track's bearing pass behind its predicted
    #: position (the place is visibly empty) before the track is dropped.
    max_seen_empty_scans: int = 3
    #: A confirmed track is reported while its last detection is at most this old (it lives on,
    #: unreported, until ``max_coast_s`` or negative evidence ends it).
    report_coast_s: float = 0.5
    #: ... and while the scan shows something well in front of it (``occluded_margin_m`` short of its
    #: predicted centre, on the three beams at its bearing), for up to this long: a person hidden
    #: behind another is most likely still there.
    report_occluded_s: float = 1.0
    occluded_margin_m: float = 0.5
    #: Re-identification: a newly confirmed track takes the id of a confirmed track lost in the last
    #: ``relink_window_s`` whose loss position is within ``relink_dist_m``, or whose predicted
    #: position is within ``relink_max_m`` and the ``relink_chi2`` gate (0 s: off).
    relink_window_s: float = 3.0
    relink_dist_m: float = 1.0
    relink_max_m: float = 1.5
    relink_chi2: float = 13.8
    merge_dist_m: float = 0.3
    #: Delayed, joint re-identification (0 s: off). A confirmed track coasting at least
    #: ``reid_coast_s`` and a recently lost one are *candidates*. A tentative track born within
    #: ``reid_near_m`` of a candidate's predicted position is confirmed only once it is
    #: ``reid_delay_s`` old (its velocity is known by then); the tracks confirmed in one update and
    #: the candidates are then assigned jointly (``linear_sum_assignment``) on the 4-D
    #: position-and-velocity Mahalanobis distance plus log det, each candidate's state predicted at
    #: constant velocity with white acceleration ``reid_accel_std_m_s2``; a pair within
    #: ``reid_chi2`` and ``reid_max_m`` gives the new track the candidate's id (a live candidate
    #: is then removed: it was this person's guess).
    reid_delay_s: float = 0.25
    reid_coast_s: float = 0.25
    reid_near_m: float = 2.0
    reid_accel_std_m_s2: float = 0.3
    reid_chi2: float = 18.5  # 99.9% of a 4-dof chi-square
    reid_max_m: float = 2.0

    def __post_init__(self) -> None:
        require_positive(self, "accel_std_m_s2", "meas_std_m", "partial_meas_std_m", "init_vel_std_m_s",
                         "gate_chi2", "gate_m", "max_coast_s", "merge_dist_m", "relink_chi2", "reid_chi2",
                         "reid_accel_std_m_s2")
        require_non_negative(self, "report_coast_s", "report_occluded_s", "occluded_margin_m", "relink_window_s",
                             "relink_dist_m", "relink_max_m", "reid_delay_s", "reid_coast_s", "reid_near_m",
                             "reid_max_m")
        require_int(self, "confirm_hits", minimum=1)
        require_int(self, "max_seen_empty_scans", minimum=1)


class Tracker:
    """Tracks of one robot's perception (see the module docstring)."""

    _FIELDS = ("_x", "_p", "_ids", "_hits", "_born", "_last_hit", "_empty", "_confirmed", "_pair", "_occluded")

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
        self._pair = np.zeros(0, np.int64)  # detection matched in this update (where matched)
        self._occluded = np.zeros(0, bool)  # coasting, and the beams at its bearing stop well short of it
        self._time: float | None = None
        self._next_id = 0
        self._lost: list[tuple[int, np.ndarray, np.ndarray, float]] = []  # (id, state, covariance, time of loss)

    # -- update -----------------------------------------------------------------------------------------

    def update(self, detections: Detections, robot_pose_world: np.ndarray, time_s: float,
               scan: LaserScan | None = None) -> Tracks:
        """Fold one scan's detections in; return the reported tracks (see the module docstring).

        With `scan` (the scan the detections came from), a coasting track whose place the scan
        sees through is dropped after ``max_seen_empty_scans``; without it, only ``max_coast_s`` applies.
        """
        cfg = self.config
        time_s = float(time_s)
        n_tracks = len(self._x)
        if self._time is not None and time_s > self._time and n_tracks:
            _predict_kernel(self._x, self._p, time_s - self._time, cfg.accel_std_m_s2 ** 2)
        self._time = time_s
        x0, y0, yaw = (float(v) for v in robot_pose_world)
        c, s = math.cos(yaw), math.sin(yaw)
        n_det = len(detections.pos_robot)
        z, cost, s_inv = _gate_kernel(self._x, self._p, np.asarray(detections.pos_robot, np.float64),
                                      np.asarray(detections.partial, np.bool_), x0, y0, c, s, cfg.meas_std_m ** 2,
                                      cfg.partial_meas_std_m ** 2, cfg.gate_chi2, cfg.gate_m ** 2, _BIG)
        matched_trk = np.zeros(n_tracks, np.bool_)
        matched_det = np.zeros(n_det, np.bool_)
        if n_tracks and n_det:
            # Confirmed tracks first, then tentative ones on the detections left; a group whose gated pairs
            # do not conflict (the usual case with a 0.4 m gate) needs no Hungarian call.
            for group in (self._confirmed, ~self._confirmed):
                if _unique_pairs_kernel(cost, group, matched_trk, matched_det, self._pair, _BIG):
                    trk = np.flatnonzero(group)
                    det = np.flatnonzero(~matched_det)
                    if trk.size and det.size:
                        sub = cost[trk][:, det]
                        r, cidx = _assign(sub)
                        good = sub[r, cidx] < _BIG
                        matched_trk[trk[r[good]]] = True
                        matched_det[det[cidx[good]]] = True
                        self._pair[trk[r[good]]] = det[cidx[good]]
            if matched_trk.any():
                _correct_kernel(self._x, self._p, self._hits, self._last_hit, matched_trk, self._pair, z, s_inv,
                                time_s)
        # Track life: confirm, drop tentative misses, stale coasts and visibly empty places.
        if scan is not None:
            ranges, amin, inc = np.ascontiguousarray(scan.ranges, np.float32), float(scan.angle_min), \
                float(scan.angle_increment)
        else:
            ranges, amin, inc = _NO_RANGES, 0.0, 1.0
        hold = self._hold(time_s) if cfg.reid_delay_s > 0.0 else np.zeros(n_tracks, np.bool_)
        alive, newly_confirmed = _life_kernel(self._x, self._confirmed, self._hits, self._last_hit, self._empty,
                                              matched_trk, time_s, cfg.confirm_hits, cfg.max_coast_s,
                                              cfg.max_seen_empty_scans, x0, y0, c, s, ranges, amin, inc,
                                              self._occluded, cfg.occluded_margin_m, hold)
        if cfg.reid_delay_s > 0.0 or cfg.relink_window_s > 0.0:
            # Confirmed tracks that died this scan are remembered for relink_window_s.
            for i in np.flatnonzero(self._confirmed & ~alive):
                self._lost.append((int(self._ids[i]), self._x[i].copy(), self._p[i].copy(), time_s))
            if self._lost:
                self._lost = [e for e in self._lost if time_s - e[3] <= cfg.relink_window_s]
            if newly_confirmed.any():
                rows = np.flatnonzero(newly_confirmed & alive)
                if cfg.reid_delay_s > 0.0:
                    self._reid(rows, alive, time_s)  # lost and coasting tracks are candidates
                elif self._lost:
                    self._relink(rows, time_s)
        if not alive.all():
            self._keep(alive)
            matched_trk = matched_trk[alive]
        if n_det > matched_det.sum():
            self._birth(z[~matched_det], time_s)
            matched_trk = np.concatenate([matched_trk, np.ones(len(self._x) - len(matched_trk), bool)])
        if len(self._x) > 1:
            self._merge(matched_trk)
        return self.tracks()

    def _relink(self, rows: np.ndarray, time_s: float) -> None:
        """Give newly confirmed tracks the id of the recently lost track that explains them best (nearest)."""
        cfg = self.config
        q = cfg.accel_std_m_s2 ** 2
        for i in rows:
            if not self._lost:
                return
            p = self._x[i, 0:2]
            best, best_d = -1, np.inf
            for k, (_, x, cov, t_loss) in enumerate(self._lost):
                d = np.hypot(p[0] - x[0], p[1] - x[1])
                if d <= cfg.relink_dist_m and d < best_d:
                    best, best_d = k, d
                dt = time_s - t_loss
                e = p - (x[0:2] + dt * x[2:4])
                dq = np.hypot(e[0], e[1])
                if dq <= cfg.relink_max_m and dq < best_d:
                    pp = (cov[0:2, 0:2] + dt * (cov[0:2, 2:4] + cov[2:4, 0:2]) + dt * dt * cov[2:4, 2:4]
                          + np.eye(2) * (q * dt ** 3 / 3.0 + cfg.meas_std_m ** 2))
                    if e @ np.linalg.solve(pp, e) <= cfg.relink_chi2:
                        best, best_d = k, dq
            if best >= 0:
                self._ids[i] = self._lost.pop(best)[0]

    def _candidates(self, time_s: float, exclude: np.ndarray | None = None):
        """Re-identification candidates: (rows of live confirmed tracks coasting >= reid_coast_s, their predicted
        states (K, 4) and covariances (K, 4, 4) grown with reid_accel_std_m_s2, ids; the lost ones follow,
        row -1)."""
        cfg = self.config
        qx = cfg.reid_accel_std_m_s2 ** 2 - cfg.accel_std_m_s2 ** 2  # extra growth of live coasting tracks
        coast = time_s - self._last_hit
        live = self._confirmed & (coast >= cfg.reid_coast_s)
        if exclude is not None:
            live &= ~exclude
        rows = np.flatnonzero(live)
        xs, ps = [], []
        for i in rows:
            ps.append(self._p[i] + _q_matrix(coast[i], qx))
            xs.append(self._x[i])
        ids = [int(self._ids[i]) for i in rows]
        q = cfg.reid_accel_std_m_s2 ** 2
        for tid, x, p, t_loss in self._lost:
            dt = time_s - t_loss
            f = np.eye(4)
            f[0, 2] = f[1, 3] = dt
            xs.append(f @ x)
            ps.append(f @ p @ f.T + _q_matrix(dt, q))
            ids.append(tid)
        rows = np.concatenate([rows, np.full(len(self._lost), -1, np.int64)])
        return rows, np.array(xs).reshape(-1, 4), np.array(ps).reshape(-1, 4, 4), ids

    def _hold(self, time_s: float) -> np.ndarray:
        """Tentative tracks younger than reid_delay_s near a re-identification candidate: not confirmed yet."""
        cfg = self.config
        hold = ~self._confirmed & (time_s - self._born < cfg.reid_delay_s)
        if not hold.any():
            return hold
        # The candidates' predicted positions only (their covariances are not needed to hold a track).
        if self._lost:
            lost = np.array([x for _, x, _, _ in self._lost])
            dt = time_s - np.array([t for _, _, _, t in self._lost])
            lost_pos = lost[:, 0:2] + dt[:, None] * lost[:, 2:4]
        else:
            lost_pos = _NO_POS
        return _hold_kernel(self._x, self._confirmed, self._last_hit, hold, time_s, cfg.reid_coast_s, lost_pos,
                            cfg.reid_near_m ** 2)

    def _reid(self, new_rows: np.ndarray, alive: np.ndarray, time_s: float) -> None:
        """Joint assignment of newly confirmed tracks to re-identification candidates (position and velocity)."""
        cfg = self.config
        if not new_rows.size:
            return
        exclude = np.zeros(len(self._x), bool)
        exclude[new_rows] = True
        exclude |= ~alive
        rows, xs, ps, ids = self._candidates(time_s, exclude)
        if not len(ids):
            return
        cost = np.full((len(new_rows), len(ids)), _BIG)
        for a, i in enumerate(new_rows):
            for b in range(len(ids)):
                e = self._x[i] - xs[b]
                if np.hypot(e[0], e[1]) > cfg.reid_max_m:
                    continue
                sm = self._p[i] + ps[b]
                d2 = float(e @ np.linalg.solve(sm, e))
                if d2 <= cfg.reid_chi2:
                    cost[a, b] = d2 + math.log(np.linalg.det(sm))
        if not (cost < _BIG).any():
            return
        r, cidx = _assign(cost)
        taken_lost = []
        for a, b in zip(r, cidx, strict=True):
            if cost[a, b] >= _BIG:
                continue
            self._ids[new_rows[a]] = ids[b]
            if rows[b] >= 0:
                alive[rows[b]] = False
            else:
                taken_lost.append(b - int((rows >= 0).sum()))
        if taken_lost:
            self._lost = [e for k, e in enumerate(self._lost) if k not in taken_lost]

    def _keep(self, mask: np.ndarray) -> None:
        for name in self._FIELDS:
            setattr(self, name, getattr(self, name)[mask])

    def _birth(self, z: np.ndarray, time_s: float) -> None:
        k = len(z)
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
        self._confirmed = np.concatenate([self._confirmed, np.full(k, cfg.confirm_hits <= 1)])
        self._pair = np.concatenate([self._pair, np.zeros(k, np.int64)])
        self._occluded = np.concatenate([self._occluded, np.zeros(k, bool)])

    def _merge(self, matched: np.ndarray) -> None:
        merge2 = self.config.merge_dist_m ** 2
        if not _any_close_kernel(self._x, merge2):
            return
        # Older (then confirmed) tracks win: visit in order of seniority.
        order = np.lexsort((self._ids, ~self._confirmed))
        drop = _merge_kernel(self._x, order, merge2, matched, self._confirmed)
        if drop.any():
            self._keep(~drop)

    def tracks(self) -> Tracks:
        """The reported tracks now (copies): tentative ones, and confirmed ones seen within ``report_coast_s``
        (``report_occluded_s`` while hidden behind something)."""
        t = 0.0 if self._time is None else self._time
        coast = t - self._last_hit
        cfg = self.config
        shown = ~self._confirmed | (coast <= np.where(self._occluded, cfg.report_occluded_s, cfg.report_coast_s))
        if shown.all():
            return Tracks(stamp=t, ids=self._ids.copy(), pos_world=self._x[:, 0:2].copy(),
                          vel_world=self._x[:, 2:4].copy(), cov=self._p.copy(), confirmed=self._confirmed.copy(),
                          age_s=t - self._born, coast_s=coast)
        return Tracks(stamp=t, ids=self._ids[shown], pos_world=self._x[shown, 0:2], vel_world=self._x[shown, 2:4],
                      cov=self._p[shown], confirmed=self._confirmed[shown], age_s=t - self._born[shown],
                      coast_s=coast[shown])


def _assign(cost: np.ndarray):
    """``scipy.optimize.linear_sum_assignment``, imported on first use: most scans need none, and importing
    scipy.optimize would add 0.3 s to every process that imports ``twin.loop`` (sweep workers, ground-truth runs)."""
    from scipy.optimize import linear_sum_assignment

    return linear_sum_assignment(cost)


def _q_matrix(dt: float, q: float) -> np.ndarray:
    """White-acceleration process noise of density q over dt for the state (x, y, vx, vy)."""
    m = np.zeros((4, 4))
    m[0, 0] = m[1, 1] = q * dt ** 3 / 3.0
    m[0, 2] = m[2, 0] = m[1, 3] = m[3, 1] = q * dt ** 2 / 2.0
    m[2, 2] = m[3, 3] = q * dt
    return m


# -- compiled kernels (numba, cache=True): the per-track arithmetic, without numpy's per-call overhead ----------


_NO_POS = np.zeros((0, 2))


@njit(cache=True)
def _hold_kernel(x, confirmed, last_hit, hold, time_s, coast_s, lost_pos, near2):
    """`hold` kept where a held track lies within sqrt(near2) of a candidate: a live confirmed track coasting
    for at least `coast_s` (its state is already predicted to now) or a lost track's predicted position."""
    out = np.zeros(hold.shape[0], np.bool_)
    for i in range(hold.shape[0]):
        if not hold[i]:
            continue
        for j in range(x.shape[0]):
            if confirmed[j] and time_s - last_hit[j] >= coast_s:
                if (x[j, 0] - x[i, 0]) ** 2 + (x[j, 1] - x[i, 1]) ** 2 <= near2:
                    out[i] = True
                    break
        if not out[i]:
            for k in range(lost_pos.shape[0]):
                if (lost_pos[k, 0] - x[i, 0]) ** 2 + (lost_pos[k, 1] - x[i, 1]) ** 2 <= near2:
                    out[i] = True
                    break
    return out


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
def _gate_kernel(x, p, det_r, partial, x0, y0, c, s, var_full, var_partial, gate_chi2, gate_m2, big):
    """Detections to the world frame (D, 2); costs (T, D): squared Mahalanobis distance + log det S, gated
    pairs at `big`; and the (T, D, 2, 2) S^-1 of the pairs inside the gate."""
    nt, nd = x.shape[0], det_r.shape[0]
    z = np.empty((nd, 2))
    for d in range(nd):
        z[d, 0] = x0 + c * det_r[d, 0] - s * det_r[d, 1]
        z[d, 1] = y0 + s * det_r[d, 0] + c * det_r[d, 1]
    cost = np.empty((nt, nd))
    s_inv = np.empty((nt, nd, 2, 2))
    for t in range(nt):
        for d in range(nd):
            ex, ey = z[d, 0] - x[t, 0], z[d, 1] - x[t, 1]
            if ex * ex + ey * ey >= gate_m2:
                cost[t, d] = big
                continue
            mv = var_partial if partial[d] else var_full
            a = p[t, 0, 0] + mv
            cc = p[t, 1, 1] + mv
            b = p[t, 0, 1]
            det = a * cc - b * b
            i00, i11, i01 = cc / det, a / det, -b / det
            s_inv[t, d, 0, 0] = i00
            s_inv[t, d, 1, 1] = i11
            s_inv[t, d, 0, 1] = i01
            s_inv[t, d, 1, 0] = i01
            d2 = ex * (i00 * ex + i01 * ey) + ey * (i01 * ex + i11 * ey)
            cost[t, d] = d2 + math.log(det) if d2 < gate_chi2 else big
    return z, cost, s_inv


@njit(cache=True)
def _unique_pairs_kernel(cost, group, matched_trk, matched_det, pair, big):
    """When no track of `group` has two free detections in its gate and no free detection lies in two of their
    gates, the assignment is those pairs: record them and return False; otherwise change nothing, return True."""
    nt, nd = cost.shape
    row_n = np.zeros(nt, np.int64)
    col_n = np.zeros(nd, np.int64)
    row_d = np.full(nt, -1, np.int64)
    for t in range(nt):
        if not group[t]:
            continue
        for d in range(nd):
            if not matched_det[d] and cost[t, d] < big:
                row_n[t] += 1
                col_n[d] += 1
                row_d[t] = d
                if row_n[t] > 1 or col_n[d] > 1:
                    return True
    for t in range(nt):
        if row_d[t] >= 0:
            matched_trk[t] = True
            matched_det[row_d[t]] = True
            pair[t] = row_d[t]
    return False


@njit(cache=True)
def _correct_kernel(x, p, hits, last_hit, matched, pair, z, s_inv, time_s):
    """Kalman update of each matched track t with detection pair[t]: K = P H^T S^-1, x += K e, P -= K H P."""
    gain = np.empty((4, 2))
    top0 = np.empty(4)
    top1 = np.empty(4)
    for t in range(x.shape[0]):
        if not matched[t]:
            continue
        d = pair[t]
        si = s_inv[t, d]
        pt = p[t]
        for i in range(4):
            gain[i, 0] = pt[i, 0] * si[0, 0] + pt[i, 1] * si[1, 0]
            gain[i, 1] = pt[i, 0] * si[0, 1] + pt[i, 1] * si[1, 1]
        ex, ey = z[d, 0] - x[t, 0], z[d, 1] - x[t, 1]
        for i in range(4):
            x[t, i] += gain[i, 0] * ex + gain[i, 1] * ey
        for j in range(4):
            top0[j] = pt[0, j]
            top1[j] = pt[1, j]
        for i in range(4):
            for j in range(4):
                pt[i, j] -= gain[i, 0] * top0[j] + gain[i, 1] * top1[j]
        hits[t] += 1
        last_hit[t] = time_s


@njit(cache=True)
def _life_kernel(x, confirmed, hits, last_hit, empty, matched, time_s, confirm_hits, max_coast, max_empty,
                 x0, y0, c, s, ranges, angle_min, inc, occluded, margin, hold):
    """Confirm tracks with enough hits; count, for coasting confirmed tracks, the scans in which the three beams
    nearest their bearing all reach past their centre (a person there would stop them about one radius short
    of it; a dropped beam, nan, is no evidence; no scan: no counting); return (alive, newly confirmed)."""
    nt = x.shape[0]
    n = ranges.shape[0]
    alive = np.zeros(nt, np.bool_)
    newly = np.zeros(nt, np.bool_)
    for k in range(nt):
        if not confirmed[k] and hits[k] >= confirm_hits and not hold[k]:
            confirmed[k] = True
            newly[k] = True
        if matched[k] or not confirmed[k]:
            empty[k] = 0
            occluded[k] = False
        elif n > 0:
            dx, dy = x[k, 0] - x0, x[k, 1] - y0
            xr, yr = c * dx + s * dy, -s * dx + c * dy
            dist = math.hypot(xr, yr)
            i = int(np.rint((math.atan2(yr, xr) - angle_min) / inc))
            through = 1 <= i <= n - 2
            hidden = through
            if through:
                for j in range(i - 1, i + 2):
                    if not (ranges[j] > dist):
                        through = False
                    if not (ranges[j] < dist - margin):
                        hidden = False
            empty[k] = empty[k] + 1 if through else 0
            occluded[k] = hidden
        if confirmed[k]:
            alive[k] = time_s - last_hit[k] <= max_coast and empty[k] < max_empty
        else:
            # A held track (waiting for re-identification) survives one missed scan.
            alive[k] = matched[k] or (hold[k] and hits[k] >= 2 and time_s - last_hit[k] <= 0.03)
    return alive, newly


@njit(cache=True)
def _any_close_kernel(x, merge2):
    """Are any two tracks closer than sqrt(merge2)?"""
    n = x.shape[0]
    for i in range(n):
        for j in range(i + 1, n):
            dx, dy = x[i, 0] - x[j, 0], x[i, 1] - x[j, 1]
            if dx * dx + dy * dy < merge2:
                return True
    return False


@njit(cache=True)
def _merge_kernel(x, order, merge2, matched, confirmed):
    """Drop mask: visiting tracks by seniority, each kept track removes the younger ones within the distance;
    a confirmed track matched now and a confirmed one coasting are never merged (two people, one hidden)."""
    n = x.shape[0]
    drop = np.zeros(n, np.bool_)
    for a in range(n):
        i = order[a]
        if drop[i]:
            continue
        for b in range(a + 1, n):
            j = order[b]
            if drop[j] or (confirmed[i] and confirmed[j] and matched[i] != matched[j]):
                continue
            dx, dy = x[i, 0] - x[j, 0], x[i, 1] - x[j, 1]
            if dx * dx + dy * dy < merge2:
                drop[j] = True
    return drop
