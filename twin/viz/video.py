"""Offscreen MP4 of closed-loop episodes: top-down or chase camera, overlays drawn into the MuJoCo scene.

``VideoRecorder`` is a loop observer (``twin.loop.run_episode(..., observers=[recorder])``): on
every kept perception frame it renders the live ``TwinWorld`` with MuJoCo's own renderer and adds
user geoms to the scene before drawing it (so overlays are lit, depth-tested and cost no Python
image work): LiDAR hits (and optionally beams), detections (rings), tracks (discs with their id
as a label, and a velocity arrow), the goal, the commanded (red) and achieved (blue) velocity
arrows, plus a text overlay (time, policy, episode, outcome). Frames go to ffmpeg (imageio-ffmpeg)
as they come, so memory stays flat.

GL backend: ``MUJOCO_GL`` when it is set (egl, osmesa or glfw), else EGL first and OSMesa as
the fallback; each is probed in a subprocess (a failed EGL start leaves PyOpenGL unusable for
another platform in the same process), and ``GLBackendError`` names both when neither works.
Software GL (Mesa llvmpipe) pays for every pixel and sample: multisampling is off by default and
the primitives' tessellation is lowered in the renderer's copy of the model (physics untouched).
"""

from __future__ import annotations

import math
import os
import re
import subprocess
import sys
import time
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

from twin.world.layers import GROUP_LIDAR_HIDDEN

CAMERAS: tuple[str, ...] = ("top", "chase")
LIDAR_MODES: tuple[str, ...] = ("hits", "beams", "none")
BACKENDS: tuple[str, ...] = ("egl", "osmesa")

COMMAND_RGBA = np.array([0.9, 0.15, 0.1, 1.0], np.float32)
ACHIEVED_RGBA = np.array([0.1, 0.45, 0.95, 1.0], np.float32)
LIDAR_RGBA = np.array([1.0, 0.95, 0.2, 1.0], np.float32)
BEAM_RGBA = np.array([1.0, 0.95, 0.2, 0.25], np.float32)
DETECTION_RGBA = np.array([0.2, 0.95, 0.95, 0.9], np.float32)
TRACK_RGBA = np.array([0.85, 0.25, 0.9, 0.55], np.float32)
TENTATIVE_RGBA = np.array([0.6, 0.6, 0.6, 0.4], np.float32)
GOAL_RGBA = np.array([0.15, 0.85, 0.25, 0.8], np.float32)
FLOOR_RGBA = np.array([0.17, 0.18, 0.21, 1.0], np.float32)
GRID_RGBA = np.array([0.33, 0.35, 0.4, 1.0], np.float32)
#: Opacity of the geoms the LiDAR does not see (the body capsules of the "legs" look) in the video.
LIDAR_HIDDEN_ALPHA = 0.3


class GLBackendError(RuntimeError):
    """No offscreen OpenGL backend works here (one-line message naming MUJOCO_GL=egl and osmesa)."""


@dataclass(frozen=True, kw_only=True)
class VideoConfig:
    """Size, camera, frame rate and overlays of a video."""

    width: int = 640
    height: int = 480
    camera: str = "top"
    #: Keep every n-th loop frame (the loop's frames come at the 40 Hz perception rate).
    every: int = 2
    #: Video frame rate, Hz; None: real time (perception rate / every).
    fps: float | None = None
    overlays: bool = True
    lidar: str = "hits"
    #: Every n-th LiDAR beam is drawn (1081 beams of a UST-20LX are more than a 640-pixel frame shows).
    lidar_stride: int = 4
    #: Chase camera: distance behind the rover (m) and elevation (degrees, negative looks down).
    chase_distance_m: float = 4.0
    chase_elevation_deg: float = -30.0
    #: Margin around the scene for the top-down camera, m.
    top_margin_m: float = 1.5
    #: Offscreen multisampling (software GL pays per sample) and primitive tessellation.
    multisamples: int = 0
    num_slices: int = 12
    shadows: bool = False
    #: Floor: 'grid' (flat colour and 1 m lines drawn as geoms) or 'texture' (the scene's checker
    #: texture: on software GL texture sampling costs about 10 ms of a 22 ms 640x480 frame).
    floor: str = "grid"
    grid_spacing_m: float = 1.0
    #: x264 settings: constant rate factor (lower is better) and preset (faster is bigger).
    crf: int = 23
    preset: str = "veryfast"
    #: ffmpeg threads (1: the encoder shares one core with the renderer).
    encoder_threads: int = 1

    def __post_init__(self) -> None:
        for name in ("width", "height"):
            value = getattr(self, name)
            if not (isinstance(value, int) and 16 <= value <= 4096 and value % 2 == 0):
                raise ValueError(f"VideoConfig.{name} must be an even int in 16..4096, got {value!r}")
        if self.camera not in CAMERAS:
            raise ValueError(f"unknown camera {self.camera!r}; cameras: {', '.join(CAMERAS)}")
        if self.floor not in ("grid", "texture"):
            raise ValueError(f"VideoConfig.floor must be 'grid' or 'texture', got {self.floor!r}")
        if not (math.isfinite(self.grid_spacing_m) and self.grid_spacing_m > 0):
            raise ValueError(f"VideoConfig.grid_spacing_m must be positive, got {self.grid_spacing_m!r}")
        if self.lidar not in LIDAR_MODES:
            raise ValueError(f"VideoConfig.lidar must be one of {LIDAR_MODES}, got {self.lidar!r}")
        for name in ("every", "lidar_stride", "num_slices", "encoder_threads"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 1):
                raise ValueError(f"VideoConfig.{name} must be an int >= 1, got {value!r}")
        if self.fps is not None and not (math.isfinite(self.fps) and 0 < self.fps <= 240):
            raise ValueError(f"VideoConfig.fps must be in (0, 240] or None, got {self.fps!r}")
        if not (isinstance(self.multisamples, int) and 0 <= self.multisamples <= 16):
            raise ValueError(f"VideoConfig.multisamples must be an int in 0..16, got {self.multisamples!r}")
        if not (0 <= self.crf <= 51):
            raise ValueError(f"VideoConfig.crf must be in 0..51, got {self.crf!r}")
        if not (self.chase_distance_m > 0 and -90 <= self.chase_elevation_deg <= 0 and self.top_margin_m >= 0):
            raise ValueError("VideoConfig: chase_distance_m > 0, chase_elevation_deg in [-90, 0] and top_margin_m >= 0")


# -- GL backend ---------------------------------------------------------------------------------------------

_PROBE = """
import sys
backend = sys.argv[1]
if backend == "egl":
    from mujoco.egl import GLContext
elif backend == "osmesa":
    from mujoco.osmesa import GLContext
else:
    from mujoco.glfw import GLContext
ctx = GLContext(16, 16)
ctx.make_current()
ctx.free()
"""


def _probe(backend: str) -> str | None:
    """None when `backend` makes a context in a fresh interpreter, else the last line of its error."""
    env = {**os.environ, "MUJOCO_GL": backend, "PYOPENGL_PLATFORM": backend if backend != "glfw" else ""}
    try:
        res = subprocess.run([sys.executable, "-c", _PROBE, backend], env=env, capture_output=True, text=True,
                             timeout=60)
    except (OSError, subprocess.SubprocessError) as exc:
        return str(exc)
    if res.returncode == 0:
        return None
    lines = [ln.strip() for ln in res.stderr.strip().splitlines() if ln.strip()]
    # The first exception line is the cause; later ones are often a context's __del__ failing in turn.
    errors = [ln for ln in lines if re.match(r"^[\w.]+(Error|Exception)\b", ln)]
    why = errors[0] if errors else (lines[-1] if lines else f"exit status {res.returncode}")
    return why[:120]


@lru_cache(maxsize=1)
def select_backend() -> str:
    """The offscreen GL backend to use (see the module docstring); sets MUJOCO_GL and PYOPENGL_PLATFORM."""
    requested = os.environ.get("MUJOCO_GL", "").strip().lower()
    platform = os.environ.get("PYOPENGL_PLATFORM", "").strip().lower()
    opengl_loaded = "OpenGL" in sys.modules
    if requested in ("egl", "osmesa", "glfw"):
        order = [requested]
    else:
        order = list(BACKENDS)
    if opengl_loaded and platform:
        order = [b for b in order if b == platform] or [platform]  # PyOpenGL's platform is fixed once loaded
    errors = {}
    for backend in order:
        why = _probe(backend)
        if why is None:
            os.environ["MUJOCO_GL"] = backend
            if backend != "glfw":
                os.environ.setdefault("PYOPENGL_PLATFORM", backend)
            return backend
        errors[backend] = why
    tried = "; ".join(f"{b}: {w}" for b, w in errors.items())
    raise GLBackendError(
        f"no offscreen OpenGL for video ({tried}); set MUJOCO_GL=egl (EGL: a GPU driver or Mesa's libegl1) "
        "or MUJOCO_GL=osmesa (software: apt install libosmesa6)"
    )


def _gl_context(backend: str, width: int, height: int):
    if backend == "egl":
        from mujoco.egl import GLContext
    elif backend == "osmesa":
        from mujoco.osmesa import GLContext
    else:
        from mujoco.glfw import GLContext
    ctx = GLContext(width, height)
    ctx.make_current()
    return ctx


# -- rendering ------------------------------------------------------------------------------------------------

@dataclass
class Overlay:
    """What is drawn over one frame (world frame, z up). Arrays may be empty."""

    text_left: str = ""
    text_right: str = ""
    robot_pos_world: np.ndarray | None = None  # (2,)
    goal_world: np.ndarray | None = None  # (2,)
    goal_radius_m: float = 0.3
    command_vel_world: np.ndarray | None = None  # (2,) m/s
    achieved_vel_world: np.ndarray | None = None  # (2,) m/s
    lidar_origin_world: np.ndarray | None = None  # (3,)
    lidar_hits_world: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    detections_world: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    detection_radius_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    track_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    track_pos_world: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    track_vel_world: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    track_confirmed: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))


class OffscreenRenderer:
    """MuJoCo offscreen rendering of a model's live data at a fixed size, with user-geom overlays."""

    def __init__(self, model, config: VideoConfig, lidar_beams: bool = False):
        import copy

        import mujoco

        self.config = config
        self._mj = mujoco
        backend = select_backend()
        # A copy: visual settings (buffer size, samples, tessellation) are the renderer's, not the simulation's.
        self.model = copy.copy(model)
        vis = self.model.vis
        vis.global_.offwidth = max(int(vis.global_.offwidth), config.width)
        vis.global_.offheight = max(int(vis.global_.offheight), config.height)
        vis.quality.offsamples = config.multisamples
        vis.quality.numslices = config.num_slices
        vis.quality.numstacks = max(4, config.num_slices // 2)
        if config.floor == "grid":
            floor = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_MATERIAL, "floor")
            if floor >= 0:
                self.model.mat_texid[floor] = -1
                self.model.mat_rgba[floor] = FLOOR_RGBA
        self._ctx = _gl_context(backend, config.width, config.height)
        self.backend = backend
        font = mujoco.mjtFontScale.mjFONTSCALE_150 if config.height >= 400 else mujoco.mjtFontScale.mjFONTSCALE_100
        self._con = mujoco.MjrContext(self.model, font)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._con)
        self._scn = mujoco.MjvScene(self.model, maxgeom=self.model.ngeom + 2000)
        flags = self._scn.flags
        flags[mujoco.mjtRndFlag.mjRND_SHADOW] = int(config.shadows)
        flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = 0
        self._opt = mujoco.MjvOption()
        # MuJoCo's default option leaves geom group 4 undrawn: there sit the pedestrians' body capsules of the "legs"
        # look (GROUP_LIDAR_HIDDEN; no geom in the body look). Draw them, translucent, so the legs inside show.
        self._opt.geomgroup[GROUP_LIDAR_HIDDEN] = 1
        hidden = self.model.geom_group == GROUP_LIDAR_HIDDEN
        self.model.geom_rgba[hidden, 3] = np.minimum(self.model.geom_rgba[hidden, 3], LIDAR_HIDDEN_ALPHA)
        self._pert = mujoco.MjvPerturb()
        self.camera = mujoco.MjvCamera()
        self.camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        self._viewport = mujoco.MjrRect(0, 0, config.width, config.height)
        self._rgb = np.empty((config.height, config.width, 3), np.uint8)
        self._eye3 = np.eye(3).ravel()
        self.lidar_beams = lidar_beams
        #: Height of the track halos (above a 1.7 m pedestrian).
        self.halo_z_m = 1.85

    def close(self) -> None:
        if self._con is not None:
            self._con.free()
            self._con = None
        if self._ctx is not None:
            self._ctx.free()
            self._ctx = None

    def aim_top(self, centre_world: np.ndarray, half_extent_m: float) -> None:
        """Look straight down at `centre_world` (2,) so that a square of `half_extent_m` fits the frame."""
        cam = self.camera
        fovy = math.radians(float(self.model.vis.global_.fovy))
        aspect = self.config.width / self.config.height
        half_fov = min(fovy / 2, math.atan(math.tan(fovy / 2) * aspect))
        cam.lookat[:] = [float(centre_world[0]), float(centre_world[1]), 0.0]
        cam.distance = half_extent_m / math.tan(half_fov)
        cam.elevation = -89.9
        cam.azimuth = 90.0  # +x to the right, +y up the image

    def aim_chase(self, pos_world: np.ndarray, yaw_rad: float) -> None:
        """Behind the rover, looking along its heading."""
        cam = self.camera
        cam.lookat[:] = [float(pos_world[0]), float(pos_world[1]), 0.3]
        cam.distance = self.config.chase_distance_m
        cam.elevation = self.config.chase_elevation_deg
        cam.azimuth = math.degrees(yaw_rad)

    # -- user geoms ---------------------------------------------------------------------------------------

    def _geom(self):
        scn = self._scn
        if scn.ngeom >= scn.maxgeom:
            return None
        g = scn.geoms[scn.ngeom]
        scn.ngeom += 1
        return g

    def _add(self, kind, size, pos, rgba, label: str = "") -> None:
        g = self._geom()
        if g is None:
            return
        self._mj.mjv_initGeom(g, kind, np.asarray(size, np.float64), np.asarray(pos, np.float64), self._eye3, rgba)
        self._flat(g)
        if label:
            g.label = label

    def _connector(self, kind, width: float, a, b, rgba) -> None:
        g = self._geom()
        if g is None:
            return
        mj = self._mj
        mj.mjv_initGeom(g, kind, np.zeros(3), np.zeros(3), self._eye3, rgba)
        self._flat(g)
        mj.mjv_connector(g, kind, width, np.asarray(a, np.float64), np.asarray(b, np.float64))

    @staticmethod
    def _flat(g) -> None:
        # Overlays keep their colour under the lights: some emission, no specular highlight.
        g.emission = 0.35
        g.specular = 0.0
        g.shininess = 0.0

    def _arrow(self, base_world: np.ndarray, vel_world: np.ndarray, rgba, z: float, scale_s: float = 1.5,
               width_m: float = 0.05) -> None:
        v = np.asarray(vel_world, np.float64)
        if not np.all(np.isfinite(v)) or float(np.hypot(v[0], v[1])) < 1e-3:
            return
        a = np.array([base_world[0], base_world[1], z])
        b = a + np.array([v[0], v[1], 0.0]) * scale_s
        self._connector(self._mj.mjtGeom.mjGEOM_ARROW, width_m, a, b, rgba)

    def _draw_grid(self) -> None:
        """1 m floor lines around the camera's target (the textured floor is the slow part of a frame)."""
        cfg = self.config
        step = cfg.grid_spacing_m
        reach = 12.0 if cfg.camera == "chase" else 1.5 * self.camera.distance * math.tan(
            math.radians(float(self.model.vis.global_.fovy)) / 2) * cfg.width / cfg.height
        cx, cy = (round(float(v) / step) * step for v in self.camera.lookat[:2])
        n = int(reach / step) + 1
        line = self._mj.mjtGeom.mjGEOM_LINE
        for i in range(-n, n + 1):
            x, y = cx + i * step, cy + i * step
            self._connector(line, 1.0, (x, cy - n * step, 0.002), (x, cy + n * step, 0.002), GRID_RGBA)
            self._connector(line, 1.0, (cx - n * step, y, 0.002), (cx + n * step, y, 0.002), GRID_RGBA)

    def _draw_overlay(self, ov: Overlay) -> None:
        mj = self._mj
        G = mj.mjtGeom
        if ov.goal_world is not None:
            self._add(G.mjGEOM_CYLINDER, [ov.goal_radius_m, 0.005, 0], [*ov.goal_world, 0.005], GOAL_RGBA, "goal")
        hits = ov.lidar_hits_world
        if len(hits):
            if self.lidar_beams and ov.lidar_origin_world is not None:
                for h in hits:
                    self._connector(G.mjGEOM_LINE, 1.0, ov.lidar_origin_world, h, BEAM_RGBA)
            for h in hits:
                self._add(G.mjGEOM_BOX, [0.035, 0.035, 0.01], h, LIDAR_RGBA)
        # Detections: a plate at the scan height, wider than a person (its rim shows around the body).
        z_scan = ov.lidar_origin_world[2] if ov.lidar_origin_world is not None else 0.4
        for p, r in zip(ov.detections_world, ov.detection_radius_m, strict=False):
            self._add(G.mjGEOM_CYLINDER, [max(float(r), 0.05) + 0.1, 0.01, 0], [p[0], p[1], z_scan - 0.03],
                      DETECTION_RGBA)
        # Tracks: a translucent halo above the heads with the id and the estimated velocity.
        for tid, p, v, ok in zip(ov.track_ids, ov.track_pos_world, ov.track_vel_world, ov.track_confirmed,
                                 strict=False):
            rgba = TRACK_RGBA if ok else TENTATIVE_RGBA
            self._add(G.mjGEOM_CYLINDER, [0.22, 0.01, 0], [p[0], p[1], self.halo_z_m], rgba, f"#{int(tid)}")
            self._arrow(p, v, rgba, z=self.halo_z_m)
        if ov.robot_pos_world is not None:
            if ov.command_vel_world is not None:
                self._arrow(ov.robot_pos_world, ov.command_vel_world, COMMAND_RGBA, z=0.65, width_m=0.07)
            if ov.achieved_vel_world is not None:  # thinner and above: both show when they agree
                self._arrow(ov.robot_pos_world, ov.achieved_vel_world, ACHIEVED_RGBA, z=0.8, width_m=0.035)

    def render(self, data, overlay: Overlay | None = None) -> np.ndarray:
        """The frame (height, width, 3) uint8, top row first. Reused buffer: copy to keep it."""
        mj = self._mj
        mj.mjv_updateScene(self.model, data, self._opt, self._pert, self.camera, mj.mjtCatBit.mjCAT_ALL, self._scn)
        if self.config.floor == "grid":
            self._draw_grid()
        if overlay is not None:
            self._draw_overlay(overlay)
        mj.mjr_render(self._viewport, self._scn, self._con)
        if overlay is not None:
            if overlay.text_left:
                mj.mjr_overlay(mj.mjtFont.mjFONT_NORMAL, mj.mjtGridPos.mjGRID_TOPLEFT, self._viewport,
                               overlay.text_left, overlay.text_right, self._con)
            mj.mjr_overlay(mj.mjtFont.mjFONT_NORMAL, mj.mjtGridPos.mjGRID_BOTTOMLEFT, self._viewport,
                           "red: command\nblue: achieved", "", self._con)
        mj.mjr_readPixels(self._rgb, None, self._viewport, self._con)
        return self._rgb[::-1]


# -- encoding -------------------------------------------------------------------------------------------------

class Mp4Writer:
    """H.264 MP4 through imageio-ffmpeg, frames streamed to the encoder as they come."""

    def __init__(self, path: Path, width: int, height: int, fps: float, config: VideoConfig):
        import imageio_ffmpeg  # optional heavy import: a video dependency

        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._gen = imageio_ffmpeg.write_frames(
            str(self.path), (width, height), fps=fps, codec="libx264", quality=None, macro_block_size=2,
            ffmpeg_log_level="error",
            output_params=["-preset", config.preset, "-crf", str(config.crf), "-threads", str(config.encoder_threads)],
        )
        self._gen.send(None)
        self.frames = 0

    def write(self, frame: np.ndarray) -> None:
        self._gen.send(np.ascontiguousarray(frame))
        self.frames += 1

    def close(self) -> None:
        if self._gen is not None:
            self._gen.close()
            self._gen = None


# -- loop observer --------------------------------------------------------------------------------------------

def scan_hits_world(scan, pose_world: np.ndarray, stride: int, z_m: float) -> np.ndarray:
    """(n, 3) world points of the valid beams of `scan` (robot frame) seen from `pose_world` (3,)."""
    ranges = np.asarray(scan.ranges, np.float64)
    angles = scan.angle_min + scan.angle_increment * np.arange(len(ranges))
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(ranges) & (ranges >= scan.range_min) & (ranges < scan.range_max)
    idx = np.flatnonzero(ok)[::stride]
    a = angles[idx] + pose_world[2]
    r = ranges[idx]
    return np.stack([pose_world[0] + r * np.cos(a), pose_world[1] + r * np.sin(a), np.full(len(idx), z_m)], axis=1)


class VideoRecorder:
    """Loop observer writing one MP4 of every episode it sees (in order); see the module docstring."""

    def __init__(self, path: Path, config: VideoConfig = VideoConfig()):
        self.path = Path(path)
        self.config = config
        self.renderer: OffscreenRenderer | None = None
        self.writer: Mp4Writer | None = None
        self._world = None
        self._start = None
        self._seen = 0
        self._last_frame = None
        #: Wall-clock spent rendering, drawing overlays and encoding (s), and frames written.
        self.render_s = 0.0
        self.frames = 0

    # The loop calls these three.
    def on_episode_start(self, start) -> None:
        cfg = self.config
        self._world, self._start = start.world, start
        self._seen = 0
        self._lidar_z = None
        if self.renderer is None or self.renderer.model.ngeom != start.world.model.ngeom:
            if self.renderer is not None:
                self.renderer.close()
            self.renderer = OffscreenRenderer(start.world.model, cfg, lidar_beams=cfg.lidar == "beams")
        if self.writer is None:
            fps = cfg.fps or start.config.perception_rate_hz / cfg.every
            self.writer = Mp4Writer(self.path, cfg.width, cfg.height, fps, cfg)
        sc = start.scenario
        if cfg.camera == "top":
            pts = np.vstack([sc.robot_start[None], sc.robot_goal[None], np.asarray(sc.human_start).reshape(-1, 2),
                             np.asarray(sc.human_goal).reshape(-1, 2)])
            centre = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
            half = float(np.max(np.abs(pts - centre))) + cfg.top_margin_m
            self.renderer.aim_top(centre, half)

    def on_frame(self, frame) -> None:
        self._seen += 1
        last = frame.outcome is not None
        if (self._seen - 1) % self.config.every and not last:
            return
        self._draw(frame)

    def on_episode_end(self, record) -> None:
        # Hold the last frame for half a second so the outcome can be read.
        if self._last_frame is not None and self.writer is not None:
            t0 = time.perf_counter()
            fps = self.config.fps or self._start.config.perception_rate_hz / self.config.every
            for _ in range(max(1, round(0.5 * fps))):
                self.writer.write(self._last_frame)
                self.frames += 1
            self.render_s += time.perf_counter() - t0

    def close(self) -> None:
        if self.writer is not None:
            t0 = time.perf_counter()
            self.writer.close()  # waits for the encoder to finish: part of the video's cost
            self.render_s += time.perf_counter() - t0
            self.writer = None
        if self.renderer is not None:
            self.renderer.close()
            self.renderer = None

    def __enter__(self) -> VideoRecorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- drawing ------------------------------------------------------------------------------------------

    def overlay_for(self, frame) -> Overlay:
        cfg, start = self.config, self._start
        sc = start.scenario
        pose = np.asarray(frame.truth.robot_pose_world, np.float64)
        outcome = frame.outcome or "running"
        text_left = "time\npolicy\nepisode\noutcome"
        text_right = (f"{frame.time_s:6.2f} s\n{start.policy_name}\nseed {frame.seed}, #{frame.episode}\n{outcome}")
        ov = Overlay(text_left=text_left, text_right=text_right)
        if not cfg.overlays:
            return ov
        ov.robot_pos_world = pose[:2]
        ov.goal_world = np.asarray(sc.robot_goal, np.float64)
        ov.goal_radius_m = float(sc.robot_radius)
        ov.command_vel_world = np.asarray(frame.command_vel_world, np.float64)
        ov.achieved_vel_world = np.asarray(frame.achieved_vel_world, np.float64)
        if frame.scan is not None and cfg.lidar != "none":
            z = self._lidar_height()
            ov.lidar_origin_world = np.array([pose[0], pose[1], z])
            ov.lidar_hits_world = scan_hits_world(frame.scan, pose, cfg.lidar_stride, z)
        det = frame.detections
        if det is not None and len(det):
            c, s = math.cos(pose[2]), math.sin(pose[2])
            p = np.asarray(det.pos_robot, np.float64)
            ov.detections_world = pose[:2] + np.stack([c * p[:, 0] - s * p[:, 1], s * p[:, 0] + c * p[:, 1]], axis=1)
            ov.detection_radius_m = np.asarray(det.radius, np.float64)
        tr = frame.tracks
        if tr is not None and len(tr):
            ov.track_ids = np.asarray(tr.ids)
            ov.track_pos_world = np.asarray(tr.pos_world, np.float64)
            ov.track_vel_world = np.asarray(tr.vel_world, np.float64)
            ov.track_confirmed = np.asarray(tr.confirmed, bool)
        return ov

    def _lidar_height(self) -> float:
        if self._lidar_z is None:
            self._lidar_z = float(self._start.config.world_config().scene.design.lidar_scan_height_m)
        return self._lidar_z

    def _draw(self, frame) -> None:
        t0 = time.perf_counter()
        r = self.renderer
        if self.config.camera == "chase":
            pose = frame.truth.robot_pose_world
            r.aim_chase(pose[:2], float(pose[2]))
        img = r.render(self._world.data, self.overlay_for(frame))
        self.writer.write(img)
        self._last_frame = img.copy() if frame.outcome is not None else None
        self.frames += 1
        self.render_s += time.perf_counter() - t0


def render_episode(policy, loop_config, *, seed: int, episode: int, out: Path, config: VideoConfig = VideoConfig(),
                   observers=()) -> tuple:
    """Run episode `episode` of `seed` through the closed loop with a VideoRecorder; (record, recorder)."""
    from twin.loop import make_world, run_episode

    world = make_world(loop_config)
    recorder = VideoRecorder(out, config)
    with recorder:
        record = run_episode(world, policy, loop_config, seed=seed, episode=episode,
                             observers=[recorder, *observers])
    return record, recorder
