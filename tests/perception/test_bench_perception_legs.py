"""scripts/bench_perception.py --look legs: the same JSON layout, its own figure name, a bad look refused."""

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def run(*args):
    return subprocess.run([sys.executable, str(ROOT / "scripts" / "bench_perception.py"), *args],
                          capture_output=True, text=True, cwd=ROOT)


def test_a_bad_look_is_refused_before_work(tmp_path):
    res = run("--out", str(tmp_path / "b.json"), "--look", "arms")
    assert res.returncode == 2 and "--look" in res.stderr
    assert not (tmp_path / "b.json").exists()


def test_legs_layout(tmp_path):
    out = tmp_path / "b.json"
    res = run("--out", str(out), "--look", "legs", "--humans", "3", "--episodes", "1", "--seconds", "1.5",
              "--wheels", "fast", "--figure", str(tmp_path / "f.png"), "--figure-humans", "3", "--figure-time-s", "1.0")
    assert res.returncode == 0, res.stderr[-2000:]
    data = json.loads(out.read_text())
    assert set(data) == {"quality", "timing", "machine"} and data["quality"][0]["humans"] == 3
    details = json.loads((tmp_path / "b_details.json").read_text())
    assert details["look"] == "legs" and "look='legs'" in details["pedestrians"]
    assert 0.0 <= details["per_size"][0]["fully_hidden_near_fraction"] <= 1.0
    assert (tmp_path / "f.png").stat().st_size > 10_000
