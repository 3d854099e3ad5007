"""Benchmark the LiDAR perception stack: detection and tracking quality against ground truth, and its time per scan.

    python scripts/bench_perception.py --out results/perception/bench_perception.json

Episodes: circle crossing (CrowdNav's 4 m circle) with 5, 10 and 20 ORCA pedestrians, the robot
visible to them and driving to its goal through the crowd with CrowdNav's ORCA robot policy on
the ground-truth state (only the driving sees ground truth; perception sees the scan and the
odometry). Episode ``k`` of ``--seed`` is ``episode_scenario(config, seed, k)``. Each 25 ms
(40 Hz) the LiDAR scans and perception runs: ``detect`` -> ``Tracker.update`` (odometry pose) ->
``estimate_navstate``; ground truth goes only to ``twin.perception.metrics``.

``--look legs`` runs the same episodes (scenarios, seeds, driving) with pedestrians that show the
LiDAR two walking legs instead of the body capsule (``PedestrianConfig(look="legs")``; the physics
is the same) and the detector's legs mode (``DetectorConfig(look="legs")``). The metrics keep their
definitions; a pedestrian's visible fraction is then that of its two legs
(``twin.perception.metrics.visible_fraction_legs``). The figure defaults to ``scan_20_legs.png``.

Timing: medians over all scans of one crowd size, one thread: ``raycast_ms`` (``Lidar.scan``:
ray cast, skew and noise), ``perception_ms`` (detection + tracking + NavState), ``total_ms``
(their per-scan sum); the details file adds the same medians in thread CPU time, which a
loaded machine does not inflate. Writes the JSON of issue 11 to ``--out``, the counts and
settings behind it to ``<out stem>_details.json`` and a figure of one scan to ``--figure``.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np
import typer

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's twin and policies, not an installed copy's

from twin.contracts import Command
from twin.crowd.scenarios import ScenarioConfig, episode_scenario
from twin.geometry import robot_from_world
from twin.loop import body_command
from twin.navstate import build_navstate
from twin.perception.detection import DetectorConfig, detect
from twin.perception.estimate import EstimatorConfig, estimate_navstate
from twin.perception.metrics import MetricsConfig, PerceptionMetrics
from twin.perception.tracking import Tracker, TrackerConfig
from twin.provenance import provenance, write_json
from twin.sensors.lidar import Lidar, LidarConfig, LidarNoise
from twin.sensors.visibility import PedestrianVisibility
from twin.world.pedestrians import PedestrianConfig
from twin.world.scene import SceneConfig
from twin.world.twin_world import TwinWorld, TwinWorldConfig

QUALITY_KEYS = ("recall", "precision", "recall_all", "position_rmse_m", "velocity_rmse_m_s",
                "id_switches_per_100_track_s", "mota")
POLICY_PERIOD_S = 0.25


def _orca_policy():
    from policies.baselines import OrcaPolicy  # the script ties the packages together; twin never imports policies

    return OrcaPolicy()


def orca_command(policy, truth, goal: np.ndarray, radius: float, robot_radius: float) -> Command:
    """The driving policy's action on the ground-truth NavState (humans of `radius`) as a body-frame command
    at the true heading (no yaw hold: wz 0). Only the driving sees ground truth."""
    n = len(truth.human_pos_world)
    state = build_navstate(truth.robot_pose_world[:2], truth.robot_vel_world[:2], goal, truth.human_pos_world,
                           truth.human_vel_world, np.full(n, radius), v_pref=1.0, robot_radius=robot_radius)
    yaw = float(truth.robot_pose_world[2])
    return body_command(np.asarray(policy.act(state)[0], np.float64), yaw, yaw, 0.0)


def run_episode(world: TwinWorld, scenario, lidar_config: LidarConfig, detector: DetectorConfig,
                tracker_config: TrackerConfig, seed: int, seconds: float, policy, snapshot_at: float | None = None):
    """One episode; returns (metrics, raycast and perception wall times, their CPU times, snapshot or None,
    (pedestrian-scans within 8 m fully hidden: no beam on them, pedestrian-scans within 8 m))."""
    step = world.reset(scenario, seed=seed)
    lidar = Lidar(world.model, world.data, lidar_config, rng=np.random.default_rng([seed, 11]))
    n = len(scenario.human_start)
    visibility = PedestrianVisibility(world.model, world.data, lidar, world.config.scene.pedestrians, n)
    radius = world.config.scene.pedestrians.radius_m
    near_m = MetricsConfig().near_m
    hidden = [0, 0]
    tracker = Tracker(tracker_config)
    metrics = PerceptionMetrics(MetricsConfig())
    estimator = EstimatorConfig(max_humans=max(n, 1))
    period = lidar_config.period_s
    scans_per_policy = round(POLICY_PERIOD_S / period)
    command = Command(vx=0.0, vy=0.0)
    t_ray, t_perc, cpu = [], [], []
    snapshot = None
    goal = np.asarray(scenario.robot_goal, dtype=np.float64)
    for k in range(round(seconds / period)):
        truth = step.truth
        if k % scans_per_policy == 0:
            command = orca_command(policy, truth, goal, radius, scenario.robot_radius)
        step = world.step(command, period)
        if step.failure is not None:
            raise RuntimeError(f"physics failure: {step.failure.cause}")
        truth = step.truth
        c0, t0 = time.thread_time(), time.perf_counter()
        scan = lidar.scan()
        c1, t1 = time.thread_time(), time.perf_counter()
        dets = detect(scan, detector)
        tracks = tracker.update(dets, step.odometry_pose_world, truth.time_s, scan)
        estimate_navstate(step.odometry_pose_world, step.odometry_vel_robot, goal, tracks, estimator)
        c2, t2 = time.thread_time(), time.perf_counter()
        t_ray.append(t1 - t0)
        t_perc.append(t2 - t1)
        cpu.append((c1 - c0, c2 - c1))
        # Ground truth, for the metrics only.
        pose = truth.robot_pose_world
        gt_robot = robot_from_world(truth.human_pos_world - pose[:2], pose[2])
        vis = visibility(pose, gt_robot)
        near = np.hypot(gt_robot[:, 0], gt_robot[:, 1]) <= near_m
        hidden[0] += int(np.count_nonzero(near & (vis <= 0.0)))
        hidden[1] += int(np.count_nonzero(near))
        metrics.add(dt_s=period, det_pos_robot=dets.pos_robot, gt_pos_robot=gt_robot, visible_fraction=vis,
                    tracks=tracks, gt_pos_world=truth.human_pos_world, gt_vel_world=truth.human_vel_world,
                    robot_pos_world=pose[:2])
        if snapshot_at is not None and snapshot is None and truth.time_s >= snapshot_at:
            snapshot = {"scan": scan, "detections": dets, "tracks": tracks, "pose_odom": step.odometry_pose_world,
                        "pose_true": pose.copy(), "gt_pos_world": truth.human_pos_world.copy(),
                        "gt_vel_world": truth.human_vel_world.copy(), "visible": vis, "radius": radius,
                        "legs": None if visibility.leg_robot is None else visibility.leg_robot.copy(),
                        "leg_radius": world.config.scene.pedestrians.leg_radius_m}
        if np.linalg.norm(pose[:2] - goal) < scenario.robot_radius:
            break
    return metrics, t_ray, t_perc, cpu, snapshot, tuple(hidden)


def plot_snapshot(snap: dict, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    scan, dets, tracks = snap["scan"], snap["detections"], snap["tracks"]
    angles = scan.angles()
    valid = scan.valid()
    pts = np.stack([scan.ranges * np.cos(angles), scan.ranges * np.sin(angles)], axis=1)[valid]
    pose = snap["pose_true"]
    odom = snap["pose_odom"]
    gt = robot_from_world(snap["gt_pos_world"] - pose[:2], pose[2])
    gt_vel = robot_from_world(snap["gt_vel_world"], pose[2])
    conf = tracks.confirmed
    tr_pos = robot_from_world(tracks.pos_world - odom[:2], odom[2])
    tr_vel = robot_from_world(tracks.vel_world, odom[2])
    fig, ax = plt.subplots(figsize=(8, 8))
    ax.scatter(pts[:, 0], pts[:, 1], s=2, c="k", label="scan points", zorder=3)
    for i, (p, v) in enumerate(zip(gt, snap["visible"], strict=True)):
        ax.add_patch(Circle(p, snap["radius"], fill=False, lw=1.2, ls="-" if v >= 0.5 else ":",
                            color="tab:green", label="ground truth (dotted: < half visible)" if i == 0 else None))
    ax.quiver(gt[:, 0], gt[:, 1], gt_vel[:, 0], gt_vel[:, 1], color="tab:green", angles="xy", scale_units="xy",
              scale=1, width=0.004)
    if snap.get("legs") is not None:  # the legs look: each leg at the scan height
        for i, p in enumerate(snap["legs"].reshape(-1, 2)):
            ax.add_patch(Circle(p, snap["leg_radius"], fill=True, lw=0, color="tab:green", alpha=0.5,
                                label="true legs at the scan height" if i == 0 else None))
    ax.scatter(dets.pos_robot[:, 0], dets.pos_robot[:, 1], marker="x", s=60, c="tab:red", label="detections",
               zorder=4)
    ax.scatter(tr_pos[conf, 0], tr_pos[conf, 1], marker="o", s=30, facecolors="none", edgecolors="tab:blue",
               label="confirmed tracks (arrow: velocity, 1 s)", zorder=5)
    ax.quiver(tr_pos[conf, 0], tr_pos[conf, 1], tr_vel[conf, 0], tr_vel[conf, 1], color="tab:blue", angles="xy",
              scale_units="xy", scale=1, width=0.004)
    for tid, p in zip(tracks.ids[conf], tr_pos[conf], strict=True):
        ax.annotate(str(tid), p, xytext=(4, 4), textcoords="offset points", fontsize=7, color="tab:blue")
    fov = np.linspace(scan.angle_min, scan.angle_max, 50)
    ax.plot(8 * np.cos(fov), 8 * np.sin(fov), color="0.8", lw=0.8, label="8 m (recall radius)")
    ax.plot([0, 8 * np.cos(scan.angle_min)], [0, 8 * np.sin(scan.angle_min)], color="0.8", lw=0.8)
    ax.plot([0, 8 * np.cos(scan.angle_max)], [0, 8 * np.sin(scan.angle_max)], color="0.8", lw=0.8)
    ax.add_patch(Circle((0, 0), 0.3, color="0.3", alpha=0.5))
    ax.set_aspect("equal")
    lim = max(6.0, float(np.abs(gt).max()) + 1.0) if len(gt) else 6.0
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    ax.set_xlabel("robot x (m, forward)")
    ax.set_ylabel("robot y (m, left)")
    ax.set_title(title, fontsize=10)
    ax.legend(loc="lower left", fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(
    out: Path = typer.Option(Path("results/perception/bench_perception.json"), help="JSON of issue 11."),
    humans: list[int] = typer.Option([5, 10, 20], help="Crowd sizes (repeat the option)."),
    episodes: int = typer.Option(4, min=1, help="Episodes per crowd size."),
    seed: int = typer.Option(0, min=0, help="Scenario seed: episode k is episode_scenario(config, seed, k)."),
    seconds: float = typer.Option(14.0, min=0.5, help="Longest simulated time per episode (s)."),
    wheels: str = typer.Option("rollers", help="'rollers' or 'fast'."),
    noise: str = typer.Option("default", help="'default' (LidarNoise()) or 'off'."),
    figure: Path = typer.Option(None, help="Figure of one scan (default results/perception/scan_20.png, "
                                            "scan_20_legs.png with --look legs)."),
    figure_humans: int = typer.Option(20, help="Crowd size of the figure's episode (its first episode)."),
    figure_time_s: float = typer.Option(4.0, help="Simulated time of the figure's scan."),
    look: str = typer.Option("body", help="What the LiDAR sees of a pedestrian: 'body' (capsule) or 'legs'."),
) -> None:
    if wheels not in ("rollers", "fast"):
        raise typer.BadParameter(f"--wheels must be 'rollers' or 'fast', got {wheels!r}")
    if noise not in ("default", "off"):
        raise typer.BadParameter(f"--noise must be 'default' or 'off', got {noise!r}")
    if look not in ("body", "legs"):
        raise typer.BadParameter(f"--look must be 'body' or 'legs', got {look!r}")
    if figure is None:
        figure = Path("results/perception/scan_20.png" if look == "body" else "results/perception/scan_20_legs.png")
    if any(h < 1 or h > 30 for h in humans):
        raise typer.BadParameter(f"--humans must be in 1..30, got {humans}")
    import torch

    torch.set_num_threads(1)
    lidar_config = LidarConfig(noise=LidarNoise() if noise == "default" else LidarNoise.off())
    detector, tracker_config = DetectorConfig(look=look), TrackerConfig()
    pedestrians = PedestrianConfig(look=look)
    policy = _orca_policy()
    quality, timing, details = [], [], []
    from tqdm import tqdm

    for n in humans:
        world = TwinWorld(TwinWorldConfig(scene=SceneConfig(wheels=wheels, pedestrians=pedestrians),
                                          step_s=lidar_config.period_s))
        parts, ray, perc, cpu = [], [], [], []
        hidden = np.zeros(2, np.int64)
        for k in tqdm(range(episodes), desc=f"{n} humans", leave=False):
            scenario = episode_scenario(ScenarioConfig(kind="circle", num_humans=n), seed, k)
            snap_at = figure_time_s if (n == figure_humans and k == 0) else None
            m, r, p, c, snap, hid = run_episode(world, scenario, lidar_config, detector, tracker_config,
                                                seed * 1000 + k, seconds, policy, snap_at)
            hidden += hid
            parts.append(m)
            ray += r
            perc += p
            cpu += c
            if snap is not None:
                s = m.summary()
                looks = "" if look == "body" else ", legs look"
                plot_snapshot(snap, figure, f"{n} pedestrians{looks}, seed {seed} episode {k}, t = {figure_time_s:g} s "
                                            f"(episode recall {s['recall']:.3f}, precision {s['precision']:.3f})")
        summary = PerceptionMetrics.combine(parts).summary()
        quality.append({"humans": n, **{key: round(summary[key], 4) for key in QUALITY_KEYS}})
        ray_ms, perc_ms = 1e3 * np.array(ray), 1e3 * np.array(perc)
        timing.append({"humans": n, "raycast_ms": round(float(np.median(ray_ms)), 4),
                       "perception_ms": round(float(np.median(perc_ms)), 4),
                       "total_ms": round(float(np.median(ray_ms + perc_ms)), 4)})
        details.append({"humans": n, "scans": len(ray), "track_seconds": summary["track_seconds"],
                        "counts": summary["counts"],
                        # Pedestrian-scans within near_m with no beam on the pedestrian (its LiDAR-visible geoms).
                        "fully_hidden_near_fraction": round(float(hidden[0] / max(hidden[1], 1)), 4),
                        "total_ms_p90": round(float(np.percentile(ray_ms + perc_ms, 90)), 4),
                        # CPU time of this thread (immune to being descheduled on a shared machine).
                        "cpu_raycast_ms": round(1e3 * float(np.median([a for a, _ in cpu])), 4),
                        "cpu_perception_ms": round(1e3 * float(np.median([b for _, b in cpu])), 4),
                        "cpu_total_ms": round(1e3 * float(np.median([a + b for a, b in cpu])), 4),
                        "per_episode": [{key: p.summary()[key] for key in QUALITY_KEYS} for p in parts]})
        print(json.dumps(quality[-1]), json.dumps(timing[-1]), flush=True)
    prov = provenance()
    machine = {**prov["machine"], "commit": prov["commit"], "dirty": prov["dirty"],
               "command": "python " + " ".join(sys.argv)}
    write_json(out, {"quality": quality, "timing": timing, "machine": machine})
    write_json(out.with_name(out.stem + "_details.json"), {
        "episodes": episodes, "seed": seed, "seconds": seconds, "wheels": wheels, "noise": noise, "look": look,
        "pedestrians": repr(pedestrians),
        "lidar": repr(lidar_config), "detector": repr(detector), "tracker": repr(tracker_config),
        "metrics": repr(MetricsConfig()), "per_size": details,
    })
    print(f"wrote {out} and {figure}")


if __name__ == "__main__":
    typer.run(main)
