"""The config reader: TOML tables read key by key, every problem kept with its file, key and line
(companion.errors.ConfigError), numbers checked for type and range."""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, TypeVar

from companion.errors import ConfigError, ConfigErrors

T = TypeVar("T")


class Lines:
    """Best-effort map from a dotted key path to its line in the TOML text."""

    _header = re.compile(r"^\s*(\[\[?)\s*([A-Za-z0-9_.\- ]+?)\s*\]\]?\s*(#.*)?$")
    _key = re.compile(r"^\s*([A-Za-z0-9_\-]+)\s*=")

    def __init__(self, text: str) -> None:
        self.index: dict[str, int] = {}
        counts: dict[str, int] = {}
        section = ""
        for no, line in enumerate(text.splitlines(), start=1):
            m = self._header.match(line)
            if m:
                name = m.group(2).replace(" ", "")
                if m.group(1) == "[[":
                    # Array-of-tables: "vehicle" -> "vehicle[0]", nested "vehicle.faults" too.
                    n = counts.get(name, 0)
                    counts[name] = n + 1
                    section = f"{name}[{n}]"
                else:
                    parent, _, leaf = name.rpartition(".")
                    if parent and parent in counts:
                        section = f"{parent}[{counts[parent] - 1}].{leaf}"
                    else:
                        section = name
                self.index.setdefault(section, no)
                continue
            k = self._key.match(line)
            if k:
                self.index.setdefault(f"{section}.{k.group(1)}" if section else k.group(1), no)

    def line(self, key: str) -> int | None:
        """Return the line of ``key`` or of its nearest enclosing table."""
        while key:
            if key in self.index:
                return self.index[key]
            if key.endswith("]") and "[" in key:  # an item of an inline array: the array's key
                key = key[:key.rindex("[")]
                continue
            key = key.rpartition(".")[0] if "." in key else ""
        return None


class Reader:
    """Typed access to one TOML table; records every error instead of raising at the first."""

    def __init__(self, ctx: Context, table: dict[str, Any], path: str) -> None:
        self.ctx = ctx
        self.table = table
        self.path = path
        self.used: set[str] = set()

    def key(self, name: str) -> str:
        return f"{self.path}.{name}" if self.path else name

    def error(self, name: str, message: str) -> None:
        self.ctx.error(self.key(name), message)

    def _get(self, name: str, default: T, kind: str, ok: Callable[[Any], bool]) -> T:
        self.used.add(name)
        if name not in self.table:
            return default
        value = self.table[name]
        if not ok(value):
            self.error(name, f"expected {kind}, got {_describe(value)}")
            return default
        return value  # type: ignore[no-any-return]

    def number(
        self,
        name: str,
        default: float,
        *,
        lo: float | None = None,
        hi: float | None = None,
        lo_open: bool = False,
        hi_open: bool = False,
    ) -> float:
        if name in self.table and not _is_number(self.table[name]):
            self.used.add(name)
            self.error(name, f"expected a number, got {_describe(self.table[name])}")
            return default
        value = float(self._get(name, default, "a number", _is_number))
        if name in self.table and not math.isfinite(value):
            self.error(name, f"expected a finite number, got {value}")
            return default
        if lo is not None and (value <= lo if lo_open else value < lo):
            self.error(name, f"expected a value {'>' if lo_open else '>='} {lo:g}, got {value:g}")
            return default
        if hi is not None and (value >= hi if hi_open else value > hi):
            self.error(name, f"expected a value {'<' if hi_open else '<='} {hi:g}, got {value:g}")
            return default
        return value

    def integer(self, name: str, default: int, *, lo: int, hi: int) -> int:
        value = self._get(name, default, "an integer", _is_int)
        if not lo <= value <= hi:
            self.error(name, f"expected an integer in [{lo}, {hi}], got {value}")
            return default
        return value

    def required_integer(self, name: str, *, lo: int, hi: int) -> int | None:
        if name not in self.table:
            self.used.add(name)
            self.error(name, "is required")
            return None
        return self.integer(name, lo, lo=lo, hi=hi)

    def string(self, name: str, default: str) -> str:
        return self._get(name, default, "a string", lambda v: isinstance(v, str))

    def boolean(self, name: str, default: bool) -> bool:
        return self._get(name, default, "true or false", lambda v: isinstance(v, bool))

    def choice(self, name: str, default: str, options: tuple[str, ...]) -> Any:
        value = self.string(name, default)
        if value not in options:
            self.error(name, f"expected one of {', '.join(repr(o) for o in options)}, got {value!r}")
            return default
        return value

    def sub(self, name: str) -> Reader | None:
        self.used.add(name)
        if name not in self.table:
            return None
        value = self.table[name]
        if not isinstance(value, dict):
            self.error(name, f"expected a table, got {_describe(value)}")
            return None
        return Reader(self.ctx, value, self.key(name))

    def tables(self, name: str) -> Iterator[Reader]:
        self.used.add(name)
        if name not in self.table:
            return
        value = self.table[name]
        if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
            self.error(name, f"expected an array of tables ([[{name}]]), got {_describe(value)}")
            return
        for i, item in enumerate(value):
            yield Reader(self.ctx, item, f"{self.key(name)}[{i}]")

    def done(self) -> None:
        for name in self.table:
            if name not in self.used:
                self.error(name, "unknown key")


class Context:
    def __init__(self, file: str, text: str) -> None:
        self.file = file
        self.lines = Lines(text)
        self.errors: list[ConfigError] = []

    def error(self, key: str, message: str) -> None:
        self.errors.append(ConfigError(self.file, key, message, self.lines.line(key)))


def _is_number(v: object) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _is_int(v: object) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _describe(v: object) -> str:
    if isinstance(v, bool):
        return f"boolean {str(v).lower()}"
    if isinstance(v, dict):
        return "a table"
    if isinstance(v, list):
        return "an array"
    if isinstance(v, str):
        return f"string {v!r}"
    return f"{type(v).__name__} {v!r}"


def read_text(p: Path) -> str:
    try:
        return p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigErrors([ConfigError(str(p), "", f"cannot read: {exc.strerror}")]) from None
    except UnicodeDecodeError:
        raise ConfigErrors([ConfigError(str(p), "", "not UTF-8 text")]) from None
