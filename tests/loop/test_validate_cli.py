"""`twin validate`: one-line errors before any work, run folders, resume after a kill."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from twin.cli import app

FAST = ["--wheels", "fast", "--humans", "2", "--device-profile", "zero", "--no-progress"]


@pytest.mark.parametrize("args, hint", [
    (["--policy", "nobody"], "unknown policy"),
    (["--scenario", "triangle"], "--scenario"),
    (["--device-profile", "abacus"], "--device-profile"),
    (["--device-profile", "fixed:soon"], "--device-profile"),
    (["--perception", "radar"], "--perception"),
    (["--wheels", "tracks"], "--wheels"),
    (["--humans", "60"], "could not place 60 humans"),
    (["--seed", "-1"], "--seed"),
    (["--policy", "teacher_qsm", "--checkpoint", "/nonexistent/teacher"], "teacher"),
    (["--policy", "orca", "--nfe", "3"], "do not apply"),
    (["--policy", "orca", "--runtime", "numpy"], "does not apply"),
    (["--runtime", "tensorflow"], "--runtime"),
])
def test_bad_input_is_a_one_line_error_with_status_2(args, hint):
    result = CliRunner().invoke(app, ["validate", *FAST, *args])
    assert result.exit_code == 2, result.output
    assert hint in result.output
    assert "Traceback" not in result.output


def test_students_run_in_the_numpy_runtime_by_default_and_torch_on_request(tmp_path):
    import numpy as np

    summaries = {}
    for runtime in ("auto", "torch"):
        out = tmp_path / runtime
        args = ["validate", *FAST, "--episodes", "2", "--runtime", runtime, "--out", str(out)]
        result = CliRunner().invoke(app, args)
        assert result.exit_code == 0, result.output
        config = json.loads((out / "config.json").read_text())
        assert config["policy_options"]["runtime"] == ("numpy" if runtime == "auto" else "torch")
        summaries[runtime] = json.loads((out / "summary.json").read_text())
    # The same math (within 1e-5 per action): the same outcomes on these scenes.
    for key in ("success_rate", "collision_rate"):
        np.testing.assert_allclose(summaries["auto"][key]["mean"], summaries["torch"][key]["mean"])


def test_unwritable_or_file_out_is_refused_before_work(tmp_path):
    target = tmp_path / "a_file"
    target.write_text("x")
    result = CliRunner().invoke(app, ["validate", *FAST, "--policy", "orca", "--out", str(target)])
    assert result.exit_code == 2 and "not a folder" in result.output


def test_corrupt_checkpoint_is_refused(tmp_path):
    from policies.teacher.policy import DEFAULT_CHECKPOINT

    stem = tmp_path / "broken"
    (tmp_path / "broken.json").write_text(Path(f"{DEFAULT_CHECKPOINT}.json").read_text())
    data = bytearray(Path(f"{DEFAULT_CHECKPOINT}.safetensors").read_bytes())
    data[-8:] = b"\x00" * 8
    (tmp_path / "broken.safetensors").write_bytes(bytes(data))
    result = CliRunner().invoke(app, ["validate", *FAST, "--policy", "teacher_qsm", "--checkpoint", str(stem)])
    assert result.exit_code == 2 and "Traceback" not in result.output


def test_run_folder_refuses_to_overwrite_and_resume_after_a_kill_loses_and_duplicates_nothing(tmp_path):
    episodes = 24
    args = ["validate", *FAST, "--policy", "orca", "--episodes", str(episodes), "--seed", "3"]
    whole = tmp_path / "whole"
    assert CliRunner().invoke(app, [*args, "--out", str(whole)]).exit_code == 0
    again = CliRunner().invoke(app, [*args, "--out", str(whole)])
    assert again.exit_code == 2 and "--resume" in again.output

    killed = tmp_path / "killed"
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    proc = subprocess.Popen([sys.executable, "-m", "twin.cli", *args, "--out", str(killed)], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    journal = killed / "episodes.jsonl"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if journal.exists() and journal.read_text().count("\n") >= 3:
            break
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    kept = journal.read_text().count("\n")
    assert 3 <= kept < episodes, f"the kill came too late ({kept} episodes kept)"
    assert not (killed / "summary.json").exists()
    resumed = CliRunner().invoke(app, [*args, "--out", str(killed), "--resume"])
    assert resumed.exit_code == 0, resumed.output
    rows = list(csv.DictReader(open(killed / "episodes.csv")))
    assert [int(r["episode_id"]) for r in rows] == list(range(episodes))
    assert (killed / "episodes.csv").read_text() == (whole / "episodes.csv").read_text()
    assert (killed / "summary.json").read_text() == (whole / "summary.json").read_text()
    prov = json.loads((killed / "provenance.json").read_text())
    assert prov["episodes_resumed"] == kept and prov["episodes_run"] == episodes - kept
    summary = json.loads((whole / "summary.json").read_text())
    for key in ("success_rate", "mean_return", "path_length_m", "personal_space_share", "jerk_rms_m_s3",
                "velocity_tracking_rmse_m_s", "latency_mean_s", "deadline_miss_rate"):
        assert key in summary
    assert summary["config"]["loop_config"]["rates_hz"]["perception_hz"] == 40.0


@pytest.mark.parametrize("args, hint", [
    (["--tracker", "no_such_field=1"], "unknown tracker setting 'no_such_field'"),
    (["--tracker", "gate_m"], "takes NAME=VALUE"),
    (["--tracker", "=1"], "takes NAME=VALUE"),
    (["--tracker", "gate_m=wide"], "gate_m takes a finite number"),
    (["--tracker", "gate_m=inf"], "gate_m takes a finite number"),
    (["--tracker", "confirm_hits=2.5"], "confirm_hits takes an integer"),
    (["--tracker", "gate_m=-0.5"], "TrackerConfig.gate_m must be"),
    (["--tracker", "confirm_hits=0"], "TrackerConfig.confirm_hits must be"),
    (["--tracker", "gate_m=0.5", "--tracker", "gate_m=0.6"], "given twice"),
    (["--tracker", "gate_m=0.5", "--perception", "ground-truth"], "--perception lidar only"),
])
def test_bad_tracker_option_is_a_one_line_tracker_error(args, hint):
    result = CliRunner().invoke(app, ["validate", *FAST, "--policy", "orca", *args])
    assert result.exit_code == 2, result.output
    assert "--tracker" in result.output and hint in result.output, result.output
    assert "Traceback" not in result.output


def test_unknown_tracker_setting_lists_the_valid_names():
    from dataclasses import fields

    import typer

    from twin.cli import _tracker_config
    from twin.perception.tracking import TrackerConfig

    with pytest.raises(typer.BadParameter) as info:
        _tracker_config(["gate=1"], "lidar")
    assert info.value.param_hint == "--tracker"
    for f in fields(TrackerConfig):
        assert f.name in info.value.message


def test_tracker_override_reaches_the_loops_tracker_config_json_and_title_and_resume_checks_it(tmp_path,
                                                                                              monkeypatch):
    import twin.loop

    built = []
    real = twin.loop.make_estimator

    def spy(config):
        est = real(config)
        built.append(est)
        return est

    monkeypatch.setattr(twin.loop, "make_estimator", spy)
    out = tmp_path / "run"
    args = ["validate", *FAST, "--policy", "orca", "--episodes", "1", "--out", str(out)]
    result = CliRunner().invoke(app, [*args, "--tracker", "report_occluded_s=2", "--tracker", "gate_m=0.5"])
    assert result.exit_code == 0, result.output
    assert "report_occluded_s=2.0" in result.output and "gate_m=0.5" in result.output  # the table's title
    # Every estimator built, the one the episode ran with included, has the overridden tracker.
    assert len(built) >= 2
    for est in built:
        assert est.tracker.config.report_occluded_s == 2.0 and est.tracker.config.gate_m == 0.5
        assert est.tracker.config.max_coast_s == 2.0  # the rest stays at the defaults
    stored = json.loads((out / "config.json").read_text())["loop_config"]["tracker"]
    assert stored["report_occluded_s"] == 2.0 and stored["gate_m"] == 0.5 and stored["confirm_hits"] == 3
    for other in (["--tracker", "gate_m=0.6", "--tracker", "report_occluded_s=2"], []):
        resumed = CliRunner().invoke(app, [*args, "--resume", *other])
        assert resumed.exit_code == 2 and "differs" in resumed.output, (other, resumed.output)


def test_loop_config_serialises_a_tracker_override_and_leaves_the_default_out():
    from twin.loop import LoopConfig, make_estimator
    from twin.perception.tracking import TrackerConfig

    assert "tracker" not in LoopConfig().to_dict()  # run folders from before the field still resume
    cfg = LoopConfig(perception="lidar", tracker=TrackerConfig(confirm_hits=2))
    assert cfg.to_dict()["tracker"]["confirm_hits"] == 2
    assert make_estimator(cfg).tracker.config is cfg.tracker
    with pytest.raises(ValueError, match="LoopConfig.tracker must be a TrackerConfig"):
        LoopConfig(tracker={"confirm_hits": 2})


# ------------------------------------------------------------------------------------------ pedestrian look


def _leg_geoms(model) -> list[str]:
    import mujoco

    names = (mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, i) or "" for i in range(model.ngeom))
    return [n for n in names if "_leg_" in n]


@pytest.mark.parametrize("look", ["stilts", "Legs", ""])
def test_bad_pedestrian_look_is_a_one_line_pedestrian_look_error(look):
    result = CliRunner().invoke(app, ["validate", *FAST, "--policy", "orca", "--pedestrian-look", look])
    assert result.exit_code == 2, result.output
    assert "--pedestrian-look" in result.output and "is not one of body, legs" in result.output, result.output
    assert "Traceback" not in result.output


def test_loop_config_pedestrian_look_is_checked_reaches_the_scene_and_is_serialised_only_when_not_default():
    from twin.loop import LoopConfig, make_estimator

    with pytest.raises(ValueError, match="LoopConfig.pedestrian_look must be one of 'body', 'legs', got 'stilts'"):
        LoopConfig(pedestrian_look="stilts")
    assert "pedestrian_look" not in LoopConfig().to_dict()  # run folders from before the field still resume
    body, legs = LoopConfig(perception="lidar"), LoopConfig(perception="lidar", pedestrian_look="legs")
    assert legs.to_dict()["pedestrian_look"] == "legs"
    assert body.world_config().scene.pedestrians.look == "body"
    assert legs.world_config().scene.pedestrians.look == "legs"
    assert make_estimator(body).detector_config.look == "body"
    assert make_estimator(legs).detector_config.look == "legs"


def test_pedestrian_look_reaches_world_detector_config_json_and_title_and_resume_checks_it(tmp_path, monkeypatch):
    import twin.loop

    built, worlds = [], []
    real_estimator, real_world = twin.loop.make_estimator, twin.loop.make_world

    def spy_estimator(config):
        est = real_estimator(config)
        built.append(est)
        return est

    def spy_world(config):
        world = real_world(config)
        worlds.append(world)
        return world

    monkeypatch.setattr(twin.loop, "make_estimator", spy_estimator)
    monkeypatch.setattr(twin.loop, "make_world", spy_world)
    out = tmp_path / "run"
    args = ["validate", *FAST, "--policy", "orca", "--episodes", "1", "--out", str(out)]
    result = CliRunner().invoke(app, [*args, "--pedestrian-look", "legs"])
    assert result.exit_code == 0, result.output
    assert "pedestrians: legs look" in " ".join(result.output.split())  # the table's title (rich wraps it)
    (world,) = worlds
    assert world.config.scene.pedestrians.look == "legs"
    assert len(_leg_geoms(world.model)) == 2 * 2  # two legs for each of the two pedestrians
    # Every estimator built, the one the episode ran with included, detects legs and scores the legs' visibility.
    assert len(built) >= 2
    for est in built:
        assert est.config.pedestrian_look == "legs" and est.detector_config.look == "legs"
    assert built[-1]._visibility.legs
    assert json.loads((out / "config.json").read_text())["loop_config"]["pedestrian_look"] == "legs"
    for other in (["--pedestrian-look", "body"], []):
        resumed = CliRunner().invoke(app, [*args, "--resume", *other])
        assert resumed.exit_code == 2 and "differs" in resumed.output, (other, resumed.output)
    # The default look leaves the title and config.json as before.
    body = tmp_path / "body"
    result = CliRunner().invoke(app, ["validate", *FAST, "--policy", "orca", "--episodes", "1", "--out", str(body)])
    assert result.exit_code == 0 and "pedestrians:" not in " ".join(result.output.split()), result.output
    assert "pedestrian_look" not in json.loads((body / "config.json").read_text())["loop_config"]
    assert not _leg_geoms(worlds[-1].model)


def test_a_legs_look_episode_scores_the_legs_visibility():
    """A real closed-loop episode with LiDAR perception in the legs look: the LiDAR never hits a body capsule, so
    with the body's visible fraction nobody would be eligible and recall would be 0 (or undefined)."""
    import math

    from policies.baselines import OrcaPolicy
    from twin.crowd.scenarios import ScenarioConfig
    from twin.latency import LatencyModel
    from twin.loop import LidarEstimator, LoopConfig, make_world, run_episode

    cfg = LoopConfig(scenario=ScenarioConfig(num_humans=3), wheels="fast", perception="lidar",
                     latency=LatencyModel.parse("zero"), pedestrian_look="legs")
    world = make_world(cfg)
    est = LidarEstimator(cfg)
    record = run_episode(world, OrcaPolicy(), cfg, seed=0, episode=0, estimator=est)
    assert not record.physics_failure
    assert est.detector_config.look == "legs" and est._visibility.legs
    ped_bodies = {world.model.geom(f"pedestrian_{i:02d}_geom").id for i in range(3)}
    assert not ped_bodies & set(est.lidar.true_geom.tolist())  # the LiDAR sees legs only
    m = record.perception_metrics
    assert m["counts"]["eligible"] > 0  # pedestrians at least half visible: their legs, not their bodies
    assert math.isfinite(m["recall"]) and m["recall"] > 0.5, m
