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
