"""LiDAR localisation against the known arena map: odometry corrected by point-to-line scan matching.

The map is the arena's inner wall faces as line segments (``WallMap.from_arena``, built from the
``ArenaConfig`` alone: no ground truth of the pose enters). ``Localizer`` is a small extended Kalman
filter on the pose (x, y, yaw) in the world frame:

* **predict** with the wheel-odometry increment since the last scan (the body-frame displacement
  between two odometry poses, so the odometry's own start frame does not matter), process noise
  growing with the distance travelled and the angle turned (``LocalizerConfig``'s ``*_std_per_*``);
* **correct** with the scan, every ``every_n_scans``-th one: the valid beams (every
  ``beam_stride``-th, de-skewed to the scan's end with the odometry's body velocity) are matched
  to the nearest wall segment at the current estimate; points farther than ``gate_m`` from every
  wall are dropped (people, mixed pixels between a person and the wall behind, the floor) and the
  rest weigh in through a Huber loss (``huber_m``). The update is an iterated EKF (Gauss-Newton on
  the prior + point-to-line cost, ``iterations`` re-associations), so a direction the walls do not
  constrain (one wall in view: the position along it) keeps the prediction instead of drifting.

Degrading gracefully: with fewer than ``min_points`` matched points (an open arena, the walls
occluded by a crowd, out of range) the filter keeps dead reckoning and says so
(``status == "dead_reckoning"``); a correction larger than ``max_correction_m`` / ``max_correction_rad``
is refused as a false match (``"rejected"``); a match whose points constrain the position in one
direction only is applied through the filter and reported ``"partial"``; on skipped scans the status
is ``"predicted"``; without walls ``"no_map"``. ``LocalizationResult`` carries the pose, its
covariance, the status and the matched-point count.

The kernels are compiled with numba (``cache=True``). Cost per update (default: every scan, 541 beams):
38 us CPU median, 117 us p99, on replayed twin scans on the shared 2-core machine this was written on
(``results/validate/localization.md``, which also gives the error and cost of the other settings).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from twin.contracts import LaserScan
from twin.validation import require_int, require_non_negative, require_positive

#: Status values of ``LocalizationResult.status``.
STATUSES = ("ok", "partial", "dead_reckoning", "rejected", "predicted", "no_map")


@dataclass(frozen=True, kw_only=True)
class LocalizerConfig:
    """Scan matching and filter settings. Defaults: the UST-20LX-like LiDAR and the 10-roller rover.

    Gains (documented, not tuned on the evaluation episodes): the per-point standard deviation
    ``point_std_m`` (5 cm) is the sensor's 2 cm range noise inflated for what is correlated from
    beam to beam (scan skew left after de-skewing, quantisation, rover tilt), so hundreds of wall
    points do not make the filter blindly certain; the process noise (2 cm per sqrt(m) travelled,
    0.5 degree per sqrt(m) and 0.02 rad per sqrt(rad) turned in yaw) is a little above the odometry drift
    the sim-to-real study measured (median 0.10 m after a 9-15 m path), so odometry dominates only
    between scans and the walls dominate over seconds.
    """

    #: Correct with every n-th scan (1: every scan, 40 Hz); the others only predict.
    every_n_scans: int = 1
    #: Use every n-th beam of the scan (2: 541 of the UST-20LX's 1081 beams).
    beam_stride: int = 2
    #: Point-to-wall distance beyond which a point is not a wall point (m), at the current estimate.
    gate_m: float = 0.3
    #: Huber threshold of the point-to-line residual (m): larger residuals weigh in linearly.
    huber_m: float = 0.05
    #: Effective standard deviation of one wall point's residual (m).
    point_std_m: float = 0.05
    #: Gauss-Newton iterations (each re-associates points with walls).
    iterations: int = 4
    #: Fewer matched wall points than this: no correction, dead reckoning.
    min_points: int = 30
    #: Matched points that must constrain each of the two position directions (eigenvalue of
    #: sum n n^T) for the status "ok"; below it the update is applied but reported "partial".
    min_points_per_axis: float = 10.0
    #: A correction larger than these (m, rad) is refused as a false match.
    max_correction_m: float = 0.5
    max_correction_rad: float = 0.2
    #: Move each beam's point to the scan's end pose with the odometry's body velocity.
    deskew: bool = True
    #: Process noise of the prediction: translation std per sqrt(metre travelled) (m / sqrt(m)),
    #: yaw std per sqrt(metre travelled) (rad / sqrt(m)) and per sqrt(radian turned) (rad / sqrt(rad)).
    trans_std_per_sqrt_m: float = 0.02
    yaw_std_per_sqrt_m: float = 0.009
    yaw_std_per_sqrt_rad: float = 0.02
    #: Standard deviation of the start pose (the scenario's start, known to the robot), m and rad.
    init_pos_std_m: float = 0.02
    init_yaw_std_rad: float = 0.01

    def __post_init__(self) -> None:
        require_int(self, "every_n_scans", minimum=1)
        require_int(self, "beam_stride", minimum=1)
        require_int(self, "iterations", minimum=1)
        require_int(self, "min_points", minimum=3)
        require_positive(self, "gate_m", "huber_m", "point_std_m", "max_correction_m", "max_correction_rad",
                         "init_pos_std_m", "init_yaw_std_rad")
        require_non_negative(self, "min_points_per_axis", "trans_std_per_sqrt_m", "yaw_std_per_sqrt_m",
                             "yaw_std_per_sqrt_rad")
        if not isinstance(self.deskew, bool):
            raise ValueError(f"LocalizerConfig.deskew must be a bool, got {self.deskew!r}")
        if self.huber_m > self.gate_m:
            raise ValueError(f"LocalizerConfig.huber_m ({self.huber_m}) must not exceed gate_m ({self.gate_m})")


@dataclass(frozen=True)
class WallMap:
    """Wall faces as line segments (S, 4): x0, y0, x1, y1 in the world frame (m)."""

    segments: np.ndarray

    def __post_init__(self) -> None:
        seg = np.asarray(self.segments, dtype=np.float64).reshape(-1, 4)
        if not np.all(np.isfinite(seg)):
            raise ValueError("WallMap.segments must be finite")
        if len(seg) and np.any(np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1]) <= 0):
            raise ValueError("WallMap.segments must have a positive length")
        object.__setattr__(self, "segments", np.ascontiguousarray(seg))

    @classmethod
    def from_arena(cls, arena) -> WallMap:
        """The inner faces of ``ArenaConfig``'s walls (a square of side 2 * half_size_m); empty without walls."""
        if not arena.walls:
            return cls(np.zeros((0, 4)))
        h = float(arena.half_size_m)
        return cls(np.array([[-h, h, h, h], [-h, -h, h, -h], [h, -h, h, h], [-h, -h, -h, h]]))

    def __len__(self) -> int:
        return len(self.segments)


@dataclass(frozen=True)
class LocalizationResult:
    """The localised pose after one scan."""

    pose_world: np.ndarray  # (3,) x, y (m), yaw (rad)
    covariance: np.ndarray  # (3, 3)
    status: str  # one of STATUSES
    matched_points: int


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@njit(cache=True)
def _points_kernel(ranges, cos_t, sin_t, dt_beam, stride, range_min, range_max, vx, vy, wz, deskew):
    """Valid beams (every stride-th) as points (m, 2) in the robot frame at the scan's end."""
    n = ranges.shape[0]
    out = np.empty(((n + stride - 1) // stride, 2))
    m = 0
    for i in range(0, n, stride):
        r = ranges[i]
        if not (r >= range_min and r < range_max):  # also rejects nan
            continue
        qx, qy = r * cos_t[i], r * sin_t[i]
        if deskew:
            # The sensor at beam time dt (< 0) sat at (v dt, wz dt) in the end frame (constant body velocity).
            dt = dt_beam[i]
            a = wz * dt
            ca, sa = math.cos(a), math.sin(a)
            qx, qy = ca * qx - sa * qy + vx * dt, sa * qx + ca * qy + vy * dt
        out[m, 0] = qx
        out[m, 1] = qy
        m += 1
    return out[:m]


@njit(cache=True)
def _inv3(a):
    """Inverse of a symmetric positive definite 3x3 matrix (adjugate / determinant)."""
    out = np.empty((3, 3))
    out[0, 0] = a[1, 1] * a[2, 2] - a[1, 2] * a[2, 1]
    out[0, 1] = a[0, 2] * a[2, 1] - a[0, 1] * a[2, 2]
    out[0, 2] = a[0, 1] * a[1, 2] - a[0, 2] * a[1, 1]
    out[1, 0] = a[1, 2] * a[2, 0] - a[1, 0] * a[2, 2]
    out[1, 1] = a[0, 0] * a[2, 2] - a[0, 2] * a[2, 0]
    out[1, 2] = a[0, 2] * a[1, 0] - a[0, 0] * a[1, 2]
    out[2, 0] = a[1, 0] * a[2, 1] - a[1, 1] * a[2, 0]
    out[2, 1] = a[0, 1] * a[2, 0] - a[0, 0] * a[2, 1]
    out[2, 2] = a[0, 0] * a[1, 1] - a[0, 1] * a[1, 0]
    det = a[0, 0] * out[0, 0] + a[0, 1] * out[1, 0] + a[0, 2] * out[2, 0]
    return out / det


@njit(cache=True)
def _predict_kernel(pose, cov, dbx, dby, dyaw, q_xy_per_m, q_yaw_per_m, q_yaw_per_rad):
    """Compose `pose` with the body-frame increment and propagate `cov` (both in place)."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    wx, wy = c * dbx - s * dby, s * dbx + c * dby
    pose[0] += wx
    pose[1] += wy
    pose[2] = (pose[2] + dyaw + math.pi) % (2.0 * math.pi) - math.pi
    # F = [[1, 0, -wy], [0, 1, wx], [0, 0, 1]]: P <- F P F^T + Q.
    p = cov
    a00 = p[0, 0] - 2 * wy * p[0, 2] + wy * wy * p[2, 2]
    a01 = p[0, 1] + wx * p[0, 2] - wy * p[1, 2] - wy * wx * p[2, 2]
    a02 = p[0, 2] - wy * p[2, 2]
    a11 = p[1, 1] + 2 * wx * p[1, 2] + wx * wx * p[2, 2]
    a12 = p[1, 2] + wx * p[2, 2]
    dist = math.sqrt(dbx * dbx + dby * dby)
    p[0, 0] = a00 + q_xy_per_m * dist + 1e-12
    p[1, 1] = a11 + q_xy_per_m * dist + 1e-12
    p[2, 2] += q_yaw_per_m * dist + q_yaw_per_rad * abs(dyaw) + 1e-12
    p[0, 1] = p[1, 0] = a01
    p[0, 2] = p[2, 0] = a02
    p[1, 2] = p[2, 1] = a12


@njit(cache=True)
def _match_kernel(pts, seg, prior, cov, gate, huber, inv_var, iterations):
    """Iterated EKF update: minimise prior + sum Huber(point-to-line residual) over (x, y, yaw).

    Returns (pose (3,), posterior covariance (3, 3), the smaller eigenvalue of the measurement's
    position information times the point variance (points constraining the weakest direction),
    matched points)."""
    ns = seg.shape[0]
    # Unit normals, offsets, directions and inverse squared lengths of the segments.
    nrm = np.empty((ns, 2))
    off = np.empty(ns)
    sd = np.empty((ns, 3))
    for k in range(ns):
        ex, ey = seg[k, 2] - seg[k, 0], seg[k, 3] - seg[k, 1]
        ln = math.sqrt(ex * ex + ey * ey)
        nrm[k, 0], nrm[k, 1] = -ey / ln, ex / ln
        off[k] = nrm[k, 0] * seg[k, 0] + nrm[k, 1] * seg[k, 1]
        sd[k, 0], sd[k, 1], sd[k, 2] = ex, ey, 1.0 / (ln * ln)
    pinv = _inv3(cov)
    x0, x1, x2 = prior[0], prior[1], prior[2]
    h = np.empty((3, 3))
    m00 = m01 = m11 = 0.0
    matched = 0
    gate2 = gate * gate
    for _ in range(iterations):
        c, s = math.cos(x2), math.sin(x2)
        m00 = m01 = m02 = m11 = m12 = m22 = 0.0
        g0 = g1 = g2 = 0.0
        matched = 0
        for i in range(pts.shape[0]):
            rx = c * pts[i, 0] - s * pts[i, 1]
            ry = s * pts[i, 0] + c * pts[i, 1]
            px, py = rx + x0, ry + x1
            best, kbest = gate2, -1
            for k in range(ns):
                ax, ay = px - seg[k, 0], py - seg[k, 1]
                t = (ax * sd[k, 0] + ay * sd[k, 1]) * sd[k, 2]
                t = min(1.0, max(0.0, t))
                dx, dy = ax - t * sd[k, 0], ay - t * sd[k, 1]
                d2 = dx * dx + dy * dy
                if d2 < best:
                    best, kbest = d2, k
            if kbest < 0:
                continue
            nx, ny = nrm[kbest, 0], nrm[kbest, 1]
            r = nx * px + ny * py - off[kbest]
            ar = abs(r)
            w = inv_var if ar <= huber else inv_var * huber / ar
            j2 = -nx * ry + ny * rx
            m00 += w * nx * nx
            m01 += w * nx * ny
            m02 += w * nx * j2
            m11 += w * ny * ny
            m12 += w * ny * j2
            m22 += w * j2 * j2
            g0 += w * nx * r
            g1 += w * ny * r
            g2 += w * j2 * r
            matched += 1
        e0, e1 = x0 - prior[0], x1 - prior[1]
        e2 = (x2 - prior[2] + math.pi) % (2.0 * math.pi) - math.pi
        h[0, 0], h[0, 1], h[0, 2] = pinv[0, 0] + m00, pinv[0, 1] + m01, pinv[0, 2] + m02
        h[1, 1], h[1, 2], h[2, 2] = pinv[1, 1] + m11, pinv[1, 2] + m12, pinv[2, 2] + m22
        h[1, 0], h[2, 0], h[2, 1] = h[0, 1], h[0, 2], h[1, 2]
        g0 += pinv[0, 0] * e0 + pinv[0, 1] * e1 + pinv[0, 2] * e2
        g1 += pinv[1, 0] * e0 + pinv[1, 1] * e1 + pinv[1, 2] * e2
        g2 += pinv[2, 0] * e0 + pinv[2, 1] * e1 + pinv[2, 2] * e2
        hi = _inv3(h)
        d0 = -(hi[0, 0] * g0 + hi[0, 1] * g1 + hi[0, 2] * g2)
        d1 = -(hi[1, 0] * g0 + hi[1, 1] * g1 + hi[1, 2] * g2)
        d2 = -(hi[2, 0] * g0 + hi[2, 1] * g1 + hi[2, 2] * g2)
        x0 += d0
        x1 += d1
        x2 += d2
        if abs(d0) + abs(d1) < 1e-5 and abs(d2) < 1e-6:
            break
    out = np.empty(3)
    out[0], out[1] = x0, x1
    out[2] = (x2 + math.pi) % (2.0 * math.pi) - math.pi
    # Smaller eigenvalue of [[m00, m01], [m01, m11]] (the last iteration's measurement information).
    tr, det = m00 + m11, m00 * m11 - m01 * m01
    lam = 0.5 * tr - math.sqrt(max(0.25 * tr * tr - det, 0.0))
    cov_out = _inv3(h)
    return out, cov_out, lam, matched


class Localizer:
    """Pose filter: odometry prediction + scan-to-map correction (see the module docstring).

    ``reset(start_pose, odom_pose)`` once per episode, then ``update(scan, odom_pose, odom_vel_robot)``
    per scan; ``pose_now(odom_pose)`` gives the localised pose between scans (the last correction
    carried along the odometry increment since).
    """

    def __init__(self, wall_map: WallMap, config: LocalizerConfig = LocalizerConfig()):
        if not isinstance(config, LocalizerConfig):
            raise TypeError(f"Localizer: config must be a LocalizerConfig, got {type(config).__name__}")
        self.map = wall_map
        self.config = config
        self._table_key = None
        self._pose = np.zeros(3)
        self._cov = np.eye(3)
        self._odom = np.zeros(3)
        self._scans = 0
        self.last: LocalizationResult | None = None
        self._q = (config.trans_std_per_sqrt_m ** 2, config.yaw_std_per_sqrt_m ** 2, config.yaw_std_per_sqrt_rad ** 2)

    def reset(self, pose_world: np.ndarray, odom_pose_world: np.ndarray) -> None:
        """Start at `pose_world` (the known start pose) with the odometry reading `odom_pose_world`."""
        cfg = self.config
        self._pose = np.array(pose_world, dtype=np.float64).reshape(3)
        self._odom = np.array(odom_pose_world, dtype=np.float64).reshape(3)
        self._cov = np.diag([cfg.init_pos_std_m ** 2, cfg.init_pos_std_m ** 2, cfg.init_yaw_std_rad ** 2])
        self._scans = 0
        self.last = None

    @property
    def pose_world(self) -> np.ndarray:
        """(3,) the localised pose at the last scan (a copy)."""
        return self._pose.copy()

    @property
    def covariance(self) -> np.ndarray:
        return self._cov.copy()

    def pose_now(self, odom_pose_world: np.ndarray) -> np.ndarray:
        """The localised pose carried from the last scan to the odometry reading `odom_pose_world`."""
        dxy, dyaw = self._increment(np.asarray(odom_pose_world, np.float64))
        c, s = math.cos(self._pose[2]), math.sin(self._pose[2])
        return np.array([self._pose[0] + c * dxy[0] - s * dxy[1], self._pose[1] + s * dxy[0] + c * dxy[1],
                         _wrap(self._pose[2] + dyaw)])

    def _increment(self, odom: np.ndarray) -> tuple[np.ndarray, float]:
        """Body-frame displacement (2,) and yaw change from the stored odometry reading to `odom`."""
        c, s = math.cos(self._odom[2]), math.sin(self._odom[2])
        d = odom[:2] - self._odom[:2]
        return np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]]), _wrap(float(odom[2] - self._odom[2]))

    def predict(self, odom_pose_world: np.ndarray) -> None:
        """Propagate pose and covariance by the odometry increment since the last call."""
        odom = np.asarray(odom_pose_world, np.float64).reshape(3)
        o = self._odom
        c, s = math.cos(o[2]), math.sin(o[2])
        dx, dy = float(odom[0] - o[0]), float(odom[1] - o[1])
        _predict_kernel(self._pose, self._cov, c * dx + s * dy, -s * dx + c * dy, _wrap(float(odom[2] - o[2])),
                        self._q[0], self._q[1], self._q[2])
        self._odom = odom.copy()

    def _tables(self, scan: LaserScan):
        n = len(scan.ranges)
        key = (n, scan.angle_min, scan.angle_increment, scan.time_increment)
        if key != self._table_key:
            ang = scan.angle_min + scan.angle_increment * np.arange(n)
            self._cos, self._sin = np.cos(ang), np.sin(ang)
            self._dt_beam = (np.arange(n) - (n - 1)) * scan.time_increment
            self._table_key = key
        return self._cos, self._sin, self._dt_beam

    def scan_points(self, scan: LaserScan, odom_vel_robot=(0.0, 0.0, 0.0)) -> np.ndarray:
        """The points (m, 2) the matcher uses: valid beams, every stride-th, de-skewed, robot frame."""
        cfg = self.config
        cos_t, sin_t, dt_beam = self._tables(scan)
        v = np.asarray(odom_vel_robot, np.float64).reshape(-1)
        ranges = np.asarray(scan.ranges)
        return _points_kernel(ranges, cos_t, sin_t, dt_beam, cfg.beam_stride, float(scan.range_min),
                              float(scan.range_max), float(v[0]), float(v[1]), float(v[2]), cfg.deskew)

    def update(self, scan: LaserScan, odom_pose_world: np.ndarray,
               odom_vel_robot: np.ndarray = (0.0, 0.0, 0.0)) -> LocalizationResult:
        """Predict with the odometry, then (on every ``every_n_scans``-th scan) correct with the scan."""
        cfg = self.config
        self.predict(odom_pose_world)
        scan_i = self._scans
        self._scans += 1
        if not len(self.map):
            status, matched = "no_map", 0
        elif scan_i % cfg.every_n_scans:
            status, matched = "predicted", 0
        else:
            status, matched = self._correct(scan, odom_vel_robot)
        self.last = LocalizationResult(pose_world=self._pose.copy(), covariance=self._cov.copy(), status=status,
                                       matched_points=matched)
        return self.last

    def _correct(self, scan: LaserScan, odom_vel_robot) -> tuple[str, int]:
        cfg = self.config
        pts = self.scan_points(scan, odom_vel_robot)
        if len(pts) < cfg.min_points:
            return "dead_reckoning", 0
        x, cov, axis_info, matched = _match_kernel(pts, self.map.segments, self._pose, self._cov, cfg.gate_m,
                                                   cfg.huber_m, 1.0 / cfg.point_std_m ** 2, cfg.iterations)
        if matched < cfg.min_points:
            return "dead_reckoning", int(matched)
        if not (math.hypot(x[0] - self._pose[0], x[1] - self._pose[1]) <= cfg.max_correction_m
                and abs(_wrap(x[2] - self._pose[2])) <= cfg.max_correction_rad):  # also refuses nan
            return "rejected", int(matched)
        self._pose = x
        self._cov = cov
        # Points constraining the weakest position direction (eigenvalue of sum w n n^T, full-weight points).
        axis_points = axis_info * cfg.point_std_m ** 2
        return ("ok" if axis_points >= cfg.min_points_per_axis else "partial"), int(matched)
