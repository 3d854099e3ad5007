"""The typed command line of the training scripts (policies.training.cli) and train_teacher's flags."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from policies.training import cli
from policies.training.teacher import Args, parse_args


@dataclass
class Toy:
    """Arguments of a toy run."""

    seed: int = 0
    """master seed"""
    rate_hz: float = 4.0
    """how often, per
    second"""
    smoke: bool = False
    """tiny sizes"""
    resume: bool = True
    """continue a run folder"""
    name: str = "run"
    """run name"""
    internal: dict = field(default_factory=dict, metadata={"cli": False})
    """filled in by the script"""

    def __post_init__(self) -> None:
        if not self.rate_hz > 0:
            raise ValueError(f"Toy.rate_hz must be positive, got {self.rate_hz}")


def test_fields_become_typed_options_with_their_docstrings():
    args = cli.parse(Toy, ["--seed", "3", "--rate-hz", "2.5", "--smoke", "--no-resume", "--name", "x"], prog="toy")
    assert args == Toy(seed=3, rate_hz=2.5, smoke=True, resume=False, name="x")
    assert cli.parse(Toy, [], prog="toy") == Toy()
    assert cli.field_docs(Toy)["rate_hz"] == "how often, per second"


@pytest.mark.parametrize("argv, words", [
    (["--rate-hz", "-1"], "Toy.rate_hz must be positive, got -1.0"),
    (["--seed", "three"], "--seed"),
    (["--bogus"], "--bogus"),
    (["--internal", "{}"], "--internal"),  # internal fields are not options
    (["extra"], "extra"),
])
def test_bad_input_is_one_line_and_exit_2(argv, words, capsys):
    with pytest.raises(SystemExit) as exit_:
        cli.parse(Toy, argv, prog="toy")
    assert exit_.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("toy: error:") and words in err


def test_train_teacher_flags_keep_their_names_and_types():
    args = parse_args(["--num-envs", "7", "--q-coef", "1.5", "--no-resume", "--visibility", "visible",
                       "--max-minutes", "55", "--critic-layernorm", "--actor-ema", "0.9995", "--explore-noise", "0.1",
                       "--explore-noise-final", "0.0", "--out-dir", "runs/teacher_ln", "--ship", "runs/x/shipped"])
    assert args.num_envs == 7 and args.q_coef == 1.5 and args.resume is False and args.visibility == "visible"
    assert args.teacher["critic_layernorm"] is True  # filled in, not a flag
    assert parse_args([]) == Args()


def test_train_teacher_help_shows_defaults_but_no_internal_sentinel():
    script = Path(__file__).resolve().parents[3] / "scripts" / "train_teacher.py"
    out = subprocess.run([sys.executable, str(script), "--help"], capture_output=True, text=True, timeout=120,
                         env={"COLUMNS": "200", "PATH": "/usr/bin:/bin", "TERM": "dumb"})
    assert out.returncode == 0, out.stderr
    assert "--max-minutes" in out.stdout and "--critic-layernorm" in out.stdout and "55.0" in out.stdout
    assert "<factory>" not in out.stdout and "--teacher" not in out.stdout and "MISSING" not in out.stdout
