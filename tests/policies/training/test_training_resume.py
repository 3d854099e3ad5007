"""Interrupted teacher runs resume with nothing lost and nothing counted twice (issue 9).

Faults are injected in-process: an exception that is not an ``Exception`` (as a kill would be) at
the k-th of the run's fault points: after any update or environment step (``TeacherRun.tick``),
and inside a save, after the companion files are written but before the state's JSON lands, or
after it lands but before the previous save's files are removed. The heavy variant kills real
processes with SIGKILL at random times.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from policies.training import run as run_module
from policies.training import teacher

BC, CRITIC, ONLINE = 12, 12, 16
PHASES = ("demos", "bc", "critic", "online", "done")


def argv(out: Path) -> list[str]:
    return ["--smoke", "--out-dir", str(out), "--bc-updates", str(BC), "--critic-updates", str(CRITIC),
            "--online-updates", str(ONLINE), "--checkpoint-every-minutes", "0.0002", "--log-every-s", "0.05",
            "--eval-every-minutes", "100"]


ORIGINAL_TICK, ORIGINAL_SAVE = teacher.TeacherRun.tick, run_module.save_checkpoint


class Killed(BaseException):
    """Stands for SIGKILL: not an Exception, so nothing in the run catches it."""


class Faults:
    """Counts fault points; raises Killed at point number `kill_at`, or at the `nth` point named `name`
    when `kill_at` is a (name, nth) pair (None: never)."""

    def __init__(self, monkeypatch, kill_at: int | tuple[str, int] | None = None) -> None:
        self.count = 0
        self.kill_at = kill_at
        self.where: str | None = None
        self.seen: list[str] = []
        tick, save_ckpt = ORIGINAL_TICK, ORIGINAL_SAVE  # never a hook of an earlier Faults

        def point(name: str) -> None:
            self.count += 1
            self.seen.append(name)
            hit = (self.count == self.kill_at if isinstance(self.kill_at, int)
                   else self.kill_at is not None and self.seen.count(self.kill_at[0]) == self.kill_at[1])
            if hit:
                self.where = name
                raise Killed(name)

        def tick_hook(trainer, pbar):
            tick(trainer, pbar)
            point(f"tick:{trainer.c.phase}")

        def save_hook(path, tensors, meta):
            point("save:before-json")
            out = save_ckpt(path, tensors, meta)
            point("save:before-cleanup")
            return out

        monkeypatch.setattr(teacher.TeacherRun, "tick", tick_hook)
        monkeypatch.setattr(run_module, "save_checkpoint", save_hook)


def read_csv(path: Path) -> list[dict]:
    with open(path) as f:
        return list(csv.DictReader(f))


def check_finished_run(out: Path) -> dict:
    """The invariants of a complete run, however often it was interrupted."""
    meta = json.loads((out / "resume.json").read_text())
    assert meta["phase"] == "done"
    assert meta["updates"] == BC + CRITIC + ONLINE  # every phase did exactly its updates: none lost, none twice
    rows = read_csv(out / "metrics.csv")
    updates = [int(r["updates"]) for r in rows]
    minutes = [float(r["minutes"]) for r in rows]
    phases = [PHASES.index(r["phase"]) for r in rows]
    assert updates == sorted(updates) and minutes == sorted(minutes) and phases == sorted(phases)
    assert len({tuple(r.items()) for r in rows}) == len(rows)  # no row twice
    assert updates[-1] == meta["updates"] and rows[-1]["phase"] == "done"
    # Rows of the online phase count online updates: BC + CRITIC at its start, BC + CRITIC + ONLINE at its end.
    assert min(u for u, p in zip(updates, phases, strict=True) if p == 3) >= BC + CRITIC
    evals = read_csv(out / "eval.csv")
    assert [float(r["minutes"]) for r in evals] == sorted(float(r["minutes"]) for r in evals)
    assert int(evals[-1]["updates"]) == meta["updates"]
    replay = sorted(p.name for p in out.glob("replay.*"))
    assert replay == [meta["files"]["replay.npz"]]  # exactly the file of the last save, no orphans
    with np.load(out / replay[0]) as f:
        assert int(f["size"]) > 0 and f["humans"].shape[0] == int(f["size"])
    return meta


def run_with_kills(tmp_path: Path, monkeypatch, kill_points: list) -> tuple[Path, list[str]]:
    out = tmp_path / "run"
    where = []
    for k in kill_points:
        faults = Faults(monkeypatch, kill_at=k)
        with pytest.raises(Killed):
            teacher.main(argv(out))
        where.append(faults.where)
    Faults(monkeypatch)  # no kill: the resumed run goes to the end
    teacher.main(argv(out))
    return out, where


def test_a_run_interrupted_mid_phase_resumes_to_the_same_totals(tmp_path, monkeypatch):
    Faults(monkeypatch)
    teacher.main(argv(tmp_path / "reference"))
    reference = check_finished_run(tmp_path / "reference")
    out, where = run_with_kills(tmp_path, monkeypatch, [("tick:critic", CRITIC // 2)])  # mid-phase
    assert where == ["tick:critic"]
    resumed = check_finished_run(out)
    assert resumed["demo_transitions"] == reference["demo_transitions"]  # same seeds, same demonstrations
    starts = [float(c.rsplit("started at ", 1)[1].split()[0]) for c in resumed["commands"]]
    assert len(starts) == 2 and starts[1] >= starts[0]  # the resumed segment continues the run's clock


def test_resuming_with_another_network_is_one_line_and_exit_2(tmp_path, capsys):
    out = tmp_path / "run"
    teacher.main(["--smoke", "--out-dir", str(out), "--bc-updates", "2", "--critic-updates", "0",
                  "--online-updates", "2", "--eval-every-minutes", "100"])
    before = (out / "resume.json").read_bytes()
    capsys.readouterr()
    with pytest.raises(SystemExit) as exit_:
        teacher.main(["--smoke", "--out-dir", str(out), "--no-critic-layernorm"])
    assert exit_.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "critic_layernorm=True" in err and "Traceback" not in err
    assert (out / "resume.json").read_bytes() == before  # refused before any work


@pytest.mark.heavy
@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_fault_injection_at_random_points_loses_and_duplicates_nothing(tmp_path, monkeypatch, seed):
    counting = Faults(monkeypatch)
    teacher.main(argv(tmp_path / "reference"))
    check_finished_run(tmp_path / "reference")
    rng = np.random.default_rng(seed)
    kills = sorted(int(k) for k in rng.integers(1, counting.count, size=2))
    # The second kill counts from the start of the resumed invocation, which replays less: keep it early.
    out, where = run_with_kills(tmp_path, monkeypatch, [kills[0], max(1, kills[1] // 3)])
    check_finished_run(out)
    assert all(w is not None for w in where)


@pytest.mark.heavy
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_sigkill_at_random_times_then_resume(tmp_path, seed):
    """Real processes killed with SIGKILL (mid-write included) and resumed by the same command."""
    out = tmp_path / "run"
    cmd = [sys.executable, str(Path(__file__).resolve().parents[3] / "scripts" / "train_teacher.py"), *argv(out)]
    rng = np.random.default_rng(seed)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    for _ in range(2):
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
        time.sleep(float(rng.uniform(6.0, 14.0)))  # imports take a few seconds of this
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env, timeout=600)
    check_finished_run(out)
