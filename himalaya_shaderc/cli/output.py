"""Terminal output: rich on a terminal, plain lines otherwise or with NO_COLOR."""
from __future__ import annotations

import os
import sys
from typing import Any

import click


def fancy() -> bool:
    return sys.stderr.isatty() and not os.environ.get("NO_COLOR") and os.environ.get("TERM") != "dumb"


def error(message: str) -> None:
    if fancy():
        from rich.console import Console

        Console(stderr=True).print(f"[bold red]error:[/] {message}", highlight=False, markup=True)
    else:
        click.echo(f"error: {message}", err=True)


def warn(message: str) -> None:
    click.echo(f"warning: {message}", err=True)


def fail_with(exc: Any) -> None:
    """Print a HimalayaError and exit with its code."""
    error(str(exc))
    raise SystemExit(exc.exit_code)


def json_lines(doc: dict[str, Any]) -> str:
    """``doc`` as JSON with one line per key and per element of a top-level
    list: readable and diffable, and written by json's C encoder (which
    ``indent`` turns off: 10 ms for 347 shaders)."""
    import json

    def value(v: Any) -> str:
        if isinstance(v, list) and v:
            return "[\n  " + ",\n  ".join(json.dumps(x) for x in v) + "\n ]"
        return json.dumps(v)

    return "{\n" + ",\n".join(f" {json.dumps(k)}: {value(v)}" for k, v in doc.items()) + "\n}"
