"""results.csv: rows streamed to disk as they arrive, then written in grid order.

Rows are appended to ``results.partial.csv`` (header first, flushed per row,
so a crash or a kill keeps every finished row); the main process keeps only
each row's byte offset and length (12 bytes an episode). ``results.csv`` is
then written in grid order from the offsets, so two executors give the same
file whatever order episodes finished in. ``--resume`` reads both files.
"""

from __future__ import annotations

import csv
import io
import os
from collections.abc import Iterator
from pathlib import Path

import numpy as np

PARTIAL = "results.partial.csv"
FINAL = "results.csv"


def csv_line(values: list[str]) -> bytes:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow(values)
    return buf.getvalue().encode()


def read_rows(path: Path) -> Iterator[dict[str, str]]:
    """Rows of a results file (nothing when it is missing); a torn last line is skipped."""
    if not path.is_file():
        return
    with path.open(newline="", encoding="utf-8", errors="replace") as fh:
        for row in csv.DictReader(fh):
            if row.get("index") not in (None, "") and row.get("config_hash") not in (None, ""):
                yield row


def previous_rows(out: Path) -> dict[int, dict[str, str]]:
    """The rows of an earlier (finished, interrupted or killed) run in ``out``, by index."""
    rows: dict[int, dict[str, str]] = {}
    for name in (FINAL, PARTIAL):
        for r in read_rows(out / name):
            try:
                rows[int(r["index"])] = r
            except ValueError:
                continue
    return rows


class RowStore:
    """Streams rows to the partial file; :meth:`finish` writes results.csv in index order."""

    def __init__(self, out: Path, columns: list[str], size: int, keep: dict[int, dict[str, str]]) -> None:
        self.out, self.columns = out, columns
        self.offsets = np.full(size, -1, dtype=np.int64)
        self.lengths = np.zeros(size, dtype=np.int32)
        tmp = out / (PARTIAL + ".tmp")
        self.fh = tmp.open("wb")
        self.fh.write(csv_line(columns))
        for i in sorted(keep):
            if 0 <= i < size:
                self._write(i, keep[i])
        self.fh.flush()
        os.replace(tmp, out / PARTIAL)  # the old rows are safe in the new file before it replaces the old

    def _write(self, index: int, row: dict[str, str]) -> None:
        line = csv_line([row.get(c, "") or "" for c in self.columns])
        self.offsets[index] = self.fh.tell()
        self.lengths[index] = len(line)
        self.fh.write(line)

    def add(self, index: int, row: dict[str, str]) -> None:
        self._write(index, row)
        self.fh.flush()

    def __contains__(self, index: int) -> bool:
        return bool(self.offsets[index] >= 0)

    @property
    def count(self) -> int:
        return int(np.count_nonzero(self.offsets >= 0))

    def finish(self) -> Path:
        """results.csv in index order (atomically), then the partial file goes."""
        self.fh.close()
        final, tmp = self.out / FINAL, self.out / (FINAL + ".tmp")
        with (self.out / PARTIAL).open("rb") as src, tmp.open("wb") as dst:
            dst.write(csv_line(self.columns))
            for i in np.flatnonzero(self.offsets >= 0):
                src.seek(int(self.offsets[i]))
                dst.write(src.read(int(self.lengths[i])))
        os.replace(tmp, final)
        (self.out / PARTIAL).unlink()
        return final
