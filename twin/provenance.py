"""Where a result came from, and how result files are written: one source for eval, training and scripts.

``provenance()`` gives the commit, whether the tree was dirty, the machine and the package
versions; ``write_json`` / ``write_csv`` write a file under a temporary name and rename it, so a
reader never sees half a file and an interrupted write leaves the previous version intact.
"""

from __future__ import annotations

import csv
import importlib.metadata as md
import io
import json
import os
import platform
import subprocess
import tempfile
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

#: Packages whose versions travel with every measurement.
PACKAGES = ("numpy", "numba", "scipy", "torch", "mujoco", "dm-control", "onnxruntime", "rerun-sdk", "optuna")
_REPO = Path(__file__).resolve().parent.parent


def git_commit(repo: Path = _REPO) -> str:
    """The checked-out commit (40 hex digits), or "unknown" outside a git checkout."""
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], cwd=repo, capture_output=True, text=True,
                              check=True).stdout.strip()
    except (subprocess.CalledProcessError, FileNotFoundError, NotADirectoryError):
        return "unknown"


def git_modified_files(repo: Path = _REPO) -> list[str] | None:
    """Tracked files that differ from the commit (None outside a git checkout)."""
    try:
        out = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=repo,
                             capture_output=True, text=True, check=True).stdout
    except (subprocess.CalledProcessError, FileNotFoundError, NotADirectoryError):
        return None
    return [line[3:] for line in out.splitlines() if line.strip()]


def git_dirty(repo: Path = _REPO) -> bool | None:
    """True when tracked files differ from the commit (None outside a git checkout)."""
    files = git_modified_files(repo)
    return None if files is None else bool(files)


def code_state() -> dict:
    """The code a process runs: commit, dirty flag and the modified tracked files (read once, when called)."""
    files = git_modified_files()
    return {"commit": git_commit(), "dirty": None if files is None else bool(files), "modified_files": files}


def machine_info() -> dict:
    """Where a number was measured: CPU, cores, Python, key package versions, load average."""
    versions = {}
    for pkg in PACKAGES:
        try:
            versions[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            pass
    cpu = platform.processor()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(),
            "platform": platform.platform(), "packages": versions,
            "load_average_1min": os.getloadavg()[0]}


def provenance() -> dict:
    """Commit, dirty flag and machine of the current process, for any JSON a run writes."""
    return {"commit": git_commit(), "dirty": git_dirty(), "machine": machine_info()}


def atomic_write_text(path: Path | str, text: str) -> Path:
    """Write `text` to `path` through a temporary file in the same folder and an atomic rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", newline="") as f:  # the text exactly as given (CSV rows keep their CRLF)
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_json(path: Path | str, data, *, indent: int = 2) -> Path:
    """Atomically write `data` as JSON (NaN written as null-free JSON numbers are kept as NaN)."""
    return atomic_write_text(path, json.dumps(data, indent=indent, default=json_default) + "\n")


def write_csv(path: Path | str, rows: Iterable[Mapping], fieldnames: Sequence[str] | None = None) -> Path:
    """Atomically write `rows` (mappings) as a CSV table; columns default to the first row's keys."""
    rows = list(rows)
    if fieldnames is None:
        fieldnames = list(rows[0]) if rows else []
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(fieldnames), lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return atomic_write_text(path, buf.getvalue())


def json_default(obj):
    """JSON fallback for numpy scalars and arrays, paths and dataclasses (``json.dumps(default=...)``)."""
    import dataclasses

    import numpy as np

    if isinstance(obj, (np.floating, np.integer, np.bool_)):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return dataclasses.asdict(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")
