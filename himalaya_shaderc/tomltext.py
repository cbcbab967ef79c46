"""A TOML file's text, for its messages: parsed with every failure a
ConfigError naming the file (and line), and where each key and table
header sits. The config file (config.py) and pipelines.toml
(pipelines/) both read theirs through it.

Each index is built in one pass over the lines, so a file with tens of
thousands of keys or tables (file rules, pipelines) is read in linear
time, not one scan per key.
"""
from __future__ import annotations

import re
import tomllib
from pathlib import Path
from typing import Any

from .errors import ConfigError

# a line that sets a key (bare, or in double quotes), or a table header
_KEY_LINE = re.compile(r'^\s*(?:"((?:[^"\\]|\\.)*)"\s*=|([A-Za-z0-9_-]+)\s*=|\[+([^\]]+)\])')
# a table or array-of-tables header alone on its line, with an optional comment
_HEADER = re.compile(r"^\s*\[\[?\s*(.*?)\s*\]\]?\s*(#.*)?$")


def parse(text: str, path: Path | str) -> dict[str, Any]:
    """The table of ``text`` (the contents of ``path``). Raises ConfigError
    for a syntax error (with its line and column) and for nesting too deep
    for the parser."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        m = re.search(r"\(at line (\d+), column (\d+)\)", str(e))
        raise ConfigError(f"TOML syntax error: {str(e).split(' (at line')[0]}", file=str(path),
                          line=int(m.group(1)) if m else None, col=int(m.group(2)) if m else None) from None
    except RecursionError:
        raise ConfigError("arrays or tables nested too deeply to read", file=str(path),
                          hint="nest a few levels at most: flatten the value") from None


def key_lines(text: str) -> dict[str, int]:
    """Each key's first line: ``key = ...``, or a table header ending in it
    (``[tool.himalaya-shaderc.key]``)."""
    lines: dict[str, int] = {}
    for i, line in enumerate(text.splitlines(), 1):
        m = _KEY_LINE.match(line)
        if m:       # one group matched: a quoted key, a bare one, or a header
            key = m.group(m.lastindex or 0)
            lines.setdefault(key.rsplit(".", 1)[-1].strip().strip('"') if m.lastindex == 3 else key, i)
    return lines


def header_lines(lines: list[str]) -> dict[str, list[int]]:
    """The lines (1-based, in order) of each ``[header]`` and ``[[header]]``,
    by the header's text (``graphics``, ``templates.NAME``)."""
    out: dict[str, list[int]] = {}
    for i, line in enumerate(lines, 1):
        m = _HEADER.match(line)
        if m:
            out.setdefault(m.group(1), []).append(i)
    return out
