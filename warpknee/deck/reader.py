"""Typed, validated access to a parsed TOML deck."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import tomllib

from warpknee.deck.errors import DeckError

_MISSING = object()


class Table:
    """A TOML table that remembers its path, checks types and rejects unknown keys."""

    def __init__(self, file: str, path: str, data: dict[str, Any]) -> None:
        if not isinstance(data, dict):
            raise DeckError(file, path, data, "expected a table")
        self.file, self.path, self.data = file, path, data
        self._used: set[str] = set()
        self._children: list[Table] = []  # the tables read from this one, checked by finish()

    def key(self, name: str) -> str:
        return f"{self.path}.{name}" if self.path else name

    def error(self, name: str, message: str) -> DeckError:
        return DeckError(self.file, self.key(name), self.data.get(name), message)

    def has(self, name: str) -> bool:
        return name in self.data

    def raw(self, name: str, default: Any = _MISSING) -> Any:
        self._used.add(name)
        if name not in self.data:
            if default is _MISSING:
                raise DeckError(self.file, self.key(name), None, "is required")
            return default
        return self.data[name]

    def number(self, name: str, default: Any = _MISSING, positive: bool = False, min_value: float | None = None):
        v = self.raw(name, default)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise self.error(name, "expected a finite number")
        if positive and v <= 0:
            raise self.error(name, "must be positive")
        if min_value is not None and v < min_value:
            raise self.error(name, f"must be at least {min_value}")
        return float(v)

    def integer(self, name: str, default: Any = _MISSING, min_value: int = 0, max_value: int | None = None) -> int:
        v = self.raw(name, default)
        if isinstance(v, bool) or not isinstance(v, int) or v < min_value:
            raise self.error(name, f"expected an integer >= {min_value}")
        if max_value is not None and v > max_value:
            raise self.error(name, f"expected an integer <= {max_value:,}")
        return int(v)

    def string(self, name: str, default: Any = _MISSING, choices: tuple[str, ...] | None = None) -> str:
        v = self.raw(name, default)
        if not isinstance(v, str):
            raise self.error(name, "expected a string")
        if choices is not None and v not in choices:
            raise self.error(name, f"expected one of {', '.join(choices)}")
        return v

    def vector(self, name: str, length: int = 3, default: Any = _MISSING, positive: bool = False) -> list[float]:
        v = self.raw(name, default)
        ok = isinstance(v, list) and len(v) == length
        ok = ok and all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in v)
        if not ok:
            raise self.error(name, f"expected a list of {length} numbers")
        if positive and min(v) <= 0:
            raise self.error(name, "entries must be positive")
        return [float(x) for x in v]

    def table(self, name: str, default: Any = _MISSING) -> Table:
        v = self.raw(name, default)
        child = Table(self.file, self.key(name), v)
        self._children.append(child)
        return child

    def tables(self, name: str) -> list[Table]:
        """An array of tables (``[[name]]``); missing means empty."""
        v = self.raw(name, [])
        if not isinstance(v, list):
            raise self.error(name, "expected an array of tables ([[...]])")
        children = [Table(self.file, f"{self.key(name)}[{i}]", t) for i, t in enumerate(v)]
        self._children.extend(children)
        return children

    def integers(self, name: str, default: Any = _MISSING, min_value: int = 0) -> list[int]:
        """A list of whole numbers (node or element ids): 1.9 is refused, not truncated to 1."""
        v = self.raw(name, default)
        ok = isinstance(v, list) and all(isinstance(x, int) and not isinstance(x, bool) for x in v)
        if not ok:
            bad = next((x for x in v if not isinstance(x, int) or isinstance(x, bool)), v) if isinstance(v, list) else v
            raise self.error(name, f"expected a list of whole numbers, got {bad!r}")
        if any(x < min_value for x in v):
            raise self.error(name, f"entries must be at least {min_value}")
        return list(v)

    def items(self) -> list[tuple[str, Any]]:
        self._used.update(self.data)
        return list(self.data.items())

    def finish(self) -> None:
        """Reject keys nobody asked for (typos must not pass silently), here and in every table
        read from this one, at any depth (``E = { linear = {...}, typo = 1 }``)."""
        extra = sorted(set(self.data) - self._used)
        if extra:
            raise DeckError(self.file, self.key(extra[0]), self.data[extra[0]], "unknown key")
        for child in self._children:
            child.finish()


def read_toml_file(path: str | Path, what: str) -> Table:
    """The TOML file at ``path`` as its root table; a missing file or bad syntax is a DeckError
    naming the file (``what``: "configuration file", "study file", ...)."""
    path = Path(path)
    file = str(path)
    if not path.is_file():
        raise DeckError(file, "(file)", None, f"no such {what}")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise DeckError(file, "(syntax)", None, str(exc)) from None
    return Table(file, "", data)
