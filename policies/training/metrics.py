"""Metrics logs of a training run: CSV files (columns the union of all rows) plus TensorBoard scalars."""

from __future__ import annotations

import csv
import io
from pathlib import Path

from twin.provenance import atomic_write_text


class MetricsLog:
    """One CSV table that grows a row per :meth:`append`; columns appear as new keys do.

    Rows are appended (a kill can tear only the last line); :meth:`truncate` rewrites the file
    atomically with its first rows, which is how a resumed run drops the rows of discarded work.
    With a TensorBoard ``writer``, numeric values also go to ``<prefix>/<key>`` at ``step_key``.
    """

    def __init__(self, path: str | Path, *, step_key: str = "updates", prefix: str | None = None,
                 writer=None) -> None:
        self.path = Path(path)
        self.step_key = step_key
        self.prefix = prefix or self.path.stem
        self.writer = writer

    def rows(self) -> list[dict[str, str]]:
        """The complete rows written so far (a torn last line, missing columns, is dropped)."""
        if not self.path.is_file():
            return []
        text = self.path.read_text()
        if text and not text.endswith("\n"):
            text = text[: text.rfind("\n") + 1]  # a torn last line (killed mid-write)
        reader = csv.DictReader(io.StringIO(text, newline=""))
        return [r for r in reader if None not in r.values() and None not in r]

    def __len__(self) -> int:
        return len(self.rows())

    def header(self) -> list[str]:
        if not self.path.is_file():
            return []
        with open(self.path, newline="") as f:
            return next(csv.reader(f), [])

    def append(self, row: dict) -> None:
        header = self.header()
        if not header or any(k not in header for k in row) or self._torn():
            # New columns (a phase starts logging new values): rewrite with the union of columns.
            old = self.rows()
            header = header + [k for k in row if k not in header]
            self._rewrite(old, header)
        with open(self.path, "a", newline="") as f:
            csv.DictWriter(f, fieldnames=header, lineterminator="\n").writerow(row)
            f.flush()
        if self.writer is not None:
            step = int(float(row.get(self.step_key, 0) or 0))
            for k, v in row.items():
                if isinstance(v, (int, float)) and not isinstance(v, bool) and k != self.step_key:
                    self.writer.add_scalar(f"{self.prefix}/{k}", v, global_step=step)
            self.writer.flush()

    def truncate(self, num_rows: int) -> int:
        """Keep the first `num_rows` complete rows (atomic rewrite); returns how many rows were dropped."""
        rows = self.rows()
        if not self.path.is_file():
            return 0
        header = self.header()
        dropped = max(len(rows) - num_rows, 0)
        if dropped or self._torn():
            self._rewrite(rows[:num_rows], header)
        return dropped

    def _torn(self) -> bool:
        """Whether the file ends inside a line (a write was killed): the next append rewrites it first."""
        if not self.path.is_file() or self.path.stat().st_size == 0:
            return False
        with open(self.path, "rb") as f:
            f.seek(-1, 2)
            return f.read(1) != b"\n"

    def _rewrite(self, rows: list[dict], header: list[str]) -> None:
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=header, lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(self.path, buf.getvalue())


def open_tensorboard(log_dir: str | Path, *, purge_step: int | None = None):
    """A TensorBoard SummaryWriter under `log_dir` when tensorboard is installed, else None.

    `purge_step`: on resume, events at or after this step (written by the discarded work) are
    hidden, as TensorBoard does after a crash.
    """
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:
        return None
    return SummaryWriter(log_dir=str(log_dir), purge_step=purge_step)
