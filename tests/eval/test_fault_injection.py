"""Fault injection: kill `twin eval` (SIGINT, SIGKILL) at random points, resume, compare with an uninterrupted run."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from typer.testing import CliRunner

from twin.cli import app

EPISODES = 64
POLICIES = {"orca": ["--policy", "orca"], "teacher": ["--policy", "teacher_qsm", "--nfe", "3"]}
COMMON = ["eval", "--invisible", "--episodes", str(EPISODES), "--seed", "5", "--no-progress"]
REFERENCES: dict[str, dict[str, bytes]] = {}


def reference(policy: str, tmp_path_factory) -> dict[str, bytes]:
    """summary.json, episodes.csv and config.json of an uninterrupted run (computed once per policy)."""
    if policy not in REFERENCES:
        out = tmp_path_factory.mktemp("reference") / "run"
        result = CliRunner().invoke(app, [*COMMON, *POLICIES[policy], "--batch-size", "64", "--out", str(out)])
        assert result.exit_code == 0, result.output
        REFERENCES[policy] = {name: (out / name).read_bytes() for name in ("summary.json", "episodes.csv",
                                                                            "config.json")}
    return REFERENCES[policy]


def _journal_ids(out) -> list[int]:
    path = out / "episodes.jsonl"
    if not path.exists():
        return []
    ids = []
    for line in path.read_bytes().splitlines(keepends=True):
        if line.endswith(b"\n"):
            ids.append(json.loads(line)["episode_id"])
    return ids


def _kill_at_random_point(policy: str, out, sig: int, rng: np.random.Generator, batch_size: int,
                          resume: bool = False) -> int:
    """Start the eval in a subprocess, wait for a random number of finished episodes, send `sig`."""
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "twin.cli", *COMMON, *POLICIES[policy],
                             "--batch-size", str(batch_size),
                             "--out", str(out), *(["--resume"] if resume else [])],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    # Before the last chunk, so that the kill lands mid-run even on a fast machine.
    low = len(_journal_ids(out)) + 1
    target = int(rng.integers(low, max(low + 1, EPISODES - 24)))
    deadline = time.monotonic() + 120
    while proc.poll() is None and len(_journal_ids(out)) < target and time.monotonic() < deadline:
        time.sleep(0.005)
    time.sleep(float(rng.uniform(0, 0.05)))  # land anywhere, mid-step or mid-write included
    if proc.poll() is None:
        proc.send_signal(sig)
    output = proc.communicate(timeout=60)[0].decode()
    if sig == signal.SIGINT and proc.returncode == 130:
        assert "Traceback" not in output
        # Interrupted mid-run: the command says how to continue. Interrupted after the run folder was
        # finished (summary.json written, e.g. while the table prints), typer exits 130 quietly and there is
        # nothing to resume.
        assert "--resume" in output or (out / "summary.json").exists(), output
    return proc.returncode


def _check_resumes(policy: str, reference: dict[str, bytes], out, batch_size: int) -> int:
    kept = _journal_ids(out)
    assert len(kept) == len(set(kept))
    result = CliRunner().invoke(app, [*COMMON, *POLICIES[policy], "--batch-size", str(batch_size), "--out", str(out),
                                      "--resume"])
    assert result.exit_code == 0, result.output
    ids = [json.loads(s)["episode_id"] for s in (out / "episodes.jsonl").read_text().splitlines()]
    assert sorted(ids) == list(range(EPISODES)) and ids[:len(kept)] == kept  # nothing lost, nothing twice
    for name, data in reference.items():
        assert (out / name).read_bytes() == data, name
    return len(kept)


@pytest.mark.parametrize("seed, sig", [(0, signal.SIGINT), (1, signal.SIGKILL)])
def test_killed_eval_resumes_to_the_uninterrupted_result(tmp_path_factory, tmp_path, seed, sig):
    ref = reference("orca", tmp_path_factory)
    rng = np.random.default_rng(seed)
    out = tmp_path / "run"
    for _attempt in range(3):
        code = _kill_at_random_point("orca", out, sig, rng, batch_size=int(rng.choice([8, 16, 24])))
        assert code in (0, 130, -signal.SIGKILL)
        if 0 < len(_journal_ids(out)) < EPISODES and code != 0:
            break  # the kill landed mid-run
        # The signal came after the last episode was journalled (a fast or idle moment): inject again.
        shutil.rmtree(out)
    kept = _check_resumes("orca", ref, out, batch_size=int(rng.choice([5, 64])))
    assert 0 < kept < EPISODES and code != 0  # the kill landed mid-run


@pytest.mark.heavy
@pytest.mark.parametrize("policy", ["orca", "teacher"])
@pytest.mark.parametrize("seed", range(2, 6))
def test_killed_twice_at_random_points(tmp_path_factory, tmp_path, policy, seed):
    ref = reference(policy, tmp_path_factory)
    rng = np.random.default_rng(seed)
    out = tmp_path / "run"
    for attempt in range(2):  # interrupt the first run and then the resumed one
        sig = signal.SIGINT if rng.random() < 0.5 else signal.SIGKILL
        _kill_at_random_point(policy, out, sig, rng, batch_size=int(rng.choice([4, 8, 16])), resume=attempt > 0)
        if (out / "summary.json").exists() or len(_journal_ids(out)) >= EPISODES - 1:
            break
    _check_resumes(policy, ref, out, batch_size=16)
