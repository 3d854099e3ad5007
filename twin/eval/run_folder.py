"""Run folders: checked before work, never silently overwritten, appended as work completes, resumable.

Used by ``twin eval`` and meant for every command that produces per-item results (``twin validate``,
sweeps). A run folder holds:

=====================  =========================================================================
``config.json``        the resolved configuration (written first; ``resume`` refuses a different one)
``<name>.jsonl``       one JSON record per finished item, appended and flushed as items finish
``<name>.csv``         the same records sorted by key (written at :meth:`RunFolder.finish`)
``summary.json``       the summary, with the config under ``"config"`` (written last)
``provenance.json``    wall-clock, machine, per-segment timings: what differs between runs
=====================  =========================================================================

``summary.json`` holds only what the results determine, so a resumed run's summary is byte-identical
to an uninterrupted run's; timings live in ``provenance.json``. Every file except the journal is
written to a temporary name and renamed (``os.replace``); the journal is appended one whole line per
record, and a torn last line (a kill mid-write) is dropped on resume.

API::

    folder = open_run_folder(path, config, overwrite=False, resume=False, name="episodes", key="episode_id")
    todo = [k for k in all_keys if k not in folder.done]    # resume: what is left
    folder.append([record, ...])          # dicts or dataclasses, each with config's key field
    folder.finish(summary, provenance={...})   # csv, then summary.json last; returns summary.json's path
    folder.records                        # every record so far (loaded + appended), as dicts

``open_run_folder`` raises :class:`RunFolderError` (a ValueError with a one-line message) for a path
that is a file or unwritable, a folder holding results without ``overwrite``/``resume``, both flags
at once, a ``resume`` whose stored config differs, a damaged journal, or a folder in use by another
process (an exclusive lock is held while the folder is open). ``check_run_folder(path, overwrite=,
resume=)`` performs the checks that need no config, before anything is loaded.
``atomic_write_text`` / ``atomic_write_json`` are the rename-into-place writers.
"""

from __future__ import annotations

import csv
import dataclasses
import fcntl
import io
import json
import math
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from twin.paths import OutputPathError, check_output_dir
from twin.provenance import atomic_write_text, code_state, json_default


class RunFolderError(ValueError):
    """A run folder cannot be used as asked (one-line message)."""


CONFIG_FILE, SUMMARY_FILE, PROVENANCE_FILE = "config.json", "summary.json", "provenance.json"


def to_json(obj: Any, *, indent: int | None = 2) -> str:
    """JSON text of `obj` (numpy scalars/arrays, paths and dataclasses allowed); key order kept."""
    return json.dumps(obj, indent=indent, default=json_default)


def canonical(obj: Any) -> Any:
    """`obj` as plain JSON values (tuples -> lists, numpy -> Python), for comparison."""
    return json.loads(json.dumps(obj, default=json_default))


def atomic_write_json(path: str | os.PathLike, obj: Any) -> Path:
    return atomic_write_text(path, to_json(obj) + "\n")


def config_differences(stored: Any, given: Any, prefix: str = "") -> list[str]:
    """Dotted paths where two JSON trees differ, with both values (for one-line errors)."""
    if isinstance(stored, dict) and isinstance(given, dict):
        out: list[str] = []
        for k in sorted(set(stored) | set(given), key=str):
            key = f"{prefix}{k}"
            if k not in stored:
                out.append(f"{key} (not in the folder's config)")
            elif k not in given:
                out.append(f"{key} (only in the folder's config)")
            else:
                out.extend(config_differences(stored[k], given[k], key + "."))
        return out
    same = stored == given or (isinstance(stored, float) and isinstance(given, float)
                               and math.isnan(stored) and math.isnan(given))
    return [] if same else [f"{prefix.rstrip('.')}: folder has {stored!r}, now {given!r}"]


def check_run_folder(path: str | os.PathLike, *, overwrite: bool = False, resume: bool = False,
                     name: str = "episodes") -> Path:
    """The checks of :func:`open_run_folder` that need no config: usable path, flags, existing results.

    Cheap and side-effect free: call it before loading anything, then ``open_run_folder`` (which repeats it).
    """
    if overwrite and resume:
        raise RunFolderError("choose --resume (continue the run) or --overwrite (start again), not both")
    try:
        p = check_output_dir(path)
    except OutputPathError as err:
        raise RunFolderError(str(err)) from err
    existing = [f for f in _run_files(p, name) if f.exists()]
    if existing and not (overwrite or resume):
        raise RunFolderError(f"{p} already holds a run ({', '.join(f.name for f in existing)}); "
                             "pass --resume to continue it or --overwrite to replace it")
    return p


class RunFolder:
    """An open run folder (see the module docstring); build it with :func:`open_run_folder`."""

    def __init__(self, path: Path, config: dict, *, name: str, key: str, records: list[dict], fsync: bool,
                 lock_fd: int) -> None:
        self.path = path
        self.config = config
        self.name = name
        self.key = key
        self.records = records
        self.done = {r[key] for r in records}
        #: Records this process appended (the rest were loaded on resume).
        self.appended = 0
        self._fsync = fsync
        self._lock_fd = lock_fd
        self._journal = open(self.journal_path, "a", newline="")
        #: The code this process runs, read when the folder is opened (before any episode of this segment).
        self.code = code_state()

    @property
    def journal_path(self) -> Path:
        return self.path / f"{self.name}.jsonl"

    @property
    def table_path(self) -> Path:
        return self.path / f"{self.name}.csv"

    def append(self, records: Iterable[Any]) -> None:
        """Append finished records (dicts or dataclasses) as whole lines; a key seen before is an error."""
        lines = []
        batch = []
        for r in records:
            d = canonical(dataclasses.asdict(r) if dataclasses.is_dataclass(r) else dict(r))
            k = d.get(self.key)
            if k is None:
                raise RunFolderError(f"record has no {self.key!r} field: {sorted(d)}")
            if k in self.done:
                raise RunFolderError(f"{self.key} {k!r} is already in {self.journal_path}")
            self.done.add(k)
            batch.append(d)
            lines.append(json.dumps(d) + "\n")
        if not lines:
            return
        # One write of whole lines: a kill can tear at most the last line, which resume drops.
        self._journal.write("".join(lines))
        self._journal.flush()
        if self._fsync:
            os.fsync(self._journal.fileno())
        self.records.extend(batch)
        self.appended += len(batch)

    def sorted_records(self) -> list[dict]:
        return sorted(self.records, key=lambda r: r[self.key])

    def finish(self, summary: dict, *, provenance: dict | None = None) -> Path:
        """Write the sorted table, provenance, and summary.json (config included) last; close the folder."""
        rows = self.sorted_records()
        buf = io.StringIO()
        fields = list(rows[0]) if rows else []
        writer = csv.DictWriter(buf, fieldnames=fields)  # csv default \r\n, as results/ always had
        writer.writeheader()
        writer.writerows(rows)
        atomic_write_text(self.table_path, buf.getvalue())
        if provenance is not None:
            # Which code made the episodes this process ran: a dirty tree's numbers need its modified files.
            atomic_write_json(self.path / PROVENANCE_FILE, {"code": self.code, **provenance})
        out = atomic_write_json(self.path / SUMMARY_FILE, {**summary, "config": self.config})
        self.close()
        return out

    def close(self) -> None:
        if not self._journal.closed:
            self._journal.close()
        if self._lock_fd >= 0:
            os.close(self._lock_fd)  # releases the folder lock
            self._lock_fd = -1

    def __enter__(self) -> RunFolder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _run_files(path: Path, name: str) -> list[Path]:
    return [path / f for f in (CONFIG_FILE, f"{name}.jsonl", f"{name}.csv", SUMMARY_FILE, PROVENANCE_FILE)]


def _load_journal(path: Path, key: str) -> list[dict]:
    """Records of a journal; a torn last line (no newline or not JSON) is cut off the file."""
    if not path.exists():
        return []
    data = path.read_bytes()
    records: list[dict] = []
    good = 0
    seen = set()
    for i, line in enumerate(data.splitlines(keepends=True)):
        try:
            rec = json.loads(line) if line.endswith(b"\n") else None
        except json.JSONDecodeError:
            rec = None
        if rec is None or not isinstance(rec, dict) or key not in rec:
            if good + len(line) == len(data):  # the last line: torn by a kill, drop it
                break
            raise RunFolderError(f"{path} line {i + 1} is damaged (not a whole JSON record with {key!r})")
        if rec[key] in seen:
            raise RunFolderError(f"{path} holds {key} {rec[key]!r} twice")
        seen.add(rec[key])
        records.append(rec)
        good += len(line)
    if good != len(data):
        with open(path, "r+b") as f:
            f.truncate(good)
    return records


def open_run_folder(
    path: str | os.PathLike, config: dict, *, overwrite: bool = False, resume: bool = False,
    name: str = "episodes", key: str = "episode_id", fsync: bool = True,
) -> RunFolder:
    """Check, create or reopen the run folder `path` for `config` (see the module docstring)."""
    p = check_run_folder(path, overwrite=overwrite, resume=resume, name=name)
    config = canonical(config)
    existing = [f for f in _run_files(p, name) if f.exists()]
    p.mkdir(parents=True, exist_ok=True)
    lock_fd = _lock(p)
    try:
        return _open_locked(p, config, existing, overwrite=overwrite, resume=resume, name=name, key=key,
                            fsync=fsync, lock_fd=lock_fd)
    except BaseException:
        os.close(lock_fd)
        raise


def _lock(p: Path) -> int:
    """An exclusive lock on the folder itself (released when the process dies, however it dies)."""
    fd = os.open(p, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as err:
        os.close(fd)
        raise RunFolderError(f"run folder {p} is in use by another process") from err
    return fd


def _open_locked(p: Path, config: dict, existing: list[Path], *, overwrite: bool, resume: bool, name: str,
                 key: str, fsync: bool, lock_fd: int) -> RunFolder:
    stored = None
    if resume and (p / CONFIG_FILE).exists():
        try:
            stored = json.loads((p / CONFIG_FILE).read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as err:
            raise RunFolderError(f"cannot resume {p}: {CONFIG_FILE} is damaged ({err})") from err
        diff = config_differences(stored, config)
        if diff:
            more = f" (+{len(diff) - 3} more)" if len(diff) > 3 else ""
            raise RunFolderError(f"cannot resume {p}: its config differs: {'; '.join(diff[:3])}{more}")
    elif resume and existing:
        raise RunFolderError(f"cannot resume {p}: it has no {CONFIG_FILE}; use --overwrite to start again")
    if overwrite:
        for f in existing:
            f.unlink()
    records = _load_journal(p / f"{name}.jsonl", key) if resume else []
    if stored is None:
        atomic_write_json(p / CONFIG_FILE, config)
    return RunFolder(p, config, name=name, key=key, records=records, fsync=fsync, lock_fd=lock_fd)
