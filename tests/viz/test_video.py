"""Videos: overlays really drawn (colour counts), scan geometry, MP4 frames, backend errors, render CLI."""

import math

import numpy as np
import pytest
from typer.testing import CliRunner

from twin.contracts import Command, Detections, LaserScan, Tracks
from twin.crowd.scenarios import ScenarioConfig
from twin.loop import EpisodeStart, LoopConfig, LoopFrame
from twin.viz import video
from twin.viz.video import VideoConfig, VideoRecorder, scan_hits_world


def test_config_rejects_unknown_camera_and_odd_sizes():
    with pytest.raises(ValueError, match="unknown camera 'side'"):
        VideoConfig(camera="side")
    with pytest.raises(ValueError, match="width"):
        VideoConfig(width=641)


def _scan(ranges, angle_min=-math.pi / 2, inc=math.pi / 2):
    return LaserScan(stamp=0.0, angle_min=angle_min, angle_increment=inc, time_increment=0.0, scan_time=0.025,
                     range_min=0.1, range_max=20.0, ranges=np.asarray(ranges, np.float32))


def test_scan_hits_are_world_points_of_valid_beams():
    pose = np.array([1.0, 2.0, math.pi / 2])  # facing +y
    hits = scan_hits_world(_scan([1.0, 2.0, np.nan]), pose, stride=1, z_m=0.4)
    # Beam 0 points to the robot's right (-90 deg): world +x; beam 1 straight ahead: world +y; beam 2 dropped.
    np.testing.assert_allclose(hits, [[2.0, 2.0, 0.4], [1.0, 4.0, 0.4]], atol=1e-6)
    assert len(scan_hits_world(_scan([1.0, 2.0, 30.0]), pose, stride=2, z_m=0.0)) == 1


def test_backend_error_names_both(monkeypatch):
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    monkeypatch.setattr(video, "_probe", lambda backend: f"{backend} broken")
    video.select_backend.cache_clear()
    try:
        with pytest.raises(video.GLBackendError) as err:
            video.select_backend()
        msg = str(err.value)
        assert "MUJOCO_GL=egl" in msg and "MUJOCO_GL=osmesa" in msg and "\n" not in msg
    finally:
        video.select_backend.cache_clear()


def _frames(world, sc, config, n, with_perception):
    pose = world.ground_truth().robot_pose_world
    for k in range(n):
        out = world.step(Command(vx=0.5, vy=0.0), 0.025)
        truth = out.truth
        p = truth.robot_pose_world
        extra = {}
        if with_perception:
            extra = dict(
                scan=_scan(np.full(181, 3.0), angle_min=-math.pi / 2, inc=math.pi / 180),
                detections=Detections(stamp=0.0, pos_robot=np.array([[2.0, 0.0]]), radius=np.array([0.3]),
                                      width=np.array([0.5]), num_points=np.array([8]), partial=np.array([False])),
                tracks=Tracks(stamp=0.0, ids=np.array([7]), pos_world=p[None, :2] + [[0.0, 2.0]],
                              vel_world=np.array([[0.5, 0.0]]), cov=np.zeros((1, 4, 4)), confirmed=np.array([True]),
                              age_s=np.array([1.0]), coast_s=np.array([0.0])),
            )
        yield LoopFrame(seed=0, episode=0, tick=k, time_s=truth.time_s, policy_step=k // 10, truth=truth,
                        odometry_pose_world=out.odometry_pose_world, command=Command(vx=0.5, vy=0.0),
                        command_vel_world=np.array([0.5 * math.cos(pose[2]), 0.5 * math.sin(pose[2])]),
                        achieved_vel_world=truth.robot_vel_world[:2].copy(),
                        outcome="timeout" if k == n - 1 else None, **extra)


def _record(tmp_path, name, vconf, with_perception=True, n=6):
    from twin.crowd.scenarios import episode_scenario
    from twin.loop import make_world

    cfg = LoopConfig(scenario=ScenarioConfig(kind="circle", num_humans=2), wheels="fast")
    world = make_world(cfg)
    sc = episode_scenario(cfg.scenario, 0, 0)
    world.reset(sc, seed=0)
    path = tmp_path / f"{name}.mp4"
    rec = VideoRecorder(path, vconf)
    kept = []
    with rec:
        rec.on_episode_start(EpisodeStart(seed=0, episode=0, scenario=sc, config=cfg, policy_name="test", world=world))
        for frame in _frames(world, sc, vconf, n, with_perception):
            before = rec.frames
            rec.on_frame(frame)
            if rec.frames > before:
                kept.append(rec.renderer._rgb[::-1].copy())
        rec.on_episode_end(None)
    return path, rec, kept


def _count(img, colour):
    """Pixels of a hue: lighting scales the overlay colours, so test which channels dominate."""
    r, g, b = (img[..., i].astype(int) for i in range(3))
    mask = {"green": (g > r + 50) & (g > b + 50), "yellow": (r > 140) & (g > 140) & (b < r - 80),
            "magenta": (r > g + 50) & (b > g + 50)}[colour]
    return int(mask.sum())


def test_overlays_are_drawn_and_mp4_holds_every_kept_frame(tmp_path, gl_backend):
    import imageio.v3 as iio

    vconf = VideoConfig(width=320, height=240, every=2)
    path, rec, kept = _record(tmp_path, "on", vconf)
    _, _, plain = _record(tmp_path, "off", VideoConfig(width=320, height=240, every=2, overlays=False))
    assert len(kept) == 4  # frames 0, 2, 4 of 6 and the last (outcome) frame 5
    on, off = kept[-1], plain[-1]
    # Goal (green), LiDAR hits (yellow), track disc (magenta) appear only with overlays.
    for colour in ("green", "yellow", "magenta"):
        assert _count(on, colour) > 20 + _count(off, colour), colour
    frames = iio.imread(path)
    assert frames.shape[1:] == (240, 320, 3)
    # 4 kept frames plus the last one held for half a second at 20 fps.
    assert frames.shape[0] == rec.frames == 4 + 10


def test_chase_camera_follows_the_rover(tmp_path, gl_backend):
    _, rec, kept = _record(tmp_path, "chase", VideoConfig(width=160, height=120, camera="chase", every=1), n=3)
    assert len(kept) == 3 and not np.array_equal(kept[0], kept[-1])


def test_render_cli(tmp_path, gl_backend):
    from twin.cli import app

    runner = CliRunner()
    out = tmp_path / "ep.mp4"
    res = runner.invoke(app, ["render", "--out", str(out), "--policy", "orca", "--wheels", "fast", "--humans", "2",
                              "--width", "160", "--height", "120", "--every", "8", "--device-profile", "zero"])
    assert res.exit_code == 0, res.output
    assert out.stat().st_size > 1000 and "success" in res.output
    for args in (["--camera", "side"], ["--out", "/proc/x.mp4"], ["--out", str(tmp_path / "x.avi")]):
        res = runner.invoke(app, ["render", "--out", str(out), *args])
        assert res.exit_code == 2, (args, res.output)


def test_validate_writes_video_and_rerun_of_every_episode(tmp_path, gl_backend):
    import imageio.v3 as iio
    import rerun.chunk as rc

    from twin.cli import app

    runner = CliRunner()
    mp4, rrd = tmp_path / "val.mp4", tmp_path / "val.rrd"
    res = runner.invoke(app, ["validate", "--policy", "orca", "--episodes", "2", "--wheels", "fast", "--humans", "2",
                              "--device-profile", "zero", "--video", str(mp4), "--rerun", str(rrd), "--no-progress"])
    assert res.exit_code == 0, res.output
    assert iio.improps(mp4).shape[1:] == (480, 640, 3)
    entities = {ch.entity_path.split("/")[1] for ch in rc.RrdReader(str(rrd)).store().stream()}
    assert {"seed0_ep0", "seed0_ep1"} <= entities
    res = runner.invoke(app, ["validate", "--policy", "orca", "--episodes", "1", "--video", "/proc/v.mp4"])
    assert res.exit_code == 2 and "--video" in res.output
