"""A Hokuyo UST-20LX-like 2D LiDAR: ``mj_multiRay`` scans from the rover's ``lidar`` site plus a noise model.

API (what the closed loop calls)::

    lidar = Lidar(world.model, world.data, LidarConfig(), rng=np.random.default_rng(seed))
    scan = lidar.scan()            # a twin.contracts.LaserScan of the current physics state
    lidar.true_geom                # (n,) geom hit by each beam, noise-free: ground truth for metrics only

Call ``scan()`` every ``1 / rate_hz`` of simulated time (``LidarConfig.check_physics_step`` says
whether that period is a whole number of physics steps; ``Lidar`` refuses a model where it is not).
The rover never sees itself: rays carry ``twin.world.layers.LIDAR_GEOMGROUP``, which drops every
rover geom group (``bodyexclude`` would drop one body only, not the wheels and rollers). The rays are
cast in a copy of the ray-visible geoms only (``twin.sensors.ray_scene``), with the same hits.

Defaults: the UST-20LX data sheet (Hokuyo UST-20LX specification, doc. C-42-04015): 270 degree
field of view, 0.25 degree angular resolution (1081 beams), 25 ms scan (40 Hz), 0.06-20 m range,
range accuracy +-40 mm, 1 mm output resolution (SCIP2.0 reports integer millimetres).

Noise model (``LidarNoise``; every part a setting, zero turns it off), applied in this order:

1. *Mixed pixels* at range edges: where two neighbouring beams differ by more than
   ``mixed_pixel_jump_m``, the beam footprint straddles the foreground edge and the background,
   and the sensor averages the two echoes. With probability ``mixed_pixel_prob`` one of the two
   beams (either, equally likely) reports a range uniform between the two. Cooper, Raquet and
   Patton (Photonics 2018, 5(2), 12, "Range information characterization of the Hokuyo UST-20LX")
   found mixed pixels the UST-20LX's main error source; the probability is our assumption.
2. *Gaussian range noise* ``range_std_m``: 20 mm, reading the data sheet's +-40 mm accuracy as a
   2-sigma bound.
3. *Quantisation* to ``range_quantum_m`` (1 mm, the output resolution).
4. *Dropout*: each beam independently returns nothing (``nan``) with ``dropout_prob`` (0.5%, our
   assumption: dark or glancing surfaces return too little light; Kneip et al., ICRA 2009,
   characterised such failures on the URG-04LX, the data sheet gives no rate).
5. *Misses* (nothing within ``range_max_m``) report ``range_max_m`` (``miss_value="max"``, what
   many drivers publish) or ``inf`` (``"inf"``, ROS REP 117). Ranges below ``range_min_m`` stay
   as measured and are invalid (``LaserScan.valid``).

Scan skew: the mirror turns once per 25 ms and the 1081 beams are taken over 270/360 of it
(``time_increment`` = 25 ms / 1440 steps). Beam ``i`` is taken at ``stamp + i * time_increment``
and the last one now, so the scan is stamped ``(n - 1) * time_increment`` (18.7 ms) in the past,
as ROS drivers stamp the first beam. With ``model_skew`` each beam is cast from the sensor pose
at its own time, extrapolated back from the site's current linear and angular velocity: the yaw
exactly per beam, the position per chunk of ``skew_chunks`` beams (at 1 m/s the position error is
at most 1.9 cm / chunks / 2: 2.3 mm with the default 4 chunks). At 1.5 rad/s of yaw the skew
moves a point at 5 m by up to 14 cm, so it matters while turning; at the holonomic policies'
usual wz = 0 it is the 1.9 cm of travel. Perception does not de-skew (a robot may; ours uses the
odometry pose of the scan's end, so the skew is part of the perception error it reports).
Not modelled: the pedestrians' own motion during the scan (at most 1.9 cm at 1 m/s, inside the
range noise): the world is frozen at the physics state of the call.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np
from numba import njit

from twin.contracts import LaserScan
from twin.sensors.ray_scene import RayScene
from twin.validation import (
    integer_ratio,
    require_choice,
    require_in_range,
    require_int,
    require_non_negative,
    require_positive,
)
from twin.world.layers import LIDAR_GEOMGROUP

#: Beams per culling chunk of the ray scene (34 degrees): 4 to 16 chunks a scan cost about the same at 20
#: pedestrians, 8 the least (twin.sensors.ray_scene).
CULL_CHUNK_BEAMS = 135


@dataclass(frozen=True, kw_only=True)
class LidarNoise:
    """The noise model (see the module docstring for each part's source); zeros turn a part off."""

    range_std_m: float = 0.02
    range_quantum_m: float = 0.001
    dropout_prob: float = 0.005
    mixed_pixel_prob: float = 0.5
    mixed_pixel_jump_m: float = 0.1

    def __post_init__(self) -> None:
        require_non_negative(self, "range_std_m", "range_quantum_m")
        require_in_range(self, "dropout_prob", 0.0, 1.0)
        require_in_range(self, "mixed_pixel_prob", 0.0, 1.0)
        require_positive(self, "mixed_pixel_jump_m")

    @staticmethod
    def off() -> LidarNoise:
        """A perfect sensor (still quantised to nothing, never dropping, never mixing)."""
        return LidarNoise(range_std_m=0.0, range_quantum_m=0.0, dropout_prob=0.0, mixed_pixel_prob=0.0)


@dataclass(frozen=True, kw_only=True)
class LidarConfig:
    """Sensor geometry, timing and noise; defaults are the UST-20LX's (module docstring)."""

    rate_hz: float = 40.0
    fov_deg: float = 270.0
    resolution_deg: float = 0.25
    range_min_m: float = 0.06
    range_max_m: float = 20.0
    #: Angular steps per mirror revolution (360 / 0.25); sets the time between beams.
    steps_per_revolution: int = 1440
    miss_value: str = "max"
    model_skew: bool = True
    skew_chunks: int = 4
    #: Cast in a copy of the ray-visible geoms only (``twin.sensors.ray_scene``): the same hits, about
    #: twice as fast; False casts in the full model (the rover's geoms rejected by the group mask).
    ray_scene: bool = True
    site: str = "rover/lidar"
    noise: LidarNoise = LidarNoise()

    def __post_init__(self) -> None:
        require_positive(self, "rate_hz", "resolution_deg", "range_min_m", "range_max_m")
        require_in_range(self, "fov_deg", 0.0, 360.0, low_open=True)
        require_int(self, "steps_per_revolution", minimum=1)
        require_int(self, "skew_chunks", minimum=1)
        require_choice(self, "miss_value", ("max", "inf"))
        if self.range_min_m >= self.range_max_m:
            raise ValueError(
                f"LidarConfig.range_min_m ({self.range_min_m}) must be below range_max_m ({self.range_max_m})"
            )
        if self.num_beams > self.steps_per_revolution:
            raise ValueError(
                f"LidarConfig: {self.num_beams} beams exceed steps_per_revolution={self.steps_per_revolution}"
            )

    @property
    def num_beams(self) -> int:
        """Beams per scan, both ends included: 270 / 0.25 + 1 = 1081."""
        return int(round(self.fov_deg / self.resolution_deg)) + 1

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def time_increment_s(self) -> float:
        return self.period_s / self.steps_per_revolution

    def check_physics_step(self, physics_dt_s: float) -> int:
        """Physics steps per scan; a ValueError when the scan period is not a whole number of them."""
        n = integer_ratio(self.period_s, physics_dt_s)
        if n is None:
            raise ValueError(
                f"LidarConfig.rate_hz={self.rate_hz}: the scan period {self.period_s:g} s is not an integer "
                f"multiple of the physics step {physics_dt_s:g} s"
            )
        return n


class Lidar:
    """Ray-cast scans of one model/data pair (see the module docstring)."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, config: LidarConfig = LidarConfig(), *,
                 rng: np.random.Generator):
        config.check_physics_step(model.opt.timestep)
        self.model, self.data, self.config = model, data, config
        self.rng = rng
        self._site = model.site(config.site).id
        n = config.num_beams
        half = math.radians(config.fov_deg) / 2.0
        self.angle_min = -half
        self.angle_increment = math.radians(config.resolution_deg)
        self._angles = self.angle_min + self.angle_increment * np.arange(n)
        self._cos, self._sin = np.cos(self._angles), np.sin(self._angles)
        # Beam i is taken (n - 1 - i) * time_increment before the last one (taken now).
        self._dt_beam = (np.arange(n) - (n - 1)) * config.time_increment_s
        chunks = np.array_split(np.arange(n), config.skew_chunks if config.model_skew else 1)
        #: Beams bounds[k]:bounds[k + 1] form chunk k; _dt_chunk[k] is the time of its middle beam.
        self._bounds = np.array([int(c[0]) for c in chunks] + [n], dtype=np.int64)
        self._dt_chunk = np.array([self._dt_beam[(int(c[0]) + int(c[-1])) // 2] for c in chunks])
        # The ray scene culls per narrower chunk (``twin.sensors.ray_scene``): each skew chunk split into
        # parts of about CULL_CHUNK_BEAMS, cast from its skew chunk's origin, so the hits do not change.
        parts = [np.array_split(c, max(1, round(len(c) / CULL_CHUNK_BEAMS))) for c in chunks]
        self._cast_bounds = np.array([int(q[0]) for qs in parts for q in qs] + [n], dtype=np.int64)
        self._dt_cast = self._dt_chunk[[k for k, qs in enumerate(parts) for _ in qs]]
        self._geom = np.zeros(n, np.int32)
        self._dist = np.zeros(n)
        self._rays = RayScene.build(model, LIDAR_GEOMGROUP) if config.ray_scene else None
        # Cast ids -> model geom ids, entry 0 for "no hit": the ray scene's own table, or the identity.
        self._id_lut = (self._rays.source_lut if self._rays is not None
                        else np.arange(-1, model.ngeom, dtype=np.int32))
        self._vel = np.zeros(6)
        #: Noise-free geom id of each beam's hit (-1: none) in the last scan: ground truth for metrics only.
        self.true_geom = np.full(n, -1, np.int32)
        #: Noise-free ranges (m, inf for a miss) of the last scan: ground truth for metrics only.
        self.true_ranges = np.full(n, np.inf)

    def scan(self) -> LaserScan:
        """The scan whose last beam is taken at the current physics time."""
        model, data, cfg = self.model, self.data, self.config
        origin = data.site_xpos[self._site]
        rot = data.site_xmat[self._site].reshape(3, 3)
        wz, lin = 0.0, self._vel[3:]
        if cfg.model_skew:
            mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_SITE, self._site, self._vel, 0)
            wz = float(self._vel[2])
        # World-frame beam directions (the scan plane tilts with the rover), each turned back by the
        # yaw the rover made since that beam was taken.
        vec = _beam_directions(self._cos, self._sin, rot, wz * cfg.time_increment_s)
        geom, dist = self._geom, self._dist
        # Chunk k of the beams is cast from where the sensor was at the chunk's middle beam.
        if self._rays is not None:
            # Each culling chunk is cast from its skew chunk's origin.
            pnts = origin + self._dt_cast[:, None] * lin if cfg.model_skew else np.tile(origin, (len(self._dt_cast), 1))
            self._rays.sync(data)
            self._rays.cast(pnts, vec, self._cast_bounds, geom, dist, cfg.range_max_m)
        else:
            k = len(self._dt_chunk)
            pnts = origin + self._dt_chunk[:, None] * lin if cfg.model_skew else np.tile(origin, (k, 1))
            flat = vec.reshape(-1)
            for k in range(len(self._bounds) - 1):
                i0, i1 = int(self._bounds[k]), int(self._bounds[k + 1])
                mujoco.mj_multiRay(model, data, pnts[k], flat[3 * i0:3 * i1], LIDAR_GEOMGROUP, 1, -1, geom[i0:i1],
                                   dist[i0:i1], None, i1 - i0, cfg.range_max_m)
        noise = cfg.noise
        jump = noise.mixed_pixel_jump_m if noise.mixed_pixel_prob > 0.0 else math.inf
        self.true_ranges, self.true_geom, edges, hits = _scan_truth(geom, dist, cfg.range_max_m, self._id_lut, jump)
        ranges = _noisy(self.true_ranges, edges, hits, cfg, self.rng)
        return LaserScan(
            stamp=float(data.time) + float(self._dt_beam[0]), angle_min=self.angle_min,
            angle_increment=self.angle_increment, time_increment=cfg.time_increment_s, scan_time=cfg.period_s,
            range_min=cfg.range_min_m, range_max=cfg.range_max_m, ranges=ranges,
        )


def apply_noise(true_ranges: np.ndarray, config: LidarConfig, rng: np.random.Generator) -> np.ndarray:
    """Noisy float32 ranges from noise-free ones (inf = nothing within range_max); see the module docstring.

    The draws come from `rng` in numpy, only where a part of the model can act: three uniforms per
    range edge (mixed pixel or not, which side, where between), one normal per beam that hit
    something, and the dropped beams as geometric gaps between them (exactly independent per-beam
    dropout, in a handful of draws instead of one per beam). A compiled kernel applies them.
    """
    noise = config.noise
    truth = np.ascontiguousarray(true_ranges, dtype=np.float64)
    edges, hits = _edges_and_hits(truth, noise.mixed_pixel_jump_m if noise.mixed_pixel_prob > 0.0 else math.inf)
    return _noisy(truth, edges, hits, config, rng)


def _noisy(truth: np.ndarray, edges: np.ndarray, hits: int, config: LidarConfig, rng: np.random.Generator):
    """apply_noise given the range edges and the hit count of `truth` (float64, contiguous)."""
    noise = config.noise
    mix = rng.random((len(edges), 3)) if len(edges) else _NO_MIX
    normal = rng.standard_normal(hits) if noise.range_std_m > 0.0 and hits else _NO_DRAWS
    dropped = dropout_beams(truth.shape[0], noise.dropout_prob, rng)
    miss = config.range_max_m if config.miss_value == "max" else np.inf
    return _noise_kernel(truth, noise.range_std_m, noise.range_quantum_m, noise.mixed_pixel_prob, edges, mix,
                         normal, dropped, miss)


_NO_MIX = np.zeros((0, 3))
_NO_DRAWS = np.zeros(0)


def dropout_beams(n: int, prob: float, rng: np.random.Generator) -> np.ndarray:
    """Sorted indices of the beams (of `n`) that drop out, each independently with `prob`.

    Drawn as geometric gaps between dropouts (the number of beams up to the next one), in blocks
    sized for about twice the expected count.
    """
    if prob <= 0.0 or n == 0:
        return np.zeros(0, np.int64)
    block = int(2.0 * n * prob) + 16
    at = np.cumsum(rng.geometric(prob, size=block)) - 1
    while at[-1] < n:
        at = np.concatenate([at, at[-1] + np.cumsum(rng.geometric(prob, size=block))])
    return at[:np.searchsorted(at, n)]


@njit(cache=True)
def _edges_and_hits(truth, jump):
    """Indices i where beams i and i + 1 both hit and differ by more than `jump` (ascending), and the
    number of beams that hit anything."""
    n = truth.shape[0]
    edges = np.empty(max(n - 1, 0), np.int64)
    k = 0
    hits = 0
    for i in range(n):
        a = truth[i]
        if math.isfinite(a):
            hits += 1
            if i + 1 < n:
                b = truth[i + 1]
                if math.isfinite(b) and abs(b - a) > jump:
                    edges[k] = i
                    k += 1
    return edges[:k], hits


@njit(cache=True)
def _scan_truth(geom, dist, cutoff, lut, jump):
    """The noise-free scan from mj_multiRay's output: ranges (inf: no hit within `cutoff`), model geom ids
    (-1: none; `lut[cast id + 1]`), and ``_edges_and_hits`` of the ranges."""
    n = geom.shape[0]
    truth = np.empty(n)
    ids = np.empty(n, np.int32)
    for i in range(n):
        if geom[i] >= 0 and dist[i] <= cutoff:
            truth[i] = dist[i]
            ids[i] = lut[geom[i] + 1]
        else:
            truth[i] = np.inf
            ids[i] = -1
    edges, hits = _edges_and_hits(truth, jump)
    return truth, ids, edges, hits


@njit(cache=True)
def _beam_directions(cos_a, sin_a, rot, yaw_step):
    """World-frame unit directions of the beams at sensor angles (cos_a, sin_a), beam i turned back by
    ``(n - 1 - i) * yaw_step`` about z (the yaw made since it was taken). The turn is built by rotating one
    step at a time from the last beam (error about n * 1e-16 rad, far below the beam spacing)."""
    n = cos_a.shape[0]
    vec = np.empty((n, 3))
    cd, sd = math.cos(yaw_step), math.sin(yaw_step)
    c, s = 1.0, 0.0
    for i in range(n - 1, -1, -1):
        ca, sa = cos_a[i], sin_a[i]
        x = rot[0, 0] * ca + rot[0, 1] * sa
        y = rot[1, 0] * ca + rot[1, 1] * sa
        z = rot[2, 0] * ca + rot[2, 1] * sa
        vec[i, 0], vec[i, 1], vec[i, 2] = c * x - s * y, s * x + c * y, z
        c, s = c * cd + s * sd, s * cd - c * sd  # one more step back: angle -= yaw_step
    return vec


@njit(cache=True)
def _noise_kernel(truth, std, quantum, mix_p, edges, mix, normal, dropped, miss_value):
    n = truth.shape[0]
    r = truth.copy()
    # Mixed pixels, from the noise-free neighbours, edge by edge: mix[k, 0] decides, [k, 1] picks the side,
    # [k, 2] the mix.
    for k in range(edges.shape[0]):
        i = edges[k]
        if mix[k, 0] < mix_p:
            a, b = truth[i], truth[i + 1]
            j = i + 1 if mix[k, 1] < 0.5 else i
            r[j] = a + mix[k, 2] * (b - a)
    out = np.empty(n, np.float32)
    h = 0
    for i in range(n):
        if not math.isfinite(truth[i]):
            v = miss_value
        else:
            v = r[i]
            if std > 0.0:
                v += std * normal[h]
            h += 1
            if quantum > 0.0:
                v = np.round(v / quantum) * quantum
            v = max(v, 0.0)
        out[i] = v
    for k in range(dropped.shape[0]):
        out[dropped[k]] = np.nan
    return out
