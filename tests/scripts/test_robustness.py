"""scripts/robustness.py: end to end on tiny points, the rover edits it makes, break points, bad input."""

from __future__ import annotations

import csv
import importlib.util
from pathlib import Path

import numpy as np
import pytest

SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "robustness.py"


@pytest.fixture(scope="module")
def rb():
    spec = importlib.util.spec_from_file_location("robustness", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


TINY = ["--policies", "student_flow", "--episodes", "1", "--nominal-humans", "2", "--wheels", "fast",
        "--circle-radius-m", "1.5",
        "--levels", "friction=0.3", "mass=2", "torque=0.3", "range_noise_mm=60", "dropout_pct=5", "latency_s=0.4",
        "humans=3", "--pairs", "latency_s:dropout_pct"]


def test_end_to_end_writes_rows_breakpoints_and_figure(rb, tmp_path):
    out, work = tmp_path / "out", tmp_path / "work"
    assert rb.main([*TINY, "--out", str(out), "--work", str(work)]) == 0
    rows = list(csv.DictReader(open(out / "robustness.csv")))
    assert list(rows[0]) == list(rb.CSV_COLUMNS)
    points = [r["point"] for r in rows]
    assert points == ["nominal", "friction=0.3", "mass=2", "torque=0.3", "range_noise_mm=60", "dropout_pct=5",
                      "latency_s=0.4", "humans=3", "latency_s=0.25+dropout_pct=5",
                      "latency_s=0.4+dropout_pct=5"]
    assert {r["episodes"] for r in rows} == {"1"}
    by = {r["point"]: r for r in rows}
    assert by["nominal"]["humans"] == "2" and by["humans=3"]["humans"] == "3"
    assert by["nominal"]["latency_s"] == "jetson" and float(by["latency_s=0.4"]["latency_mean_s"]) == 0.4
    assert by["friction=0.3"]["friction"] == "0.3" and by["friction=0.3"]["mass"] == "1.0"
    for r in rows:
        assert 0.0 <= float(r["success"]) <= 1.0 and np.isfinite(float(r["return"]))
    bps = list(csv.DictReader(open(out / "breakpoints.csv")))
    assert [b["factor"] for b in bps] == list(rb.FACTORS)
    assert (out / "robustness.png").stat().st_size > 10_000
    # A restart finds every point finished and runs nothing: the same table.
    before = (out / "robustness.csv").read_text()
    assert rb.main([*TINY, "--out", str(out), "--work", str(work)]) == 0
    assert (out / "robustness.csv").read_text() == before
    # --levels edited the module's tables only for that call.
    assert rb.FACTORS["friction"][0] == (1.0, 0.5, 0.3)


def test_rover_edits_reach_the_compiled_model(rb):
    from twin.crowd.scenarios import episode_scenario
    from twin.rover.kinematics import WHEEL_NAMES

    args = rb.parse(["--wheels", "fast"])
    base = {**rb.nominal(), "humans": 2}
    cfg = rb.loop_config(base, args)

    def world_for(**kw):
        w = rb.make_world(cfg, {**base, **kw})
        w.reset(episode_scenario(cfg.scenario, 0, 0), seed=0)
        return w

    w1, w2, wf, wt = world_for(), world_for(mass=2.0), world_for(friction=0.3), world_for(torque=0.5)
    rover = lambda w: [b for b in range(w.model.nbody) if w.model.body_rootid[b] == w.model.body_rootid[  # noqa: E731
        w.model.body("rover/chassis").id]]
    m1, m2 = w1.model.body_mass[rover(w1)].sum(), w2.model.body_mass[rover(w2)].sum()
    assert m2 == pytest.approx(2 * m1) and m1 > 10
    pair = lambda w: w.model.pair_friction[:, 1]  # noqa: E731 (mu along the rolling direction)
    assert np.allclose(pair(wf), 0.3 * pair(w1))
    motors = lambda w: [w.model.actuator(f"rover/{n}_wheel_motor").id for n in WHEEL_NAMES]  # noqa: E731
    assert np.allclose(wt.model.actuator_ctrlrange[motors(wt)], 0.5 * w1.model.actuator_ctrlrange[motors(w1)])
    assert wt.controller.config.torque_limit_nm == pytest.approx(0.5 * w1.controller.config.torque_limit_nm)
    est = rb.make_estimator(rb.loop_config(base, args), {**base, "range_noise_mm": 60.0, "dropout_pct": 5.0})
    assert est.lidar_config.noise.range_std_m == pytest.approx(0.06)
    assert est.lidar_config.noise.dropout_prob == pytest.approx(0.05)


def test_break_point_interpolates_and_says_when_none(rb):
    def row(point, fa, level, success):
        r = {"policy": "p", "point": point, "factor_a": fa, "factor_b": "", "latency_mean_s": 0.0,
             "success": success, **rb.nominal()}
        if fa:
            r[fa] = level
        return r

    rows = [row("nominal", "", None, 0.9), row("friction=0.5", "friction", 0.5, 0.9),
            row("friction=0.3", "friction", 0.3, 0.7)]
    bp = rb.break_point(rows, "p", "friction", 0.05)
    # 0.9 at 0.5 -> 0.7 at 0.3: the 0.85 threshold is crossed a quarter of the way, at 0.45.
    assert bp["break_level"] == pytest.approx(0.45)
    rows[-1]["success"] = 0.87
    assert rb.break_point(rows, "p", "friction", 0.05)["break_point"] == "not within the range tried"
    assert rb.break_point(rows, "p", "mass", 0.05)["break_point"] == "not run"


@pytest.mark.parametrize("extra, hint", [
    (["--factors", "gravity"], "unknown factor"),
    (["--pairs", "latency_s:gravity"], "--pairs"),
    (["--levels", "mass=heavy"], "--levels"),
    (["--perception", "ground-truth", "--factors", "range_noise_mm"], "need --perception lidar"),
    (["--episodes", "0"], "--episodes"),
    (["--levels", "humans=90"], "could not place 90 humans"),
])
def test_bad_input_is_one_line_exit_2_before_work(rb, tmp_path, capsys, extra, hint):
    out = tmp_path / "out"
    assert rb.main([*extra, "--out", str(out), "--work", str(tmp_path / "work")]) == 2
    err = capsys.readouterr().err.strip()
    assert hint in err and "\n" not in err
    assert not out.exists() and not (tmp_path / "work").exists()


def test_unwritable_out_is_one_line_exit_2(rb, tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert rb.main(["--out", str(blocker / "sub"), "--work", str(tmp_path / "work")]) == 2
    err = capsys.readouterr().err.strip()
    assert str(blocker) in err and "\n" not in err
