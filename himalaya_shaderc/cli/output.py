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
