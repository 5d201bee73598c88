"""OpenSim Storage and motion files (``.sto``, ``.mot``): read and write.

The text format: header lines up to ``endheader`` (a name line, ``version=1``, ``nRows=``,
``nColumns=``, ``inDegrees=yes|no``; some writers use ``nRows 5150`` without ``=``), then one
line of tab-separated column labels, the first ``time``, then one row of numbers per time.
The numbers keep the file's units: seconds, then whatever each column holds (angles in degrees
when ``inDegrees=yes``, moments in N m, forces in N, positions in m).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


class StorageError(ValueError):
    """A bad Storage or motion file: the message names the file, the line and what is wrong."""


@dataclass
class Storage:
    """One Storage table: ``data[:, 0]`` is time (s); ``columns[0]`` is ``time``."""

    name: str
    columns: list[str]
    data: np.ndarray
    in_degrees: bool
    source: str = ""
    header: dict[str, str] = field(default_factory=dict)

    @property
    def time(self) -> np.ndarray:
        return self.data[:, 0]

    def has(self, column: str) -> bool:
        return column in self.columns

    def column(self, name: str) -> np.ndarray:
        if name not in self.columns:
            raise StorageError(f"{self.source}: no column {name!r}")
        return self.data[:, self.columns.index(name)]

    def at(self, name: str, t: float) -> float:
        """The column linearly interpolated at time t (s); t must lie within the file's times."""
        time = self.time
        if not time[0] - 1e-9 <= t <= time[-1] + 1e-9:
            raise StorageError(f"{self.source}: time {t:.4f} s lies outside the file's {time[0]:.4f}..{time[-1]:.4f} s")
        return float(np.interp(t, time, self.column(name)))


def _header_value(line: str) -> tuple[str, str] | None:
    if "=" in line:
        key, _, value = line.partition("=")
        return key.strip(), value.strip()
    parts = line.split()
    if len(parts) == 2 and parts[0] in ("nRows", "nColumns", "version", "inDegrees"):
        return parts[0], parts[1]
    return None


def read_storage(path: str | Path) -> Storage:
    """Read a ``.sto`` or ``.mot`` file; errors name the file and the line."""
    path = Path(path)
    source = str(path)
    try:
        lines = path.read_text(encoding="utf-8-sig").splitlines()
    except UnicodeDecodeError as exc:
        raise StorageError(f"{source}: not text (byte {exc.start} is {exc.object[exc.start]:#04x})") from None
    except FileNotFoundError:
        raise StorageError(f"{source}: no such file") from None
    end = next((i for i, line in enumerate(lines) if line.strip().lower() == "endheader"), None)
    if end is None:
        raise StorageError(f"{source}: no 'endheader' line (not an OpenSim Storage or motion file)")
    header: dict[str, str] = {}
    name = ""
    for i, line in enumerate(lines[:end]):
        kv = _header_value(line)
        if kv is not None:
            header[kv[0]] = kv[1]
        elif i == 0 and line.strip():
            name = line.strip()
    if end + 1 >= len(lines) or not lines[end + 1].strip():
        raise StorageError(f"{source}: no column labels after 'endheader' (line {end + 2})")
    labels_line = lines[end + 1]
    columns = [c.strip() for c in (labels_line.split("\t") if "\t" in labels_line else labels_line.split())]
    columns = [c for c in columns if c]
    if columns[0].lower() != "time":
        raise StorageError(f"{source}: line {end + 2}: the first column is {columns[0]!r}, not 'time'")
    if len(set(columns)) != len(columns):
        twice = sorted({c for c in columns if columns.count(c) > 1})
        raise StorageError(f"{source}: line {end + 2}: column(s) {', '.join(twice)} appear twice")
    rows = []
    for k, line in enumerate(lines[end + 2 :], start=end + 3):
        if not line.strip():
            continue
        values = line.split()
        if len(values) != len(columns):
            raise StorageError(f"{source}: line {k} has {len(values)} values where {len(columns)} columns are labelled")
        try:
            rows.append([float(v) for v in values])
        except ValueError:
            bad = next(v for v in values if not _is_number(v))
            col = columns[values.index(bad)]
            raise StorageError(f"{source}: line {k}, column {col} = {bad!r} is not a number") from None
    if not rows:
        raise StorageError(f"{source}: no rows of data")
    data = np.asarray(rows, dtype=np.float64)
    if np.any(np.diff(data[:, 0]) <= 0.0):
        k = int(np.argmax(np.diff(data[:, 0]) <= 0.0))
        raise StorageError(
            f"{source}: time does not increase at row {k + 2} ({data[k + 1, 0]!r} s after {data[k, 0]!r} s)"
        )
    in_degrees = header.get("inDegrees", "no").strip().lower() in ("yes", "true", "1")
    return Storage(name or path.stem, columns, data, in_degrees, source, header)


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def format_storage(name: str, columns: list[str], rows: list[list[float]], in_degrees: bool = False) -> str:
    """Storage version 1 text: the header, tab-separated labels (``time`` first) and rows."""
    if not columns or columns[0] != "time":
        raise ValueError(f"a Storage table's first column must be 'time', not {columns[:1]}")
    for c in columns:
        if not c or any(ch.isspace() for ch in c):
            raise ValueError(f"Storage column label {c!r} is empty or holds white space")
    lines = [
        name,
        "version=1",
        f"nRows={len(rows)}",
        f"nColumns={len(columns)}",
        f"inDegrees={'yes' if in_degrees else 'no'}",
        "endheader",
        "\t".join(columns),
    ]
    for row in rows:
        if len(row) != len(columns):
            raise ValueError(f"a row of {len(row)} values for {len(columns)} columns")
        # repr keeps every digit, so a table reads back exactly
        lines.append("\t".join(repr(float(v)) for v in row))
    return "\n".join(lines) + "\n"
