"""The values a define may take where TOML gives it (the config's
``define`` table, a file rule's ``defines``, ``permutations``, a scene's
defines): the one rule for its name and value, and its preamble text."""
from __future__ import annotations

import math
import re
from typing import Any

from .errors import ConfigError

DEFINE_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


TOML_TYPE_NAMES = {list: "array", dict: "table", str: "string", int: "integer", float: "float", bool: "boolean"}


def define_value_problem(v: Any) -> str | None:
    """Why ``v`` cannot be a define's value written in TOML, or None: it must
    be a string, integer, finite float or boolean, and a string must fit on
    the one ``#define NAME VALUE`` line of the preamble."""
    if isinstance(v, bool) or isinstance(v, int):
        return None
    if isinstance(v, float):
        return None if math.isfinite(v) else "must be a finite number"
    if isinstance(v, str):
        if "\n" in v:
            return "cannot contain a newline"
        # a trailing backslash would splice the preamble's next line onto this one
        return "cannot end with a backslash" if v.endswith("\\") else None
    return f"must be a string, integer, float or boolean, not {TOML_TYPE_NAMES.get(type(v), type(v).__name__)}"


def validate_define_table(table: dict[str, Any], file: str | None, line: int | None, where: str = "") -> None:
    """A table ``{ NAME = value }`` of defines: C identifiers, values as
    define_value_problem allows; ``where`` prefixes the message."""
    for name, v in table.items():
        if not DEFINE_RE.match(name):
            raise ConfigError(f"{where}define '{name}' is not a C identifier", file=file, line=line)
        why = define_value_problem(v)
        if why is not None:
            raise ConfigError(f"{where}define {name} = {v!r} {why}", file=file, line=line)


def toml_define(v: str | int | float | bool) -> str:
    """A define value written in TOML (the config's ``define`` table, a file
    rule's ``defines``, ``permutations``, a scene's ``defines``) as its
    preamble text: true is 1 and false is 0, so ``#if NAME`` works for both."""
    if isinstance(v, bool):
        return "1" if v else "0"
    return repr(v) if isinstance(v, float) else str(v)
