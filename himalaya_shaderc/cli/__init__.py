"""The command line. Only cli/ prints, colours and exits. The click group
(``main``, in group.py) is imported on first use, so that a no-op build
replayed by noop.py imports no click; a subcommand's module is imported
only when that command runs (or ``--help`` lists them all), and imports its
heavy modules lazily itself."""
from __future__ import annotations

import sys

TYPE_CHECKING = False     # not typing's: the no-op fast path runs before anything imports typing
if TYPE_CHECKING:
    from typing import Any

    import click

    from .group import main

from ..errors import CACHE_EXIT_CODES, EXIT_CODES, EXIT_FAILED, EXIT_INTERRUPTED, VERIFY_EXIT_CODES


def exit_table(codes: dict[int, str]) -> str:
    """A --help epilog listing ``codes``; "\\b" keeps click from rewrapping it."""
    return "\b\nExit codes:\n" + "\n".join(f"  {code}  {text}" for code, text in codes.items())


EXIT_TABLE = exit_table(EXIT_CODES)                 # build, pipelines, watch, reflect and the group
CACHE_EXIT_TABLE = exit_table(CACHE_EXIT_CODES)     # cache stats, trim and clear
VERIFY_EXIT_TABLE = exit_table(VERIFY_EXIT_CODES)   # cache verify
CACHE_GROUP_EXIT_TABLE = exit_table({**VERIFY_EXIT_CODES, 0: "done (cache verify: every entry was sound)"})


# command name -> the module of cli/ that defines it (with ``@main.command``)
COMMANDS = {"build": "build", "pipelines": "pipelines", "cache": "cache", "watch": "watch", "reflect": "reflect"}


def _wants_json(e: click.ClickException) -> bool:
    """Whether a usage error's command takes --json and the command line
    asked for it: its JSON document is then ``{"error": ...}``."""
    ctx = getattr(e, "ctx", None)
    if ctx is None or not any("--json" in getattr(p, "opts", ()) for p in ctx.command.params):
        return False
    return _asks_json()


def _asks_json() -> bool:
    """Whether the command line has --json (before a "--")."""
    args = sys.argv[1:]
    return "--json" in (args[:args.index("--")] if "--" in args else args)


def __getattr__(name: str) -> Any:
    if name == "main":
        from .group import main

        return main
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


class Interrupted(BaseException):
    """Ctrl-C in a command, carried past click (group.py), which would
    print a blank line for it."""


STOP_SIGNALS = ("SIGTERM", "SIGHUP")     # stop a command as Ctrl-C does, exiting 128 + the signal
_stopped_by: list[int] = []              # the stop signal that interrupted this command, if one did


def stop_signal(signum: int, frame: Any = None) -> None:
    """A SIGTERM or SIGHUP handler: interrupt the command where it is, as
    Ctrl-C does (the build writes its manifest), and exit 128 + ``signum``."""
    _stopped_by.append(signum)
    raise KeyboardInterrupt


def _interrupted(exc: BaseException | None = None) -> None:
    """Ctrl-C: every file is written whole or not at all (cache.files), so
    say what stays (how much, when ``exc`` or its cause is a
    BuildInterrupted) and exit 130 (click may not be imported yet)."""
    writes = sys.argv[1:2] in (["build"], ["watch"])
    counts = next((e for e in (exc, exc and exc.__cause__) if e is not None and hasattr(e, "done")), None)
    import signal

    by = f" by {signal.Signals(_stopped_by[0]).name}" if _stopped_by else ""
    message = f"interrupted{by}" + (f" after {counts.done} of {counts.total} shaders" if counts is not None else "") + (
        ": outputs written so far are complete; the next build does the rest" if writes else "")
    try:
        if _asks_json():        # the document it promised
            import json

            if sys.argv[1:2] == ["watch"]:      # its stream of events ends with an error event
                from ..watch import Event

                doc = Event("error", diagnostics=[{"severity": "error", "message": message}]).to_json()
            else:
                doc = {"error": message}
            sys.stdout.write(json.dumps(doc) + "\n")
            sys.stdout.flush()
        sys.stderr.write(("\n" if sys.stderr.isatty() else "") + message + "\n")    # a terminal: past its "^C"
        sys.stderr.flush()
    except (OSError, ValueError):
        pass
    sys.exit(128 + _stopped_by[0] if _stopped_by else EXIT_INTERRUPTED)


def _escape_undecodable(e: UnicodeError) -> tuple[str, int]:
    """The codec error handler of both output streams: bytes that were not
    UTF-8 (in a file name or an argument; Python holds them as surrogate
    escapes) are written as ``\\xNN``, any other character the stream
    cannot encode as ``\\uNNNN``; never raw bytes, never a traceback."""
    if not isinstance(e, UnicodeEncodeError):
        raise e
    bad = e.object[e.start:e.end]
    return "".join(f"\\x{ord(c) - 0xdc00:02x}" if 0xdc80 <= ord(c) <= 0xdcff else
                   f"\\u{ord(c):04x}" if ord(c) <= 0xffff else f"\\U{ord(c):08x}" for c in bad), e.end


def _escape_streams() -> None:
    import codecs

    codecs.register_error("himalaya-escape", _escape_undecodable)
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.reconfigure(errors="himalaya-escape")     # type: ignore[union-attr]
        except (AttributeError, ValueError):                # not a text file of its own (a test's capture)
            pass


def run() -> None:
    """Console-script entry point: a no-op build that noop.py can replay
    exits here; click usage errors exit 2 as documented, an interrupt
    (Ctrl-C), even one that lands in an import, exits 130; SIGTERM and
    SIGHUP interrupt as Ctrl-C does and exit 143 and 129."""
    import signal

    _escape_streams()
    _stopped_by.clear()
    before = {sig: signal.signal(getattr(signal, sig), stop_signal) for sig in STOP_SIGNALS if hasattr(signal, sig)}
    try:
        _run()
    except (KeyboardInterrupt, Interrupted) as e:
        _interrupted(e)
    finally:
        for sig, handler in before.items():
            signal.signal(getattr(signal, sig), handler)


def _run() -> None:
    from . import group_help

    if group_help.applies(sys.argv):
        try:
            sys.stdout.write(group_help.text())
            sys.stdout.flush()
        except BrokenPipeError:
            sys.stderr.close()
            sys.exit(EXIT_FAILED)
        sys.exit(0)
    if sys.argv[1:2] == ["build"]:
        from .noop import replay

        code = replay()
        if code is not None:
            sys.exit(code)
    import click

    from .group import main

    try:
        main(standalone_mode=False)
    except click.exceptions.Abort as e:
        if isinstance(e.__cause__, KeyboardInterrupt):
            _interrupted(e.__cause__)
        click.echo("Aborted!", err=True)
        sys.exit(EXIT_FAILED)
    except KeyboardInterrupt as e:
        _interrupted(e)
    except click.exceptions.Exit as e:
        sys.exit(e.exit_code)
    except click.ClickException as e:
        if _wants_json(e):
            import json

            click.echo(json.dumps({"error": e.format_message()}))
        e.show()
        sys.exit(e.exit_code)
    except BrokenPipeError:
        # the reader went away (``| head``): say nothing more, as click's standalone mode does
        sys.stderr.close()
        sys.exit(EXIT_FAILED)
