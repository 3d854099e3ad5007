"""Evaluation contract: confidence intervals, fixed-seed runs, the `twin eval` command."""

import json
from dataclasses import asdict

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from policies.base import make_policy
from policies.baselines import OrcaPolicy
from twin.cli import app
from twin.crowd.kinematic import WorldConfig
from twin.eval.runner import evaluate
from twin.eval.stats import mean_ci, proportion_ci


def test_proportion_interval_is_wilson():
    s = proportion_ci(43, 100)
    assert s["mean"] == 0.43 and s["ci95"][0] < 0.43 < s["ci95"][1]
    z, n, p = 1.959964, 100, 0.43  # Wilson score interval, written out
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    assert s["ci95"] == pytest.approx([centre - half, centre + half], abs=1e-6)
    assert proportion_ci(100, 100)["ci95"][1] == pytest.approx(1.0)


def test_mean_interval_ignores_nan_and_matches_t():
    s = mean_ci([1.0, 2.0, 3.0, float("nan")])
    assert s["n"] == 3 and s["mean"] == 2.0
    assert s["ci95"] == pytest.approx([2.0 - 4.303 * 1 / np.sqrt(3), 2.0 + 4.303 / np.sqrt(3)], abs=1e-3)


def _rows(result):
    """Episode records as JSON text (NaN-safe exact comparison)."""
    return [json.dumps(asdict(r)) for r in result.records]


def test_evaluation_is_reproducible_and_batch_size_free():
    cfg = WorldConfig(visibility="invisible")
    a = evaluate(OrcaPolicy(), cfg, episodes=40, seed=4, batch_size=40, progress=False)
    b = evaluate(OrcaPolicy(), cfg, episodes=40, seed=4, batch_size=7, progress=False)
    assert [r.episode_id for r in a.records] == list(range(40))
    assert _rows(a) == _rows(b)
    assert a.summary == b.summary or json.dumps(a.summary) == json.dumps(b.summary)


@pytest.fixture(scope="module")
def teacher3():
    torch.set_num_threads(1)
    return make_policy("teacher_qsm", nfe=3)


def test_stochastic_episodes_do_not_depend_on_batching_or_episode_count(teacher3):
    cfg = WorldConfig(visibility="invisible")
    whole = evaluate(teacher3, cfg, episodes=40, seed=3, batch_size=40, progress=False)
    chunked = evaluate(teacher3, cfg, episodes=40, seed=3, batch_size=7, progress=False)
    fewer = evaluate(teacher3, cfg, episodes=13, seed=3, batch_size=32, progress=False)
    picked = evaluate(teacher3, cfg, episodes=40, seed=3, episode_ids=[29, 5, 17], progress=False)
    assert _rows(whole) == _rows(chunked)  # episode by episode, every field bit for bit
    assert _rows(fewer) == _rows(whole)[:13]
    assert _rows(picked) == [_rows(whole)[k] for k in (5, 17, 29)]
    assert json.dumps(whole.summary) == json.dumps(chunked.summary)


def test_twin_eval_writes_the_summary_contract(tmp_path):
    out = tmp_path / "run"
    result = CliRunner().invoke(app, ["eval", "--world", "kinematic", "--policy", "orca", "--scenario", "circle",
                                      "--humans", "5", "--invisible", "--episodes", "30", "--seed", "0",
                                      "--out", str(out), "--no-progress"])
    assert result.exit_code == 0, result.output
    assert "success_rate" in result.output
    summary = json.loads((out / "summary.json").read_text())
    for key in ("success_rate", "collision_rate", "timeout_rate", "mean_time_to_goal_s", "mean_return"):
        assert set(summary[key]) >= {"mean", "ci95"} and len(summary[key]["ci95"]) == 2
    assert summary["config"]["world_config"]["visibility"] == "invisible"
    assert summary["config"]["episodes"] == 30
    rows = (out / "episodes.csv").read_text().strip().splitlines()
    assert len(rows) == 31 and rows[0].startswith("episode_id")


@pytest.mark.parametrize("args, message", [
    (["--policy", "nope"], "unknown policy"),
    (["--scenario", "triangle"], "circle"),
    (["--world", "mars"], "unknown world"),
    (["--policy", "teacher_qsm", "--checkpoint", "/nonexistent/teacher"], "does not exist"),
    (["--humans", "40"], "fewer humans"),
])
def test_twin_eval_rejects_bad_input_clearly(args, message):
    result = CliRunner().invoke(app, ["eval", "--episodes", "2", "--no-progress", *args])
    assert result.exit_code != 0
    assert message in result.output


def test_twin_drive_runs_the_mujoco_twin():
    result = CliRunner().invoke(app, ["drive", "--wheels", "fast", "--humans", "3", "--seconds", "1.0"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.output)
    assert summary["physics_failure"] is None and summary["sim_time_s"] == pytest.approx(1.0, abs=0.05)


def _no_work(monkeypatch):
    """Make any evaluation or simulation fail loudly, to prove a check came before the work."""
    import twin.eval.runner
    import twin.world.demo

    def boom(*a, **k):
        raise AssertionError("work started before the input was checked")

    for mod, name in ((twin.eval.runner, "evaluate"), (twin.eval.runner, "run_in_folder"),
                      (twin.world.demo, "run_drive")):
        monkeypatch.setattr(mod, name, boom)


def _flat(output: str) -> str:
    return " ".join(output.replace("│", " ").split())


@pytest.mark.parametrize("args, hint, message", [
    (["--seed", "-1"], "--seed", "[0, 2**63)"),
    (["--seed", str(2**64)], "--seed", "[0, 2**63)"),
    (["--seed", str(2**63)], "--seed", "[0, 2**63)"),
    (["--circle-radius", "inf"], "--circle-radius", "finite length > 0"),
    (["--circle-radius", "nan"], "--circle-radius", "finite length > 0"),
    (["--circle-radius", "0"], "--circle-radius", "finite length > 0"),
    (["--square-width", "-3"], "--square-width", "finite length > 0"),
    (["--nfe", "5"], "", "--nfe does not apply to 'orca': it is analytic"),
    (["--policy", "straight", "--sampler", "ddim"], "", "--sampler does not apply to 'straight'"),
    (["--resume"], "--out", "need --out"),
])
def test_bad_arguments_are_one_line_errors_before_any_work(monkeypatch, args, hint, message):
    _no_work(monkeypatch)
    result = CliRunner().invoke(app, ["eval", "--policy", "orca", "--episodes", "5", "--no-progress", *args])
    assert result.exit_code == 2, result.output
    assert message in _flat(result.output) and hint in result.output
    assert "Traceback" not in result.output


def test_unusable_out_paths_are_refused_before_any_work(monkeypatch, tmp_path):
    _no_work(monkeypatch)
    (tmp_path / "file").write_text("x")
    for out, message in ((tmp_path / "file", "not a folder"), (tmp_path / "file" / "run", "is a file"),
                         ("/proc/crowdtwin_eval", "not writable")):
        result = CliRunner().invoke(app, ["eval", "--episodes", "5", "--no-progress", "--out", str(out)])
        assert result.exit_code == 2 and message in _flat(result.output), result.output
    result = CliRunner().invoke(app, ["eval", "--episodes", "5", "--no-progress", "--out", str(tmp_path / "r"),
                                      "--resume", "--overwrite"])
    assert result.exit_code == 2 and "not both" in _flat(result.output)


def test_existing_results_are_kept_unless_overwrite_and_resume_checks_the_config(monkeypatch, tmp_path):
    import policies.base

    out = str(tmp_path / "run")
    base = ["eval", "--policy", "orca", "--episodes", "6", "--no-progress", "--out", out]
    assert CliRunner().invoke(app, base).exit_code == 0
    before = (tmp_path / "run" / "summary.json").read_bytes()
    with monkeypatch.context() as m:  # refused before the policy is even built
        m.setattr(policies.base, "make_policy", lambda *a, **k: pytest.fail("policy built before the check"))
        again = CliRunner().invoke(app, [*base, "--seed", "1"])
    assert again.exit_code == 2 and "--overwrite" in _flat(again.output)
    assert (tmp_path / "run" / "summary.json").read_bytes() == before
    other = CliRunner().invoke(app, [*base, "--seed", "1", "--resume"])
    assert other.exit_code == 2 and "config differs: seed: folder has 0, now 1" in _flat(other.output)
    assert CliRunner().invoke(app, [*base, "--resume", "--batch-size", "2"]).exit_code == 0  # batch size is free
    assert (tmp_path / "run" / "summary.json").read_bytes() == before
    replaced = CliRunner().invoke(app, [*base, "--seed", "1", "--overwrite"])
    assert replaced.exit_code == 0
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["config"]["seed"] == 1


def test_drive_video_path_is_checked_before_the_simulation(monkeypatch, tmp_path):
    _no_work(monkeypatch)
    (tmp_path / "file").write_text("x")
    for video, message in ((tmp_path / "file" / "v.mp4", "is a file"), (tmp_path, "folder"),
                           (tmp_path / "v.avi", "must end in .mp4"), ("/proc/crowdtwin/v.mp4", "not writable")):
        result = CliRunner().invoke(app, ["drive", "--seconds", "1", "--video", str(video)])
        assert result.exit_code == 2 and message in _flat(result.output), result.output
    result = CliRunner().invoke(app, ["drive", "--seconds", "1", "--seed", "-4"])
    assert result.exit_code == 2 and "[0, 2**63)" in _flat(result.output)


def test_a_missing_gl_backend_is_one_line_naming_egl_and_osmesa(tmp_path):
    import os
    import subprocess
    import sys

    env = {**os.environ, "MUJOCO_GL": "no_such_backend", "COLUMNS": "400"}
    proc = subprocess.run([sys.executable, "-m", "twin.cli", "drive", "--seconds", "1", "--video",
                           str(tmp_path / "v.mp4")], env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    text = _flat(proc.stderr + proc.stdout)
    assert "MUJOCO_GL=egl" in text and "MUJOCO_GL=osmesa" in text and "Traceback" not in text
    assert not (tmp_path / "v.mp4").exists()
