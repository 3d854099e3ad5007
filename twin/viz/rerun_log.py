"""Rerun recording (.rrd) of closed-loop episodes, as a loop observer, on the simulation timeline.

Entity layout, per episode ``seed{S}_ep{K}`` (so several episodes share one file without their
timelines colliding); world frame z up, robot frame x forward:

=========================================  =====================================================
entity                                     what
=========================================  =====================================================
``{ep}/world/rover``                       Transform3D: the rover's true pose, every frame
``{ep}/world/rover/mesh/{part}``           static Mesh3D of the rover's parts, loaded from the
                                           trimesh assets (assets/rover/assets/*.stl) and placed
                                           as in the compiled MuJoCo model (robot frame)
``{ep}/world/rover/lidar/scan``            Points3D: the scan's valid returns, sensor frame
``{ep}/world/rover/lidar/detections``      Points3D: detected people (radius = fitted radius)
``{ep}/world/tracks``                      Points3D with labels ``#id`` and class ids = track ids;
``{ep}/world/tracks/velocity``             Arrows3D: the tracks' estimated velocities
``{ep}/world/humans``                      Points3D: true pedestrian positions
``{ep}/world/goal``                        Points3D: the goal (logged at the first frame)
``{ep}/world/odometry``                    Points3D: the rover's own pose estimate
``{ep}/world/velocity/command|achieved``   Arrows3D from the rover, world frame, m/s
``{ep}/metrics/command_speed_m_s`` ...     Scalars: command and achieved speed, velocity error
``{ep}/metrics/latency_s``                 Scalars: action latency, when an action is issued
``{ep}/metrics/reward``                    Scalars: per-policy-step reward (eq. 1)
``{ep}/events``                            TextLog: the outcome
=========================================  =====================================================

Timelines: ``sim_time`` (a duration, s) and ``tick`` (the 40 Hz perception tick).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

MESH_PARTS: tuple[str, ...] = ("chassis", "mast", "lidar", "wheel_hub")


def _quat_to_mat(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def rover_mesh_placements(model, data, asset_dir: Path | None = None) -> list[dict]:
    """The rover's mesh geoms as (name, file vertices, faces, rotation (3, 3), translation (3,)) in the
    chassis (robot) frame: MuJoCo recentres mesh assets on compilation (mesh_pos, mesh_quat), so the
    file's vertices map to the robot frame through the geom pose and that recentring."""
    import mujoco
    import trimesh

    from twin.world.rover_model import MESH_DIR
    from twin.world.scene import ROVER_PREFIX

    asset_dir = MESH_DIR if asset_dir is None else Path(asset_dir)
    chassis = model.body(f"{ROVER_PREFIX}chassis").id
    body_R = data.xmat[chassis].reshape(3, 3)
    body_p = data.xpos[chassis]
    loaded = {}
    out = []
    for g in range(model.ngeom):
        if model.geom_type[g] != mujoco.mjtGeom.mjGEOM_MESH:
            continue
        name = model.geom(g).name
        mesh_id = int(model.geom_dataid[g])
        mesh_name = model.mesh(mesh_id).name.removeprefix(ROVER_PREFIX)
        if mesh_name not in MESH_PARTS or not name.startswith(ROVER_PREFIX):
            continue
        if mesh_name not in loaded:
            tm = trimesh.load(asset_dir / f"{mesh_name}.stl", force="mesh")
            loaded[mesh_name] = (np.asarray(tm.vertices, np.float32), np.asarray(tm.faces, np.uint32))
        verts, faces = loaded[mesh_name]
        G = data.geom_xmat[g].reshape(3, 3)
        R_mesh = _quat_to_mat(model.mesh_quat[mesh_id])
        # world = geom_pos + G (R_mesh^T (v - mesh_pos)); then into the chassis frame.
        rot_world = G @ R_mesh.T
        trans_world = data.geom_xpos[g] - rot_world @ model.mesh_pos[mesh_id]
        out.append({
            "name": name.removeprefix(ROVER_PREFIX), "part": mesh_name, "vertices": verts, "faces": faces,
            "rotation": body_R.T @ rot_world, "translation": body_R.T @ (trans_world - body_p),
            "rgba": np.asarray(model.mat_rgba[model.geom_matid[g]] if model.geom_matid[g] >= 0
                               else model.geom_rgba[g], np.float32),
        })
    return out


class RerunRecorder:
    """Loop observer writing a rerun .rrd file (see the module docstring for the entities)."""

    def __init__(self, path: Path, *, application_id: str = "crowdtwin", lidar_stride: int = 1):
        import rerun as rr  # optional heavy import

        if lidar_stride < 1:
            raise ValueError(f"RerunRecorder: lidar_stride must be >= 1, got {lidar_stride!r}")
        self._rr = rr
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.lidar_stride = lidar_stride
        self.stream = rr.RecordingStream(application_id, recording_id=f"{application_id}:{self.path.stem}")
        self.stream.save(str(self.path))
        self._ep = None
        self._start = None
        self._first = True
        self.frames = 0

    # -- loop hooks ---------------------------------------------------------------------------------------

    def on_episode_start(self, start) -> None:
        rr, s = self._rr, self.stream
        self._start = start
        self._ep = f"seed{start.seed}_ep{start.episode}"
        self._first = True
        world = start.world
        s.log(f"{self._ep}/world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        for m in rover_mesh_placements(world.model, world.data):
            s.log(f"{self._ep}/world/rover/mesh/{m['name']}",
                  rr.Transform3D(translation=m["translation"], mat3x3=m["rotation"]), static=True)
            s.log(f"{self._ep}/world/rover/mesh/{m['name']}",
                  rr.Mesh3D(vertex_positions=m["vertices"], triangle_indices=m["faces"],
                            albedo_factor=m["rgba"]), static=True)
        z = float(start.config.world_config().scene.design.lidar_scan_height_m)
        s.log(f"{self._ep}/world/rover/lidar", rr.Transform3D(translation=[0.0, 0.0, z]), static=True)
        self._lidar_z = z

    def on_frame(self, frame) -> None:
        rr, s, ep = self._rr, self.stream, self._ep
        s.set_time("sim_time", duration=float(frame.time_s))
        s.set_time("tick", sequence=int(frame.tick))
        truth = frame.truth
        x, y, yaw = (float(v) for v in truth.robot_pose_world)
        s.log(f"{ep}/world/rover", rr.Transform3D(translation=[x, y, 0.0],
                                                  rotation=rr.RotationAxisAngle(axis=[0, 0, 1], radians=yaw)))
        if self._first:
            sc = self._start.scenario
            s.log(f"{ep}/world/goal", rr.Points3D([[*np.asarray(sc.robot_goal, float), 0.0]],
                                                  radii=[float(sc.robot_radius)], colors=[[40, 220, 70]],
                                                  labels=["goal"]))
            self._first = False
        humans = np.asarray(truth.human_pos_world, np.float64).reshape(-1, 2)
        if len(humans):
            s.log(f"{ep}/world/humans", rr.Points3D(np.c_[humans, np.full(len(humans), 0.9)],
                                                    radii=np.asarray(self._start.scenario.human_radius, float),
                                                    colors=[[240, 150, 40]]))
        odo = np.asarray(frame.odometry_pose_world, np.float64)
        s.log(f"{ep}/world/odometry", rr.Points3D([[odo[0], odo[1], 0.05]], radii=[0.05], colors=[[200, 200, 200]]))
        base = [[x, y, 0.7]]
        cmd = np.asarray(frame.command_vel_world, np.float64)
        ach = np.asarray(frame.achieved_vel_world, np.float64)
        s.log(f"{ep}/world/velocity/command", rr.Arrows3D(origins=base, vectors=[[cmd[0], cmd[1], 0.0]],
                                                          colors=[[230, 40, 25]]))
        s.log(f"{ep}/world/velocity/achieved", rr.Arrows3D(origins=base, vectors=[[ach[0], ach[1], 0.0]],
                                                           colors=[[25, 115, 240]]))
        s.log(f"{ep}/metrics/command_speed_m_s", rr.Scalars(float(np.hypot(*cmd))))
        s.log(f"{ep}/metrics/achieved_speed_m_s", rr.Scalars(float(np.hypot(*ach))))
        s.log(f"{ep}/metrics/velocity_error_m_s", rr.Scalars(float(np.hypot(*(ach - cmd)))))
        if frame.action_issued and frame.latency_s is not None:
            s.log(f"{ep}/metrics/latency_s", rr.Scalars(float(frame.latency_s)))
        if frame.reward is not None:
            s.log(f"{ep}/metrics/reward", rr.Scalars(float(frame.reward)))
        if frame.scan is not None:
            r = np.asarray(frame.scan.ranges, np.float64)
            a = frame.scan.angle_min + frame.scan.angle_increment * np.arange(len(r))
            with np.errstate(invalid="ignore"):
                ok = np.isfinite(r) & (r >= frame.scan.range_min) & (r < frame.scan.range_max)
            idx = np.flatnonzero(ok)[:: self.lidar_stride]
            pts = np.c_[r[idx] * np.cos(a[idx]), r[idx] * np.sin(a[idx]), np.zeros(len(idx))]
            s.log(f"{ep}/world/rover/lidar/scan", rr.Points3D(pts, radii=[0.02], colors=[[255, 240, 50]]))
        det = frame.detections
        if det is not None:
            p = np.asarray(det.pos_robot, np.float64).reshape(-1, 2)
            s.log(f"{ep}/world/rover/lidar/detections",
                  rr.Points3D(np.c_[p, np.zeros(len(p))], radii=np.asarray(det.radius, float).reshape(-1),
                              colors=[[50, 240, 240]]))
        tr = frame.tracks
        if tr is not None:
            ids = np.asarray(tr.ids, np.int64).reshape(-1)
            pos = np.asarray(tr.pos_world, np.float64).reshape(-1, 2)
            vel = np.asarray(tr.vel_world, np.float64).reshape(-1, 2)
            s.log(f"{ep}/world/tracks", rr.Points3D(np.c_[pos, np.full(len(pos), 1.85)], radii=[0.2],
                                                    labels=[f"#{int(i)}" for i in ids],
                                                    class_ids=ids.astype(np.uint16)))
            s.log(f"{ep}/world/tracks/velocity", rr.Arrows3D(origins=np.c_[pos, np.full(len(pos), 1.85)],
                                                             vectors=np.c_[vel, np.zeros(len(vel))]))
        if frame.outcome is not None:
            s.log(f"{ep}/events", rr.TextLog(f"outcome: {frame.outcome} at {frame.time_s:.2f} s"))
        self.frames += 1

    def on_episode_end(self, record) -> None:
        rr = self._rr
        ret = getattr(record, "discounted_return", math.nan)
        self.stream.log(f"{self._ep}/events", rr.TextLog(
            f"episode end: success={getattr(record, 'success', None)} return={ret:.3f}"))

    def close(self) -> None:
        if self.stream is not None:
            self.stream.flush()
            self.stream.disconnect()
            self.stream = None

    def __enter__(self) -> RerunRecorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
