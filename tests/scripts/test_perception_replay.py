"""scripts/perception_replay.py: a recorded episode replays to the benchmark's own numbers."""

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
KEYS = ("recall", "precision", "recall_all", "position_rmse_m", "velocity_rmse_m_s", "id_switches_per_100_track_s",
        "mota")


def _run(script, *args):
    res = subprocess.run([sys.executable, str(ROOT / "scripts" / script), *args], capture_output=True, text=True,
                         cwd=ROOT)
    assert res.returncode == 0, res.stderr[-2000:]
    return res.stdout


def test_record_then_replay_reproduces_the_benchmark(tmp_path):
    common = ("--humans", "3", "--episodes", "1", "--seconds", "1.5")
    _run("perception_replay.py", "record", "--seed", "0", "--dir", str(tmp_path), *common)
    assert (tmp_path / "default_s0_h3_e0.npz").exists()
    out = _run("perception_replay.py", "replay", "--seed", "0", "--dir", str(tmp_path), "--humans", "3",
               "--episodes", "1")
    replayed = json.loads(out.strip().splitlines()[-1])
    _run("bench_perception.py", *common, "--out", str(tmp_path / "b.json"), "--figure", str(tmp_path / "f.png"),
         "--figure-humans", "3", "--figure-time-s", "1.0")
    bench = json.loads((tmp_path / "b.json").read_text())["quality"][0]
    assert replayed["episodes"] == 1 and replayed["track_s"] > 0
    assert {k: replayed[k] for k in KEYS} == {k: round(bench[k], 4) for k in KEYS}
