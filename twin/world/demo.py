"""`twin drive`: one closed-loop episode of the twin with a simple policy, optionally filmed.

There is one loop (``twin.loop``): a drive is a one-episode validation run whose time limit is the
requested duration, by default with the ``straight`` policy (straight at the goal, no avoidance)
and no latency, so it exercises physics, wheels, pedestrians and contacts rather than a policy.
``--video`` films it with the users' tools renderer, ``twin.viz.video.VideoRecorder`` (a loop
observer; chase camera, overlays), which needs an offscreen GL backend and imageio-ffmpeg.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from twin.contracts import Command
from twin.crowd.scenarios import ScenarioConfig
from twin.latency import LatencyModel
from twin.loop import EpisodeStart, LoopConfig, LoopFrame, make_world, run_episode


def go_to_goal(pose_world: np.ndarray, goal_world: np.ndarray, speed_mps: float) -> Command:
    """Holonomic body-frame command toward the goal, slowing inside the last 0.5 m (scripted drives, tuning)."""
    offset = goal_world - pose_world[:2]
    dist = float(np.linalg.norm(offset))
    v = offset / max(dist, 1e-9) * min(speed_mps, 2.0 * dist)
    c, s = math.cos(pose_world[2]), math.sin(pose_world[2])
    return Command(vx=float(c * v[0] + s * v[1]), vy=float(-s * v[0] + c * v[1]), wz=0.0)


class _DriveLog:
    """Loop observer collecting what the drive summary reports."""

    def __init__(self, goal_radius_m: float) -> None:
        self.goal_radius_m = goal_radius_m
        self.reached: float | None = None
        self.contact_ticks = 0

    def on_episode_start(self, start: EpisodeStart) -> None:
        self.goal = np.asarray(start.scenario.robot_goal)

    def on_frame(self, frame: LoopFrame) -> None:
        if self.reached is None and np.linalg.norm(frame.truth.robot_pose_world[:2] - self.goal) < self.goal_radius_m:
            self.reached = frame.truth.time_s


def run_drive(
    policy=None,
    wheels: str = "rollers",
    humans: int = 5,
    scenario: str = "circle",
    seconds: float = 15.0,
    seed: int = 0,
    invisible: bool = False,
    video: Path | None = None,
    fps: int = 25,
    latency: LatencyModel | None = None,
) -> dict:
    """Drive episode 0 of `seed` for at most `seconds` through the loop; returns a JSON-serialisable summary.

    `policy` defaults to straight-at-the-goal (a Policy object; the CLI builds it by name). The episode
    ends at its first outcome (goal, collision) or after `seconds` rounded up to a policy step.
    """
    if policy is None:
        policy = _Straight()
    base = LoopConfig()
    # The rules' timeout step still runs (CrowdNav): a limit one policy period early ends at `seconds`.
    limit = max(float(seconds) - base.policy_period_s, 1e-6)
    config = LoopConfig(
        scenario=ScenarioConfig(kind=scenario, num_humans=humans), robot_visible=not invisible, wheels=wheels,
        latency=latency or LatencyModel(profile="zero"),
        rules=replace(base.rules, time_limit_s=limit, timeout_margin_s=0.0),
    )
    world = make_world(config)
    log = _DriveLog(config.scenario.robot_radius_m)
    recorder = None
    if video is not None:
        from twin.viz.video import VideoConfig, VideoRecorder  # optional heavy import

        recorder = VideoRecorder(Path(video), VideoConfig(camera="chase", fps=float(fps),
                                                          every=max(1, round(config.perception_rate_hz / fps))))
    t0 = time.perf_counter()
    try:
        rec = run_episode(world, policy, config, seed=seed, episode=0,
                          observers=[log] + ([recorder] if recorder is not None else []))
    finally:
        if recorder is not None:
            recorder.close()
    wall = time.perf_counter() - t0
    outcome = ("success" if rec.success else "collision" if rec.collision else "timeout" if rec.timeout
               else "physics_failure" if rec.physics_failure else "unknown")
    summary = {
        "policy": getattr(policy, "name", "policy"), "wheels": wheels, "humans": humans, "scenario": scenario,
        "seed": seed, "robot_visible": not invisible, "outcome": outcome,
        "sim_time_s": rec.duration_s, "real_time_factor": rec.duration_s / wall,
        "goal_reached_at_s": log.reached, "time_to_goal_s": None if not rec.success else rec.time_to_goal_s,
        "rover_pedestrian_contact_s": rec.contact_time_s,
        "min_clearance_m": rec.min_distance_m if np.isfinite(rec.min_distance_m) else None,
        "path_length_m": rec.path_length_m, "velocity_tracking_rmse_m_s": rec.velocity_tracking_rmse_m_s,
        "odometry_error_m": rec.odometry_error_m, "physics_failure": rec.physics_failure or None,
    }
    if video is not None:
        summary["video"] = str(video)
    return summary


class _Straight:
    """Straight at the goal at v_pref (the same as policies.baselines.StraightPolicy; twin cannot import policies)."""

    name = "straight"
    nfe = 0

    def act(self, state, *, generator=None, noise=None) -> np.ndarray:
        from twin.geometry import world_from_goal

        vel_goal = np.stack([state.v_pref, np.zeros_like(state.v_pref)], axis=1).astype(np.float64)
        return world_from_goal(vel_goal, state.goal_heading)


if __name__ == "__main__":
    print(json.dumps(run_drive(), indent=2))
