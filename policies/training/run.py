"""A training run's folder: resume state, metrics logs, the wall clock across segments and the commands.

State is saved pickle-free (``policies.checkpoint.pack`` into ``resume.safetensors`` + ``resume.json``,
written atomically). Large companion files (a replay buffer) are written under a name unique to the
save and named in ``resume.json``, so the state and its files always belong to the same moment: a
kill at any point leaves the previous complete save. On resume the logs are cut back to the rows
they had at that save (no rows from discarded work) and the network fingerprint is compared with
the command's (a different architecture is a one-line :class:`ResumeError`).
"""

from __future__ import annotations

import shlex
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from policies.checkpoint import CheckpointError, load_checkpoint, pack, read_metadata, save_checkpoint, unpack
from policies.training.metrics import MetricsLog, open_tensorboard

STATE_STEM = "resume"


class ResumeError(ValueError):
    """A run folder cannot be resumed by this command (different network, damaged state)."""


def git_commit() -> str:
    """The commit of the code that trains (read once, at the start of the run)."""
    from twin.provenance import git_commit as commit

    return commit()


def first_difference(old: Any, new: Any, path: str = "") -> tuple[str, Any, Any] | None:
    """(dotted key, old, new) of the first differing leaf of two JSON trees, or None if equal."""
    if isinstance(old, dict) and isinstance(new, dict):
        for k in list(old) + [k for k in new if k not in old]:
            diff = first_difference(old.get(k), new.get(k), f"{path}.{k}" if path else str(k))
            if diff is not None:
                return diff
        return None
    if isinstance(old, (list, tuple)) and isinstance(new, (list, tuple)) and len(old) == len(new):
        for i, (a, b) in enumerate(zip(old, new, strict=True)):
            diff = first_difference(a, b, f"{path}[{i}]")
            if diff is not None:
                return diff
        return None
    return None if old == new else (path, old, new)


class RunFolder:
    """The folder of one training run (see the module docstring).

    ``fingerprint``: JSON of everything a resumed run must share with the saved one (the network
    architecture, the action space); ``command``: the exact command line, recorded with every save.
    """

    def __init__(self, path: str | Path, *, command: str, fingerprint: dict,
                 tensorboard: bool = True) -> None:
        self.path = Path(path)
        self.path.mkdir(parents=True, exist_ok=True)
        self.command = command
        self.fingerprint = fingerprint
        self.commands: list[str] = []
        self.git_commit = git_commit()
        self.logs: dict[str, MetricsLog] = {}
        self.writer = None
        self._tensorboard = tensorboard
        self._elapsed_before_s = 0.0
        self._segment_start = time.monotonic()
        self._saves = 0
        self._files: dict[str, str] = {}

    # clock --------------------------------------------------------------------------------------
    def minutes(self) -> float:
        """Training wall-clock minutes over all segments of the run (resumed ones included)."""
        return (self._elapsed_before_s + time.monotonic() - self._segment_start) / 60.0

    # logs ---------------------------------------------------------------------------------------
    def log(self, name: str, *, step_key: str = "updates") -> MetricsLog:
        """The metrics log ``<name>.csv`` of this run (created on first append)."""
        if name not in self.logs:
            self.logs[name] = MetricsLog(self.path / f"{name}.csv", step_key=step_key, prefix=name,
                                         writer=self.writer)
        return self.logs[name]

    def start(self, *, step: int = 0) -> None:
        """Begin this invocation's segment: TensorBoard (events from `step` on purged) and the command history."""
        if self._tensorboard and self.writer is None:
            self.writer = open_tensorboard(self.path / "tensorboard", purge_step=step or None)
            for log in self.logs.values():
                log.writer = self.writer
        self.commands.append(f"{self.command}  # started at {self.minutes():.2f} training minutes")

    # state --------------------------------------------------------------------------------------
    def has_state(self) -> bool:
        return (self.path / f"{STATE_STEM}.json").is_file()

    def save(self, state: dict, meta: dict, *, files: dict[str, Callable[[Path], None]] | None = None) -> None:
        """Save `state` (nested tensors, state_dicts, RNG states, JSON scalars) and `meta` (JSON).

        `files`: name -> writer(path) of companion files (e.g. the replay buffer); each is written
        to a fresh path, the state's JSON names it, and the previous save's file is removed after.
        """
        self._saves += 1
        written = {}
        for name, write in (files or {}).items():
            stem, dot, ext = name.partition(".")
            target = self.path / f"{stem}.{self._saves:06d}{dot}{ext}"  # e.g. replay.000007.npz
            write(target)
            written[name] = target.name
        tree, tensors = pack(state)
        full = {
            **meta, "tree": tree, "elapsed_s": self.minutes() * 60.0, "commands": self.commands,
            "fingerprint": self.fingerprint, "git_commit": self.git_commit, "files": written,
            "log_rows": {name: len(log) for name, log in self.logs.items()},
        }
        save_checkpoint(self.path / STATE_STEM, tensors, full)
        for name, old in self._files.items():
            if old != written.get(name):
                (self.path / old).unlink(missing_ok=True)
        self._files = written

    def load(self, *, legacy_fingerprint: Callable[[dict], dict] | None = None) -> tuple[dict, dict] | None:
        """(state, meta) of the last save, or None when the folder has none.

        Restores the clock and the command history, cuts the logs back to the save and checks the
        fingerprint (a folder written before fingerprints existed is checked through
        `legacy_fingerprint(meta)`).
        """
        if not self.has_state():
            return None
        try:
            meta = read_metadata(self.path / STATE_STEM)
        except CheckpointError as err:
            raise ResumeError(f"cannot resume {self.path}: {err}") from None
        saved = meta.get("fingerprint")
        if saved is None and legacy_fingerprint is not None:
            saved = legacy_fingerprint(meta)
        if saved is not None:
            diff = first_difference(saved, self.fingerprint)
            if diff is not None:
                key, old, new = diff
                raise ResumeError(
                    f"cannot resume {self.path}: it was trained with {key}={old!r}, this command asks for {new!r} "
                    "(use another --out-dir, or --no-resume to start over)")
        try:
            tensors, meta = load_checkpoint(self.path / STATE_STEM)
        except CheckpointError as err:
            raise ResumeError(f"cannot resume {self.path}: {err}") from None
        state = unpack(meta["tree"], tensors)
        self._elapsed_before_s = float(meta["elapsed_s"])
        self._segment_start = time.monotonic()
        self.commands = list(meta.get("commands", []))
        self._files = dict(meta.get("files", {}))
        self._saves = max([int(n.split(".")[1]) for n in self._files.values()] + [0])
        for name, kept in self._files.items():  # files of a save that was killed before its JSON landed
            stem, dot, ext = name.partition(".")
            for orphan in self.path.glob(f"{stem}.[0-9][0-9][0-9][0-9][0-9][0-9]{dot}{ext}"):
                if orphan.name != kept:
                    orphan.unlink()
        rows = meta.get("log_rows")
        for name, log in self.logs.items():
            if rows is not None:
                log.truncate(int(rows.get(name, 0)))
            else:  # folders saved before row counts: drop rows logged after the save's clock
                keep = [r for r in log.rows() if float(r.get("minutes", 0) or 0) <= self._elapsed_before_s / 60 + 1e-6]
                log.truncate(len(keep))
        return state, meta

    def file(self, name: str, meta: dict, *, legacy: str | None = None) -> Path | None:
        """The companion file `name` of the loaded save (or the pre-companion `legacy` file name)."""
        stored = meta.get("files", {}).get(name)
        if stored is not None:
            return self.path / stored
        if legacy is not None and (self.path / legacy).is_file():
            return self.path / legacy
        return None


def command_line(script: str, argv: list[str]) -> str:
    """The exact command of a run, as recorded in its checkpoints."""
    return "python " + " ".join(shlex.quote(a) for a in [script, *argv])
