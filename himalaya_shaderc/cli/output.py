"""Terminal output: rich on a terminal, plain lines otherwise or with NO_COLOR."""
from __future__ import annotations

import os
import sys
from typing import Any

import click


def fancy() -> bool:
    return sys.stderr.isatty() and not os.environ.get("NO_COLOR") and os.environ.get("TERM") != "dumb"


_CONTROL = {c: f"\\x{c:02x}" for c in [*range(0x09), *range(0x0b, 0x20), 0x7f]}   # all but tab and newline


def printable(text: str) -> str:
    """``text`` with control characters escaped (``\\x1b``): a shader's
    comment must not reach the terminal as an escape sequence."""
    return text.translate(_CONTROL)


live_console = None     # the console of a progress bar being shown: messages go above it


def _console():  # type: ignore[no-untyped-def]
    if live_console is not None:
        return live_console
    from rich.console import Console

    return Console(stderr=True, soft_wrap=True, highlight=False)   # soft wrap: a long line stays one line


def progress_bar():  # type: ignore[no-untyped-def]
    """The build's progress bar (rich): the word, a bar, done/total, the rate
    (a task field ``rate``) and the time left. Where the terminal is too
    narrow for all of them it drops the rate first, then the time left, the
    bar and the word: the done/total count stays."""
    from rich.measure import Measurement
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    word, bar, count = TextColumn("{task.description}"), BarColumn(bar_width=30), MofNCompleteColumn()
    rate, eta = TextColumn("{task.fields[rate]}"), [TextColumn("ETA"), TimeRemainingColumn()]
    every = [word, bar, count, rate, *eta]
    console = _console()

    class Fitting(Progress):
        def make_tasks_table(self, tasks):  # type: ignore[no-untyped-def]
            tasks = list(tasks)
            keep = every
            for drop in ([], [rate], eta, [bar], [word]):
                keep = [c for c in keep if c not in drop]
                widths = [max((Measurement.get(console, console.options, c(t)).maximum for t in tasks), default=0)
                          for c in keep]
                if sum(widths) + len(keep) - 1 <= console.width:
                    break
            self.columns = tuple(keep)
            return super().make_tasks_table(tasks)

    return Fitting(*every, transient=True, console=console)


def check_output_file(path: Any, option: str = "--output-file") -> None:
    """A usage error when a folder of ``option``'s PATH (``--output-file``,
    ``--junit``) is a file (mkdir would say only "File exists")."""
    from pathlib import Path

    from ..errors import UsageError

    for parent in Path(path).parents:
        if parent.exists():
            if not parent.is_dir():
                raise UsageError(f"{option} {path}: {parent} is a file, not a folder")
            return


def error(message: str) -> None:
    if fancy():
        from rich.text import Text

        _console().print(Text.assemble(("error:", "bold red"), " ", printable(message)))
    else:
        click.echo(f"error: {printable(message)}", err=True)


def diagnostic(file: str | None, line: int | None, severity: str, message: str, chain: list[str],
               source_line: str | None = None) -> None:
    """One compiler message: ``file:line: severity: message``, its source
    line and where it was included from, paths as the user types them."""
    from ..paths import display, display_text

    message = display_text(message)
    where = display(file) if file else "<unknown>"
    if line is not None:
        where += f":{line}"
    rest = []
    if source_line is not None:
        rest.append(f"    {printable(source_line.rstrip())}")
    for link in chain:
        path, sep, num = link.rpartition(":")
        rest.append(f"  included from {display(path) + sep + num if sep and num.isdigit() else display(link)}")
    where, message = printable(where), printable(message)
    if fancy():
        from rich.text import Text

        colour = {"error": "bold red", "warning": "bold yellow"}.get(severity, "bold")
        _console().print(Text.assemble(f"{where}: ", (f"{severity}:", colour), f" {message}",
                                       *(f"\n{r}" for r in rest)))
    else:
        click.echo("\n".join([f"{where}: {severity}: {message}", *rest]), err=True)


def shared_failure(where: str, severity: str, names: list[str]) -> None:
    """After a diagnostic printed once for several shaders: which they are."""
    click.echo(f"{where}: the {severity} above is in {len(names)} shaders: " + ", ".join(names), err=True)


def warn(message: str) -> None:
    click.echo(f"warning: {printable(message)}", err=True)


def fail_with(exc: Any) -> None:
    """Print a HimalayaError and exit with its code."""
    error(str(exc))
    raise SystemExit(exc.exit_code)


def json_lines(doc: dict[str, Any]) -> str:
    """``doc`` as JSON with one line per key and per element of a top-level
    list: readable and diffable, and written by json's C encoder, which
    ``indent`` would turn off."""
    import json

    def value(v: Any) -> str:
        if isinstance(v, list) and v:
            return "[\n  " + ",\n  ".join(json.dumps(x) for x in v) + "\n ]"
        return json.dumps(v)

    return "{\n" + ",\n".join(f" {json.dumps(k)}: {value(v)}" for k, v in doc.items()) + "\n}"
