"""`twin render`'s options up to the episode: the LoopConfig it renders (no GL needed: the renderer is stubbed)."""

from __future__ import annotations

from types import SimpleNamespace

import pytest
from typer.testing import CliRunner

from twin.cli import app

FAST = ["--policy", "orca", "--wheels", "fast", "--humans", "2", "--device-profile", "zero"]


@pytest.fixture
def rendered(monkeypatch):
    """The LoopConfigs `twin render` hands to the renderer (which only records them)."""
    import twin.viz.video as video

    configs = []

    def fake_render(policy, loop_config, *, seed, episode, out, config, observers):
        configs.append(loop_config)
        record = SimpleNamespace(success=True, collision=False, timeout=False, physics_failure=None, duration_s=1.0)
        return record, SimpleNamespace(frames=1, render_s=0.1)

    monkeypatch.setattr(video, "render_episode", fake_render)
    monkeypatch.setattr(video, "select_backend", lambda: "stub")
    return configs


def _render(tmp_path, *args):
    return CliRunner().invoke(app, ["render", "--out", str(tmp_path / "ep.mp4"), *FAST, *args])


def test_tracker_override_reaches_the_rendered_loops_tracker(tmp_path, rendered):
    from twin.loop import make_estimator

    res = _render(tmp_path, "--perception", "lidar", "--tracker", "report_occluded_s=2", "--tracker", "gate_m=0.5")
    assert res.exit_code == 0, res.output
    (cfg,) = rendered
    tracker = make_estimator(cfg).tracker.config
    assert tracker.report_occluded_s == 2.0 and tracker.gate_m == 0.5 and tracker.confirm_hits == 3


@pytest.mark.parametrize("args, hint", [
    (["--perception", "lidar", "--tracker", "no_such_field=1"], "unknown tracker setting"),
    (["--perception", "lidar", "--tracker", "gate_m"], "takes NAME=VALUE"),
    (["--perception", "lidar", "--tracker", "gate_m=-1"], "TrackerConfig.gate_m must be"),
    (["--tracker", "gate_m=0.5"], "--perception lidar only"),  # render's default perception is ground truth
])
def test_bad_tracker_option_is_a_tracker_error(tmp_path, rendered, args, hint):
    res = _render(tmp_path, *args)
    assert res.exit_code == 2 and "--tracker" in res.output and hint in res.output, res.output
    assert not rendered


def _geom_names(cfg) -> set[str]:
    import mujoco

    from twin.world.scene import compile_scene

    model = compile_scene(cfg.world_config().scene)
    return {mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, i) or "" for i in range(model.ngeom)}


WALLS = {"wall_north", "wall_south", "wall_east", "wall_west"}


def test_arena_walls_renders_a_walled_scene_that_localises(tmp_path, rendered):
    assert _render(tmp_path, "--perception", "lidar", "--arena", "walls", "--arena-half-size", "7").exit_code == 0
    assert _render(tmp_path, "--perception", "lidar", "--arena", "walls", "--no-localization").exit_code == 0
    assert _render(tmp_path, "--perception", "lidar").exit_code == 0
    walled, raw, open_floor = rendered
    assert walled.arena.walls and walled.arena.half_size_m == 7.0 and walled.localizing
    assert raw.arena.half_size_m == 10.0 and not raw.localizing  # validate's default half size, odometry only
    assert not open_floor.arena.walls
    assert WALLS <= _geom_names(walled)
    assert not WALLS & _geom_names(open_floor)


@pytest.mark.parametrize("args, hint", [
    (["--arena", "moat"], "'moat' is not one of open, walls"),
    (["--arena", "walls", "--arena-half-size", "3"], "--arena-half-size"),  # inside the circle's starts
    (["--arena", "walls", "--arena-half-size", "-1"], "--arena-half-size"),
    (["--arena", "walls", "--arena-half-size", "nan"], "--arena-half-size"),
])
def test_bad_arena_is_a_one_line_error(tmp_path, rendered, args, hint):
    res = _render(tmp_path, *args)
    assert res.exit_code == 2 and hint in res.output and "Traceback" not in res.output, res.output
    assert not rendered


def test_pedestrian_look_legs_renders_a_scene_with_legs(tmp_path, rendered):
    from dataclasses import replace

    from twin.loop import make_estimator

    assert _render(tmp_path, "--perception", "lidar", "--pedestrian-look", "legs").exit_code == 0
    assert _render(tmp_path, "--pedestrian-look", "legs").exit_code == 0  # ground truth: the video still shows legs
    assert _render(tmp_path, "--perception", "lidar").exit_code == 0
    lidar_legs, truth_legs, body = rendered
    assert lidar_legs.pedestrian_look == truth_legs.pedestrian_look == "legs" and body.pedestrian_look == "body"
    assert make_estimator(lidar_legs).detector_config.look == "legs"
    assert make_estimator(body).detector_config.look == "body"
    import mujoco

    from twin.world.scene import compile_scene

    def leg_geoms(cfg) -> set[str]:  # the scene of the rendered crowd size (TwinWorld compiles one per size)
        model = compile_scene(replace(cfg.world_config().scene, num_pedestrians=cfg.scenario.num_humans))
        names = {mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, i) or "" for i in range(model.ngeom)}
        return {n for n in names if "_leg_" in n}

    assert leg_geoms(lidar_legs) == {f"pedestrian_{i:02d}_leg_{side}_geom" for i in range(2)
                                     for side in ("left", "right")}
    assert not leg_geoms(body)


def test_bad_pedestrian_look_is_a_pedestrian_look_error(tmp_path, rendered):
    res = _render(tmp_path, "--pedestrian-look", "torso")
    assert res.exit_code == 2 and "--pedestrian-look" in res.output and "'torso' is not one of body, legs" in \
        res.output and "Traceback" not in res.output, res.output
    assert not rendered


def _frame(look: str):
    """One top-down frame of a 3-pedestrian scene in `look` after a second of walking."""
    import numpy as np

    from twin.contracts import Command
    from twin.crowd.scenarios import ScenarioConfig, episode_scenario
    from twin.loop import LoopConfig, make_world
    from twin.viz.video import OffscreenRenderer, VideoConfig

    cfg = LoopConfig(scenario=ScenarioConfig(num_humans=3), wheels="fast", pedestrian_look=look)
    world = make_world(cfg)
    world.reset(episode_scenario(cfg.scenario, 0, 0), seed=1)
    for _ in range(40):
        world.step(Command(vx=0.5, vy=0.0, wz=0.0), 0.025)
    renderer = OffscreenRenderer(world.model, VideoConfig(width=160, height=120))
    try:
        renderer.aim_top(np.zeros(2), 5.0)
        return world, renderer, renderer.render(world.data).copy()
    finally:
        renderer.close()


def test_video_draws_the_legs_looks_hidden_body_translucent_and_the_body_look_as_before(gl_backend):
    import mujoco
    import numpy as np

    from twin.viz.video import OffscreenRenderer
    from twin.world.layers import GROUP_LIDAR_HIDDEN

    world, renderer, legs_frame = _frame("legs")
    assert renderer._opt.geomgroup[GROUP_LIDAR_HIDDEN] == 1  # MuJoCo's default leaves group 4 undrawn
    hidden = renderer.model.geom_group == GROUP_LIDAR_HIDDEN
    assert hidden.sum() == 3 and (renderer.model.geom_rgba[hidden, 3] < 1).all()  # see-through: the legs show
    assert (world.model.geom_rgba[hidden, 3] == 1).all()  # the simulation's model is untouched
    # Without the group the frame is another one: the bodies are drawn.
    renderer = OffscreenRenderer(world.model, renderer.config)
    try:
        renderer.aim_top(np.zeros(2), 5.0)
        renderer._opt.geomgroup[GROUP_LIDAR_HIDDEN] = 0
        assert not np.array_equal(renderer.render(world.data), legs_frame)
    finally:
        renderer.close()
    # The body look has no geom in group 4: its frames are what MuJoCo's default option draws.
    world, renderer, body_frame = _frame("body")
    assert not (world.model.geom_group == GROUP_LIDAR_HIDDEN).any()
    renderer = OffscreenRenderer(world.model, renderer.config)
    try:
        renderer.aim_top(np.zeros(2), 5.0)
        renderer._opt = mujoco.MjvOption()
        assert np.array_equal(renderer.render(world.data), body_frame)
    finally:
        renderer.close()
