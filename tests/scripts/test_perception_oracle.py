"""scripts/perception_oracle.py: its oracles change exactly the decisions they name, on a synthetic recording."""

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.perception.conftest import circle_scan
from twin.contracts import Detections
from twin.perception.tracking import TrackerConfig

ROOT = Path(__file__).resolve().parents[2]
PERIOD = 0.025


@pytest.fixture(scope="module")
def oracle():
    sys.path.insert(0, str(ROOT / "scripts"))
    spec = importlib.util.spec_from_file_location("perception_oracle", ROOT / "scripts" / "perception_oracle.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _walker_y(t: float) -> tuple[float, float]:
    """A person on x = 3 m walking +y at 1 m/s, standing still from 2 s to 4 s (behind the occluder)."""
    if t < 2.0:
        return -2.0 + t, 1.0
    if t < 4.0:
        return 0.0, 0.0
    return t - 4.0, 1.0


def _record(path: Path, seconds: float = 7.0) -> None:
    """A recording in perception_replay's layout: a robot at the origin, a person standing at (1.5, 0) and the
    walker behind it, hidden about 1.5-4.6 s; the walker's constant-velocity guess runs far ahead meanwhile."""
    rec = {k: [] for k in ("ranges", "stamp", "time", "odom", "pose", "gt_pos", "gt_vel", "vis")}
    meta = None
    for i in range(round(seconds / PERIOD)):
        t = i * PERIOD
        y, vy = _walker_y(t)
        centres = np.array([[1.5, 0.0], [3.0, y]])
        scan = circle_scan(centres, std=0.005, seed=i, stamp=t)
        if meta is None:
            meta = dict(angle_min=scan.angle_min, angle_increment=scan.angle_increment,
                        time_increment=scan.time_increment, scan_time=scan.scan_time, range_min=scan.range_min,
                        range_max=scan.range_max, radius=0.3, period=PERIOD)
        ang = np.arctan2(centres[:, 1], centres[:, 0])
        beam = np.rint((ang - scan.angle_min) / scan.angle_increment).astype(int)
        seen = np.abs(scan.ranges[beam] - (np.hypot(*centres.T) - 0.3)) < 0.05
        rec["ranges"].append(scan.ranges)
        rec["stamp"].append(t)
        rec["time"].append(t)
        rec["odom"].append(np.zeros(3))
        rec["pose"].append(np.zeros(3))
        rec["gt_pos"].append(centres)
        rec["gt_vel"].append(np.array([[0.0, 0.0], [0.0, vy]]))
        rec["vis"].append(seen.astype(float))
    np.savez_compressed(path, meta=json.dumps(meta), **{k: np.asarray(v) for k, v in rec.items()})


def test_reid_oracle_gives_the_reappearing_person_its_id_the_tracker_cannot(oracle, tmp_path):
    _record(tmp_path / "default_s7_h2_e0.npz")
    row = {m: oracle.run_cell(tmp_path, [7], 2, 1, frozenset(m), TrackerConfig()) for m in ((), ("reid",))}
    # The tracker alone: the walker's guess is ~2 m ahead when it reappears: a fresh id, one switch.
    assert row[()]["switches"] == 1
    assert row[("reid",)]["switches"] == 0
    # Same detections and tracks otherwise: the oracle changed an id, not the geometry.
    assert row[()]["recall"] == row[("reid",)]["recall"]
    assert row[()]["position_rmse_m"] == pytest.approx(row[("reid",)]["position_rmse_m"], abs=1e-9)


def _dets(points) -> Detections:
    pts = np.asarray(points, float).reshape(-1, 2)
    k = len(pts)
    return Detections(stamp=0.0, pos_robot=pts, radius=np.full(k, 0.3), width=np.full(k, 0.5),
                      num_points=np.full(k, 20), partial=np.zeros(k, bool))


@pytest.mark.parametrize("whose", ["own", "other"])
def test_hijack_veto_refuses_a_coasting_track_only_another_pedestrians_detection(oracle, whose):
    """A track coasting 0.5 s meets a detection at its guess: it takes it when the detection is its own
    pedestrian's, and the veto makes the detection a new track when it is someone else's."""
    import twin.perception.tracking as tracking

    original = tracking._gate_kernel
    tracker = oracle.OracleTracker(TrackerConfig(), frozenset({"hijack"}))
    pose = np.zeros(3)
    with oracle.hijack_veto(lambda: tracker):
        for i in range(10):  # seen at (3, 0): confirmed, standing still
            tracker.truth(np.array([[3.0, 0.0], [9.0, 9.0]]), np.zeros((2, 2)), {})
            tracker.update(_dets([3.0, 0.0]), pose, i * PERIOD)
        tid = int(tracker._ids[0])
        for i in range(10, 30):  # unseen for 0.5 s (no scan: nothing disproves it)
            tracker.update(_dets(np.zeros((0, 2))), pose, i * PERIOD)
        own = whose == "own"
        # 0.35 m from the guess: inside its 0.4 m gate, outside the 0.3 m at which a new track merges into it.
        at = [3.0, 0.35]
        gt = np.array([at, [9.0, 9.0]]) if own else np.array([[9.0, 9.0], at])
        tracker.truth(gt, np.zeros((2, 2)), {0: tid})  # pedestrian 0 is the one the track followed
        tracker.update(_dets(at), pose, 30 * PERIOD)
    assert tracking._gate_kernel is original  # restored
    row = int(np.flatnonzero(tracker._ids == tid)[0])
    assert bool(abs(tracker._last_hit[row] - 30 * PERIOD) < 1e-9) is own
    assert len(tracker._ids) == (1 if own else 2)  # someone else's detection starts its own track


def test_unknown_oracle_and_missing_recordings_are_refused(oracle, tmp_path):
    import typer

    with pytest.raises(typer.BadParameter, match="no recordings"):
        oracle.run_cell(tmp_path, [7], 2, 1, frozenset(), TrackerConfig())
    from typer.testing import CliRunner

    res = CliRunner().invoke(oracle.app, ["--out", str(tmp_path / "o.json"), "--dir", str(tmp_path),
                                          "--mode", "reid,telepathy"])
    assert res.exit_code == 2 and "telepathy" in res.output
