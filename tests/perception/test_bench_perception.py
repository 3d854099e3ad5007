"""scripts/bench_perception.py writes exactly the JSON layout of issue 11 and refuses bad input."""

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
QUALITY = {"humans", "recall", "precision", "recall_all", "position_rmse_m", "velocity_rmse_m_s",
           "id_switches_per_100_track_s", "mota"}
TIMING = {"humans", "raycast_ms", "perception_ms", "total_ms"}


def run(*args):
    return subprocess.run([sys.executable, str(ROOT / "scripts" / "bench_perception.py"), *args],
                          capture_output=True, text=True, cwd=ROOT)


def test_layout(tmp_path):
    out = tmp_path / "b.json"
    res = run("--out", str(out), "--humans", "3", "--humans", "4", "--episodes", "1", "--seconds", "1.5",
              "--wheels", "fast", "--figure", str(tmp_path / "f.png"), "--figure-humans", "3",
              "--figure-time-s", "1.0")
    assert res.returncode == 0, res.stderr[-2000:]
    data = json.loads(out.read_text())
    assert set(data) == {"quality", "timing", "machine"}
    assert [q["humans"] for q in data["quality"]] == [3, 4]
    assert all(set(q) == QUALITY for q in data["quality"]) and all(set(t) == TIMING for t in data["timing"])
    assert all(0.0 <= q["recall_all"] <= 1.0 for q in data["quality"])
    assert all(t["total_ms"] > 0 for t in data["timing"])
    assert (tmp_path / "f.png").stat().st_size > 10_000
    assert (tmp_path / "b_details.json").exists()


def test_bad_input_is_refused_before_work(tmp_path):
    res = run("--out", str(tmp_path / "b.json"), "--wheels", "square")
    assert res.returncode == 2 and "--wheels" in res.stderr
    assert not (tmp_path / "b.json").exists()
