"""TOML files read with the line of every key: the one reader behind scenarios, missions
and campaigns, so that each of them reports a bad value as ``file:line: field: rule``.

``tomllib`` parses but forgets positions; :func:`line_index` recovers them from the
text (table headers, arrays of tables, dotted keys, inline tables), and
:class:`TomlDocument` pairs the parsed data with that index. Validators work on the
plain data and name fields by their dotted path (``obstacles[0].motion.omega``); the
file's entry point turns such a path into a line with :meth:`TomlDocument.line`
(falling back to the nearest enclosing table when the key itself is not written,
e.g. a required key that is missing).

Standard library only (``tomli`` on Python 3.10).
"""

from __future__ import annotations

import dataclasses
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

__all__ = [
    "TomlDocument",
    "TomlError",
    "dataclass_defaults",
    "line_index",
    "lookup_line",
    "parse_toml",
    "read_toml",
]


class TomlError(ValueError):
    """A TOML file breaks a rule: ``file``, ``line`` (1-based or None), ``field``, ``rule``.

    ``str()`` is ``file:line: field: rule``, leaving out what is not known (``file: rule``
    for a file that cannot be read), one line, fit for a command line's stderr.
    """

    def __init__(
        self, file: str | None, field_path: str, rule: str, line: int | None = None
    ) -> None:
        self.file = file
        self.field = field_path
        self.rule = rule
        self.line = line
        super().__init__(format_location(file, line, field_path, rule))

    @property
    def path(self) -> str:
        """The dotted field path (alias of ``field``)."""
        return self.field


def format_location(file: str | None, line: int | None, field_path: str, rule: str) -> str:
    """``file:line: field: rule`` with whatever of file and line is known."""
    parts = [f"{file}:{line}" if file and line else file, field_path or None, rule]
    return ": ".join(p for p in parts if p)


# ---------------------------------------------------------------------------
# Where each key is written
# ---------------------------------------------------------------------------

_HEADER = re.compile(r"^\s*(\[\[?)\s*([^\]]+?)\s*\]\]?\s*(#.*)?$")
_KEY = re.compile(r"^\s*([A-Za-z0-9_\-\"'.]+)\s*=")
_INLINE_KEY = re.compile(r"([A-Za-z0-9_\-]+)\s*=")


def _unquote(part: str) -> str:
    return part.strip().strip("\"'")


def line_index(text: str) -> dict[str, int]:
    """Dotted paths (``vehicles[1].curve.radius``) -> the line where they are written."""
    index: dict[str, int] = {}
    arrays: dict[str, int] = {}
    prefix = ""

    def resolve(parts: list[str]) -> str:
        res = ""
        for part in parts:
            res = f"{res}.{part}" if res else part
            if res in arrays:
                res = f"{res}[{arrays[res]}]"
        return res

    for lineno, line in enumerate(text.splitlines(), start=1):
        m = _HEADER.match(line)
        if m and "=" not in m.group(2):
            parts = [_unquote(p) for p in m.group(2).split(".")]
            if m.group(1) == "[[":
                parent = resolve(parts[:-1])
                key = f"{parent}.{parts[-1]}" if parent else parts[-1]
                arrays[key] = arrays.get(key, -1) + 1
                prefix = f"{key}[{arrays[key]}]"
            else:
                prefix = resolve(parts)
            index.setdefault(prefix, lineno)
            continue
        m = _KEY.match(line)
        if m:
            key = ".".join(_unquote(p) for p in m.group(1).split("."))
            path = f"{prefix}.{key}" if prefix else key
            index.setdefault(path, lineno)
            rest = line[m.end() :]
            if "{" in rest:
                for k in _INLINE_KEY.findall(rest.split("#", 1)[0]):
                    index.setdefault(f"{path}.{k}", lineno)
    return index


def lookup_line(index: dict[str, int], path: str) -> int | None:
    """The line of ``path``, else of the nearest enclosing key or table that is written."""
    p = path
    while p:
        if p in index:
            return index[p]
        cut = max(p.rfind("."), p.rfind("["))
        p = p[:cut] if cut > 0 else ""
    return None


# ---------------------------------------------------------------------------
# Documents
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class TomlDocument:
    """Parsed TOML (``data``), the file name it came from and the line of every key."""

    data: dict
    file: str
    lines: dict[str, int] = field(default_factory=dict)

    def line(self, path: str) -> int | None:
        """The line of a dotted field path (or of its nearest written parent)."""
        return lookup_line(self.lines, path)

    def error(self, path: str, rule: str) -> TomlError:
        """A :class:`TomlError` for ``path`` in this file, with its line."""
        return TomlError(self.file, path, rule, self.line(path))


def parse_toml(text: str, file: str = "<string>") -> TomlDocument:
    """Parse TOML text; a syntax error is a :class:`TomlError` with the parser's line."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        m = re.search(r"line (\d+)", str(exc))
        raise TomlError(
            file, "", f"not valid TOML: {exc}", int(m.group(1)) if m else None
        ) from None
    return TomlDocument(data, file, line_index(text))


def read_toml(path: str | Path) -> TomlDocument:
    """Read and parse a TOML file; an unreadable file is a :class:`TomlError` saying why."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise TomlError(str(path), "", "cannot read file: no such file") from None
    except IsADirectoryError:
        raise TomlError(str(path), "", "cannot read file: it is a directory") from None
    except UnicodeDecodeError as exc:
        raise TomlError(str(path), "", f"cannot read file: not UTF-8 text ({exc.reason})") from None
    except OSError as exc:
        raise TomlError(str(path), "", f"cannot read file: {exc.strerror}") from None
    return parse_toml(text, str(path))


def dataclass_defaults(cls: type) -> dict[str, Any]:
    """``{field: default}`` of a dataclass (factories called), so a reader that fills a
    dataclass from a file takes its defaults from the one place they are written."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if f.default is not dataclasses.MISSING:
            out[f.name] = f.default
        elif f.default_factory is not dataclasses.MISSING:
            out[f.name] = f.default_factory()
    return out
