"""Record the perception benchmark's scans once, then replay them through detection, tracking and the metrics.

    python scripts/perception_replay.py record --seed 1 --episodes 8 --humans 10 --humans 20 --dir runs/replay
    python scripts/perception_replay.py replay --seed 1 --humans 20 --dir runs/replay [--events]

``record`` runs the episodes of ``scripts/bench_perception.py`` (same scenarios, LiDAR seeds and ORCA
driving on ground truth, so the scans do not depend on the tracker) and stores per scan the ranges,
stamp, odometry pose, true pose, the pedestrians' true positions and velocities and their visible
fractions. ``replay`` feeds them to ``detect`` -> ``Tracker.update`` -> ``PerceptionMetrics``: the same
numbers as the benchmark, in a few seconds per crowd size instead of minutes, which is how tracker
changes are measured on the development seeds. ``--events`` prints each identity switch (time,
pedestrian, old and new id, the distance from the pedestrian to the old track's last position and the
pedestrian's visible fraction over the preceding 2 s), to look at the data before building.
``--set name=value`` overrides a ``TrackerConfig`` field. ``--look legs`` (both commands) records
pedestrians in the legs look and replays them through the detector's legs mode
(``scripts/bench_perception.py --look legs``); its files are named ``legs_<noise>_s<seed>_h<N>_e<k>.npz``,
next to the body look's ``<noise>_s<seed>_h<N>_e<k>.npz``.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import typer

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's twin and policies, not an installed copy's
sys.path.insert(0, str(ROOT / "scripts"))  # bench_perception

from twin.contracts import Command, LaserScan  # noqa: E402
from twin.crowd.scenarios import ScenarioConfig, episode_scenario  # noqa: E402
from twin.geometry import robot_from_world  # noqa: E402
from twin.perception.detection import DetectorConfig, detect  # noqa: E402
from twin.perception.metrics import MetricsConfig, PerceptionMetrics  # noqa: E402
from twin.perception.tracking import Tracker, TrackerConfig  # noqa: E402
from twin.validation import config_from_overrides  # noqa: E402

app = typer.Typer(add_completion=False)
QUALITY_KEYS = ("recall", "precision", "recall_all", "position_rmse_m", "velocity_rmse_m_s",
                "id_switches_per_100_track_s", "mota")


def _path(root: Path, seed: int, humans: int, k: int, noise: str, look: str = "body") -> Path:
    return root / f"{'' if look == 'body' else look + '_'}{noise}_s{seed}_h{humans}_e{k}.npz"


def _check_look(look: str) -> str:
    if look not in ("body", "legs"):
        raise typer.BadParameter(f"--look must be 'body' or 'legs', got {look!r}")
    return look


@app.command()
def record(dir: Path = typer.Option(Path("runs/replay")), humans: list[int] = typer.Option([5, 10, 20]),
           episodes: int = typer.Option(4), seed: int = typer.Option(0), seconds: float = typer.Option(14.0),
           noise: str = typer.Option("default"), look: str = typer.Option("body", help="'body' or 'legs'.")) -> None:
    _check_look(look)
    import torch
    from bench_perception import POLICY_PERIOD_S, _orca_policy, orca_command

    from twin.sensors.lidar import Lidar, LidarConfig, LidarNoise
    from twin.sensors.visibility import PedestrianVisibility
    from twin.world.pedestrians import PedestrianConfig
    from twin.world.scene import SceneConfig
    from twin.world.twin_world import TwinWorld, TwinWorldConfig

    torch.set_num_threads(1)
    lidar_config = LidarConfig(noise=LidarNoise() if noise == "default" else LidarNoise.off())
    policy = _orca_policy()
    dir.mkdir(parents=True, exist_ok=True)
    for n in humans:
        scene = SceneConfig(wheels="rollers", pedestrians=PedestrianConfig(look=look))
        world = TwinWorld(TwinWorldConfig(scene=scene, step_s=lidar_config.period_s))
        for k in range(episodes):
            scenario = episode_scenario(ScenarioConfig(kind="circle", num_humans=n), seed, k)
            ep_seed = seed * 1000 + k
            step = world.reset(scenario, seed=ep_seed)
            lidar = Lidar(world.model, world.data, lidar_config, rng=np.random.default_rng([ep_seed, 11]))
            visibility = PedestrianVisibility(world.model, world.data, lidar, world.config.scene.pedestrians, n)
            radius = world.config.scene.pedestrians.radius_m
            period = lidar_config.period_s
            per_policy = round(POLICY_PERIOD_S / period)
            goal = np.asarray(scenario.robot_goal, np.float64)
            command = Command(vx=0.0, vy=0.0)
            rec = {key: [] for key in ("ranges", "stamp", "time", "odom", "pose", "gt_pos", "gt_vel", "vis")}
            meta = None
            for i in range(round(seconds / period)):
                truth = step.truth
                if i % per_policy == 0:
                    command = orca_command(policy, truth, goal, radius, scenario.robot_radius)
                step = world.step(command, period)
                truth = step.truth
                scan = lidar.scan()
                if meta is None:
                    meta = dict(angle_min=scan.angle_min, angle_increment=scan.angle_increment,
                                time_increment=scan.time_increment, scan_time=scan.scan_time,
                                range_min=scan.range_min, range_max=scan.range_max, radius=radius, period=period)
                pose = truth.robot_pose_world
                gt_robot = robot_from_world(truth.human_pos_world - pose[:2], pose[2])
                rec["ranges"].append(np.asarray(scan.ranges, np.float32))
                rec["stamp"].append(scan.stamp)
                rec["time"].append(truth.time_s)
                rec["odom"].append(np.asarray(step.odometry_pose_world, np.float64))
                rec["pose"].append(pose.copy())
                rec["gt_pos"].append(truth.human_pos_world.copy())
                rec["gt_vel"].append(truth.human_vel_world.copy())
                rec["vis"].append(visibility(pose, gt_robot))
                if np.linalg.norm(pose[:2] - goal) < scenario.robot_radius:
                    break
            np.savez_compressed(_path(dir, seed, n, k, noise, look), meta=json.dumps(meta),
                                **{key: np.asarray(v) for key, v in rec.items()})
            print(f"recorded seed {seed} humans {n} episode {k}: {len(rec['time'])} scans", flush=True)


def _config(overrides: list[str]) -> TrackerConfig:
    try:
        return config_from_overrides(TrackerConfig, overrides, "tracker")[0]
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint="--set") from exc


def replay_episode(path: Path, tracker_config: TrackerConfig, events: list | None = None,
                   detector: DetectorConfig = DetectorConfig(), tracker_factory=Tracker,
                   before_update=None) -> PerceptionMetrics:
    """Detection, tracking and metrics over one recorded episode; identity switches appended to `events`.

    `tracker_factory(config)` builds the tracker; `before_update(tracker, gt_pos, gt_vel, metrics)`, when
    given, is called before each update (``scripts/perception_oracle.py`` hands ground truth to its oracles).
    """
    data = np.load(path)
    meta = json.loads(str(data["meta"]))
    tracker = tracker_factory(tracker_config)
    metrics = PerceptionMetrics(MetricsConfig())
    vis_hist: list[np.ndarray] = []
    last_pos: dict[int, np.ndarray] = {}
    owner: dict[int, set] = {}  # track id -> pedestrians it has been matched to
    for i in range(len(data["time"])):
        scan = LaserScan(stamp=float(data["stamp"][i]), angle_min=meta["angle_min"],
                         angle_increment=meta["angle_increment"], time_increment=meta["time_increment"],
                         scan_time=meta["scan_time"], range_min=meta["range_min"], range_max=meta["range_max"],
                         ranges=data["ranges"][i])
        dets = detect(scan, detector)
        if before_update is not None:
            before_update(tracker, data["gt_pos"][i], data["gt_vel"][i], metrics)
        tracks = tracker.update(dets, data["odom"][i], float(data["time"][i]), scan)
        pose = data["pose"][i]
        gt_pos = data["gt_pos"][i]
        gt_robot = robot_from_world(gt_pos - pose[:2], pose[2])
        before = metrics.counts["id_switches"]
        last_id = dict(metrics._last_id)
        metrics.add(dt_s=meta["period"], det_pos_robot=dets.pos_robot, gt_pos_robot=gt_robot,
                    visible_fraction=data["vis"][i], tracks=tracks, gt_pos_world=gt_pos,
                    gt_vel_world=data["gt_vel"][i], robot_pos_world=pose[:2])
        vis_hist.append(data["vis"][i])
        if events is not None and metrics.counts["id_switches"] > before:
            for g, tid in metrics._last_id.items():
                old = last_id.get(g)
                if old is not None and old != tid:
                    hist = np.array([v[g] for v in vis_hist[-80:]])
                    d_old = float(np.linalg.norm(gt_pos[g] - last_pos[old])) if old in last_pos else float("nan")
                    alive = old in tracks.ids.tolist()
                    rows = np.flatnonzero(tracker._ids == old)
                    d_int = float(np.linalg.norm(gt_pos[g] - tracker._x[rows[0], 0:2])) if rows.size else float("nan")
                    coast = float(data["time"][i] - tracker._last_hit[rows[0]]) if rows.size else float("nan")
                    new_row = np.flatnonzero(tracker._ids == tid)
                    new_age = float(data["time"][i] - tracker._born[new_row[0]]) if new_row.size else float("nan")
                    others = sorted(owner.get(tid, set()) - {g})
                    events.append(dict(file=path.name, t=float(data["time"][i]), ped=g, old=old, new=tid,
                                       d_old=d_old, old_reported=alive, old_internal=bool(rows.size),
                                       d_old_internal=d_int, old_coast_s=coast, new_age_s=new_age,
                                       new_had_peds=others,
                                       range=float(np.hypot(*gt_robot[g])),
                                       vis_now=float(data["vis"][i][g]),
                                       hidden_s=float((hist < 0.05).sum() * meta["period"]),
                                       vis_hist="".join("#" if v >= 0.5 else ("+" if v >= 0.05 else ".")
                                                        for v in hist[::4])))
        for tid, p in zip(tracks.ids.tolist(), tracks.pos_world, strict=True):
            last_pos[tid] = p.copy()
        for g, tid in metrics._prev_pairs.items():
            owner.setdefault(tid, set()).add(g)
    return metrics


@app.command()
def replay(dir: Path = typer.Option(Path("runs/replay")), humans: list[int] = typer.Option([10, 20]),
           episodes: int = typer.Option(8), seed: list[int] = typer.Option([1, 2]),
           noise: str = typer.Option("default"), events: bool = typer.Option(False),
           set: list[str] = typer.Option([], help="TrackerConfig overrides name=value"),
           look: str = typer.Option("body", help="'body' or 'legs' (the recording's look and the detector's mode).")
           ) -> None:
    _check_look(look)
    cfg = _config(set)
    detector = DetectorConfig(look=look)
    out = []
    for n in humans:
        parts, ev = [], []
        for s in seed:
            for k in range(episodes):
                p = _path(dir, s, n, k, noise, look)
                if p.exists():
                    parts.append(replay_episode(p, cfg, ev if events else None, detector))
        summ = PerceptionMetrics.combine(parts).summary()
        row = {"humans": n, "episodes": len(parts), **{key: round(summ[key], 4) for key in QUALITY_KEYS},
               "switches": summ["counts"]["id_switches"], "track_s": round(summ["track_seconds"], 1)}
        out.append(row)
        for e in ev:
            print(json.dumps(e))
        print(json.dumps(row), flush=True)


if __name__ == "__main__":
    app()
