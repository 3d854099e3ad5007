"""The loop's localisation switch: it reaches the estimator, the tracker and the NavState get the localised pose,
the records carry both errors, bad arenas are refused, and an open arena's config is unchanged."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from twin.cli import app
from twin.crowd.scenarios import ScenarioConfig
from twin.latency import LatencyModel
from twin.loop import GroundTruthEstimator, LidarEstimator, LoopConfig, make_estimator, make_world, run_episode
from twin.perception.localization import LocalizerConfig
from twin.world.arena import ArenaConfig

WALLS = ArenaConfig(half_size_m=10.0, walls=True)


def test_the_option_reaches_the_estimator():
    custom = LocalizerConfig(every_n_scans=2, gate_m=0.25)
    est = make_estimator(LoopConfig(perception="lidar", arena=WALLS, localizer=custom))
    assert isinstance(est, LidarEstimator) and est.localizer is not None and est.localizer.config is custom
    assert len(est.localizer.map) == 4 and np.abs(est.localizer.map.segments).max() == 10.0
    assert make_estimator(LoopConfig(perception="lidar", arena=WALLS, localization=False)).localizer is None
    assert make_estimator(LoopConfig(perception="lidar")).localizer is None  # open arena: nothing to match
    assert isinstance(make_estimator(LoopConfig(perception="ground-truth", arena=WALLS)), GroundTruthEstimator)
    assert LoopConfig(perception="lidar", arena=WALLS).world_config().scene.arena == WALLS


def test_bad_arena_and_localization_settings_are_refused():
    with pytest.raises(ValueError, match="walls at 10 m but the square scenario"):
        LoopConfig(scenario=ScenarioConfig(kind="square"), arena=WALLS)
    with pytest.raises(ValueError, match="walls at 5.5 m but the circle scenario.*half_size_m >= 5.8"):
        LoopConfig(arena=ArenaConfig(half_size_m=5.5, walls=True))
    with pytest.raises(ValueError, match="localization must be a bool"):
        LoopConfig(localization="yes")
    with pytest.raises(ValueError, match="localizer must be a LocalizerConfig"):
        LoopConfig(localizer={"gate_m": 0.3})
    with pytest.raises(ValueError, match="arena must be an ArenaConfig"):
        LoopConfig(arena=10.0)


def test_open_arena_config_is_as_before_and_walls_are_written():
    # Run folders written before the arena existed still resume: the open default adds no keys.
    assert not {"arena", "localization", "localizer"} & set(LoopConfig().to_dict())
    d = LoopConfig(perception="lidar", arena=WALLS, localization=False).to_dict()
    assert d["arena"]["walls"] is True and d["localization"] is False and d["localizer"]["gate_m"] == 0.3


class _TrackerSpy:
    def __init__(self, tracker):
        self.tracker, self.poses = tracker, []

    def __getattr__(self, name):
        return getattr(self.tracker, name)

    def update(self, detections, pose, time_s, scan=None):
        self.poses.append(np.array(pose))
        return self.tracker.update(detections, pose, time_s, scan)


class _Frames:
    def __init__(self):
        self.frames = []

    def on_frame(self, frame):
        self.frames.append(frame)


@pytest.mark.parametrize("localization", [True, False])
def test_walled_episode_uses_the_localised_pose(localization):
    from policies.base import make_policy

    cfg = LoopConfig(wheels="fast", perception="lidar", scenario=ScenarioConfig(num_humans=2),
                     latency=LatencyModel(profile="zero"), arena=WALLS, localization=localization)
    est = make_estimator(cfg)
    est.tracker = _TrackerSpy(est.tracker)
    obs = _Frames()
    rec = run_episode(make_world(cfg), make_policy("orca"), cfg, seed=0, episode=1, estimator=est, observers=[obs])
    assert rec.odometry_rmse_m > 0 and rec.odometry_max_m >= rec.odometry_error_m
    if localization:
        assert rec.localization == "walls"
        # Stated bound on this scene: a few millimetres (the sim-to-real study's odometry drifts decimetres).
        assert rec.localization_max_m < 0.03 and rec.localization_error_m < 0.03
        assert rec.localization_status.get("ok", 0) > 0.9 * sum(rec.localization_status.values())
        # The tracker saw the localised pose, not the odometry, on every scan after the warm-up.
        locs = [f.localized_pose_world for f in obs.frames]
        assert all(p is not None for p in locs)
        np.testing.assert_array_equal(est.tracker.poses[-1], locs[-1])
        assert not np.array_equal(est.tracker.poses[-1], obs.frames[-1].odometry_pose_world)
    else:
        assert rec.localization == "off" and np.isnan(rec.localization_error_m) and not rec.localization_status
        assert all(f.localized_pose_world is None for f in obs.frames)
        np.testing.assert_array_equal(est.tracker.poses[-1], obs.frames[-1].odometry_pose_world)


FAST = ["--wheels", "fast", "--humans", "2", "--device-profile", "zero", "--no-progress"]


@pytest.mark.parametrize("args, hint", [
    (["--arena", "cave"], "--arena"),
    (["--arena", "walls", "--arena-half-size", "3"], "walls at 3 m"),
    (["--arena", "walls", "--arena-half-size", "-1"], "half_size_m"),
])
def test_bad_arena_options_are_one_line_errors(args, hint):
    result = CliRunner().invoke(app, ["validate", *FAST, *args])
    assert result.exit_code == 2, result.output
    assert hint in result.output and "Traceback" not in result.output


def test_validate_cli_records_localisation(tmp_path):
    out = tmp_path / "run"
    result = CliRunner().invoke(app, ["validate", *FAST, "--episodes", "1", "--arena", "walls", "--out", str(out)])
    assert result.exit_code == 0, result.output
    config = json.loads((out / "config.json").read_text())
    assert config["loop_config"]["arena"]["walls"] and config["loop_config"]["localization"]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["localization"]["episodes"] == 1 and summary["localization"]["max_m"]["mean"] < 0.03
    assert "odometry_rmse_m" in summary
    record = json.loads((out / "episodes.jsonl").read_text().splitlines()[0])
    assert record["localization"] == "walls" and record["localization_rmse_m"] < 0.03
