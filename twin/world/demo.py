"""A drive demo of the twin: the rover heads for its goal through an ORCA crowd (entry point for `twin drive`).

The rover uses a plain go-to-goal command (no avoidance): the demo exercises physics, wheels,
pedestrians and contacts, not a policy. Optionally writes an offscreen MP4 (needs MUJOCO_GL=egl
or osmesa and imageio-ffmpeg).
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np

from twin.contracts import Command
from twin.crowd.scenarios import ScenarioConfig, episode_scenario
from twin.world.scene import SceneConfig
from twin.world.twin_world import TwinWorld, TwinWorldConfig


def go_to_goal(pose_world: np.ndarray, goal_world: np.ndarray, speed_mps: float) -> Command:
    """Holonomic body-frame command toward the goal, slowing inside the last 0.5 m."""
    offset = goal_world - pose_world[:2]
    dist = float(np.linalg.norm(offset))
    v = offset / max(dist, 1e-9) * min(speed_mps, 2.0 * dist)
    c, s = math.cos(pose_world[2]), math.sin(pose_world[2])
    return Command(vx=float(c * v[0] + s * v[1]), vy=float(-s * v[0] + c * v[1]), wz=0.0)


def run_drive(
    wheels: str = "rollers",
    humans: int = 5,
    scenario: str = "circle",
    seconds: float = 15.0,
    seed: int = 0,
    invisible: bool = False,
    speed_mps: float = 0.8,
    video: Path | None = None,
    fps: int = 25,
) -> dict:
    """Drive one episode and return a summary (JSON-serialisable); `video` writes an MP4 there."""
    config = TwinWorldConfig(scene=SceneConfig(wheels=wheels), step_s=0.04, robot_visible=not invisible)
    world = TwinWorld(config)
    # Episode 0 of `seed`: the very scene the kinematic world runs as its episode 0 of that seed.
    sc = episode_scenario(ScenarioConfig(kind=scenario, num_humans=humans), seed, 0)
    out = world.reset(sc, seed=seed)
    frames, renderer, camera = [], None, None
    if video is not None:
        import mujoco  # rendering only

        renderer = mujoco.Renderer(world.model, height=480, width=640)
        camera = mujoco.MjvCamera()
        camera.distance, camera.elevation, camera.azimuth = 9.0, -50.0, 90.0
    contacts, min_clearance, reached = 0, np.inf, None
    every = max(1, round(1.0 / (fps * config.step_s)))
    t0 = time.perf_counter()
    for k in range(round(seconds / config.step_s)):
        out = world.step(go_to_goal(out.truth.robot_pose_world, sc.robot_goal, speed_mps))
        if out.failure is not None:
            break
        contacts += sum(c.kind == "rover_pedestrian" for c in out.contacts)
        if humans:
            gaps = np.linalg.norm(out.truth.human_pos_world - out.truth.robot_pose_world[:2], axis=1)
            min_clearance = min(min_clearance, float(gaps.min()) - sc.robot_radius - float(sc.human_radius.max()))
        if reached is None and np.linalg.norm(out.truth.robot_pose_world[:2] - sc.robot_goal) < sc.robot_radius:
            reached = out.truth.time_s
        if renderer is not None and k % every == 0:
            camera.lookat[:] = [*out.truth.robot_pose_world[:2], 0.5]
            renderer.update_scene(world.data, camera)
            frames.append(renderer.render().copy())
    wall = time.perf_counter() - t0
    summary = {
        "wheels": wheels, "humans": humans, "scenario": scenario, "seed": seed, "robot_visible": not invisible,
        "sim_time_s": out.truth.time_s, "real_time_factor": out.truth.time_s / wall,
        "goal_reached_at_s": reached, "rover_pedestrian_contact_steps": int(contacts),
        "min_clearance_m": None if not np.isfinite(min_clearance) else min_clearance,
        "odometry_error_m": float(np.linalg.norm(out.odometry_pose_world[:2] - out.truth.robot_pose_world[:2])),
        "physics_failure": None if out.failure is None else out.failure.cause,
    }
    if video is not None:
        import imageio.v2 as imageio  # optional heavy import

        Path(video).parent.mkdir(parents=True, exist_ok=True)
        imageio.mimwrite(video, frames, fps=fps)
        summary["video"] = str(video)
        renderer.close()
    return summary


if __name__ == "__main__":
    print(json.dumps(run_drive(), indent=2))
