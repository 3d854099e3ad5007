"""Evaluation contract: confidence intervals, fixed-seed runs, the `twin eval` command."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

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


def test_evaluation_is_reproducible_and_batch_size_free():
    cfg = WorldConfig(visibility="invisible")
    a = evaluate(OrcaPolicy(), cfg, episodes=40, seed=4, batch_size=40, progress=False)
    b = evaluate(OrcaPolicy(), cfg, episodes=40, seed=4, batch_size=7, progress=False)
    assert [r.success for r in a.records] == [r.success for r in b.records]
    assert [r.episode_id for r in a.records] == list(range(40))
    assert a.summary["mean_return"]["mean"] == pytest.approx(b.summary["mean_return"]["mean"], abs=1e-12)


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
