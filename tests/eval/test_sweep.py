"""Sweeps: grid expansion, resume after a real kill gives the uninterrupted CSV, worker count changes nothing,
twin cells, one-line errors before work."""

import os
import signal
import subprocess
import sys
import time

import pytest
from typer.testing import CliRunner

from policies.base import make_policy
from twin.eval.sweep import SweepError, SweepGrid, check_ray_address
from twin.eval.sweep import run_sweep as _run_sweep


def run_sweep(*args, **kw):
    return _run_sweep(*args, policy_factory=make_policy, **kw)


def test_grid_expansion_and_validation():
    grid = SweepGrid(worlds=("kinematic", "twin"), policies=("orca", "straight"), humans=(2, 5),
                     wheels=("rollers", "fast"), perception=("ground-truth",), seeds=(0, 1))
    cells = grid.cells()
    # kinematic: 2 policies x 2 humans x 2 seeds; twin: the same x 2 wheel models.
    assert len(cells) == 8 + 16
    assert {c.wheels for c in cells if c.world == "kinematic"} == {"-"}
    assert len({c.key for c in cells}) == len(cells)
    with pytest.raises(SweepError, match="empty sweep grid: humans"):
        SweepGrid(humans=())
    with pytest.raises(SweepError, match="scenarios"):
        SweepGrid(scenarios=("hallway",))
    with pytest.raises(SweepError, match="unknown sweep setting"):
        SweepGrid.from_dict({"polices": ["orca"]})


def test_grid_from_toml(tmp_path):
    cfg = tmp_path / "grid.toml"
    cfg.write_text('policies = ["orca"]\nhumans = [1, 3]\nepisodes = 4\nworlds = "kinematic"\n')
    grid = SweepGrid.from_file(cfg)
    assert grid.humans == (1, 3) and grid.worlds == ("kinematic",) and len(grid.cells()) == 2


ARGS = ["--policies", "orca,straight", "--humans", "3,6", "--seeds", "0,1", "--episodes", "300"]


def test_killed_sweep_resumes_to_the_uninterrupted_csv(tmp_path):
    grid = SweepGrid(policies=("orca", "straight"), humans=(3, 6), seeds=(0, 1), episodes=300)
    whole = run_sweep(grid, tmp_path / "whole", workers=1, progress=False, plots=False)
    assert whole.cells_run == 8
    out = tmp_path / "killed"
    # Two spawned workers, killed (the whole process group) once two cells are on disk.
    cmd = [sys.executable, "-m", "twin.cli", "sweep", "--out", str(out), *ARGS, "--workers", "2", "--no-progress"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.time() + 240
    try:
        while time.time() < deadline and len(list((out / "cells").glob("*.json"))) < 2:
            time.sleep(0.05)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    done = len(list((out / "cells").glob("*.json")))
    assert 2 <= done < 8, done  # killed mid-sweep
    assert not (out / "sweep.csv").exists()
    from twin.cli import app

    res = CliRunner().invoke(app, ["sweep", "--out", str(out), *ARGS, "--no-progress"])
    assert res.exit_code == 0, res.output
    assert f"{8 - done} cells run, {done} already done" in " ".join(res.output.split())
    assert (out / "sweep.csv").read_text() == whole.csv_path.read_text()
    assert (out / "plots" / "success_rate.png").exists()


def test_twin_cells(tmp_path):
    grid = SweepGrid(worlds=("twin",), policies=("orca",), humans=(1,), wheels=("fast",), episodes=1,
                     device_profile="zero")
    res = run_sweep(grid, tmp_path / "t", progress=False, plots=False)
    row = res.rows[0]
    assert row["world"] == "twin" and row["wheels"] == "fast" and row["episodes"] == 1
    assert 0.0 <= row["success_rate"] <= 1.0 and row["velocity_tracking_rmse_m_s"] >= 0.0


def test_errors_before_work(tmp_path):
    from twin.cli import app

    runner = CliRunner()
    out = tmp_path / "s"
    for args in (["--humans", ""], ["--policies", "nope"], ["--ray-address", "127.0.0.1:1"],
                 ["--ray-address", "no-port"], ["--out", "/proc/sweep"]):
        res = runner.invoke(app, ["sweep", "--out", str(out), *args])
        assert res.exit_code == 2, (args, res.output)
    assert not (out / "cells").exists()
    run_sweep(SweepGrid(episodes=2, humans=(1,)), out, progress=False, plots=False)
    res = runner.invoke(app, ["sweep", "--out", str(out), "--humans", "2", "--episodes", "2"])
    assert res.exit_code == 2 and "another sweep" in " ".join(res.output.split())
    with pytest.raises(SweepError, match="unreachable"):
        check_ray_address("127.0.0.1:1", timeout_s=1.0)


@pytest.mark.heavy
def test_ray_local_instance_gives_the_same_csv(tmp_path):
    pytest.importorskip("ray")
    import ray

    grid = SweepGrid(policies=("orca",), humans=(2, 4), episodes=10)
    local = run_sweep(grid, tmp_path / "local", progress=False, plots=False)
    try:
        remote = run_sweep(grid, tmp_path / "ray", ray_address="local", progress=False, plots=False)
    finally:
        ray.shutdown()
    assert remote.cells_run == 2
    assert remote.csv_path.read_text() == local.csv_path.read_text()
