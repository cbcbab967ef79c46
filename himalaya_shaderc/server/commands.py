"""``himalaya-shaderc-server start|stop|status|build``: the click group of
the build server's console script (client.py sends ``build`` to the server
before click is imported)."""
from __future__ import annotations

import errno
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import click

from ..cli import EXIT_TABLE
from ..cli.output import error


@click.group(context_settings={"help_option_names": ["-h", "--help"]}, epilog=EXIT_TABLE)
def server() -> None:
    """The build server of himalaya-shaderc, opt-in: a warm process (libraries
    loaded, glslang's tables built once) that runs the builds given to
    `himalaya-shaderc-server build`. Each build is a fresh fork of it, so
    no result is kept between builds. `himalaya-shaderc build` never uses
    it."""


@server.command(context_settings={"ignore_unknown_options": True, "allow_extra_args": True,
                                  "help_option_names": []})
@click.argument("args", nargs=-1, type=click.UNPROCESSED)
def build(args: tuple[str, ...]) -> None:
    """`himalaya-shaderc build ARGS` in the build server; in this process
    when none runs (or it runs other code)."""
    from .client import build as forward

    forward(list(args))


def _log_tail(path: str, lines: int = 12) -> str:
    try:
        with open(path, encoding="utf-8", errors="replace") as f:
            return "".join(f.readlines()[-lines:]).strip()
    except OSError:
        return ""


@server.command()
@click.option("--idle", type=click.FloatRange(min=1), default=1800, show_default=True,
              help="exit after this many seconds without a build")
@click.option("--foreground", is_flag=True, help="run in this terminal until Ctrl-C (logs to stdout)")
def start(idle: float, foreground: bool) -> None:
    """Start this installation's build server (restart it if it runs older code)."""
    from . import protocol as srv

    path = srv.socket_path()
    up = srv.ask("ping")
    if up is not None and up.get("id") == srv.identity():
        given = click.get_current_context().get_parameter_source("idle") != click.core.ParameterSource.DEFAULT
        click.echo(f"already running: pid {up['pid']} on {path}"
                   + (f"; --idle {idle:g} not applied: it keeps the idle time it was started with (stop it "
                      "first to change it)" if given else ""))
        return
    if up is not None:
        srv.ask("stop")
        _wait_gone(srv, 10.0)
    if foreground:
        from .daemon import main

        sys.exit(main(["--idle", str(idle)]))
    why = srv.state_dir_problem(path.parent)
    if why is not None:
        error(srv.state_dir_message(path.parent, why))
        sys.exit(2)
    log = str(path.with_suffix(".log"))
    try:
        fd = srv.open_log(Path(log))
    except OSError as e:
        what = "is a symbolic link" if e.errno == errno.ELOOP else e.strerror
        error(f"{log}: {what}; the build server's log must be a plain file (remove it)")
        sys.exit(2)
    with os.fdopen(fd, "ab") as f:
        proc = subprocess.Popen([sys.executable, "-m", "himalaya_shaderc.server.daemon", "--idle", str(idle)],
                                stdin=subprocess.DEVNULL, stdout=f, stderr=subprocess.STDOUT,
                                start_new_session=True, close_fds=True, env=dict(os.environ))
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        up = srv.ask("ping", timeout=1.0)
        if up is not None:
            click.echo(f"started: pid {up['pid']} on {path} (idle exit after {idle:g} s; log {log})")
            return
        if proc.poll() is not None:
            error(f"the build server exited with code {proc.returncode} before it was ready; its log {log}:\n"
                  f"{_log_tail(log)}")
            sys.exit(2)
        time.sleep(0.05)
    proc.kill()
    error(f"the build server was not ready after 60 s; its log {log}:\n{_log_tail(log)}")
    sys.exit(2)


def _wait_gone(srv, timeout: float) -> bool:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if not srv.socket_path().exists() or srv.ask("ping", timeout=0.5) is None:
            return True
        time.sleep(0.05)
    return False


@server.command()
def stop() -> None:
    """Stop the build server (builds it is running finish first)."""
    from . import protocol as srv

    if srv.ask("stop") is None:
        click.echo("not running")
        return
    if not _wait_gone(srv, 600.0):
        error("the build server did not stop within 600 s")
        sys.exit(2)
    click.echo("stopped")


@server.command()
@click.option("--json", "as_json", is_flag=True, help="the server's figures as JSON")
def status(as_json: bool) -> None:
    """Whether the build server runs, and what it has done. Exit 1 when it
    does not run."""
    from . import protocol as srv

    up = srv.ask("status")
    if up is None:
        if as_json:
            click.echo(json.dumps({"running": False, "socket": str(srv.socket_path())}))
        else:
            click.echo(f"not running (socket {srv.socket_path()})")
        sys.exit(1)
    up["running"] = True
    up["current"] = up.get("id") == srv.identity()
    if as_json:
        click.echo(json.dumps(up))
        return
    click.echo(f"running: pid {up['pid']} on {up['socket']}, up {up['uptime_s']:.0f} s, "
               f"{up['builds']} builds ({up['builds_cpu_s']:.2f} s CPU), {up['rss_kb'] / 1024:.0f} MB resident"
               + ("" if up["current"] else "; runs older code (restart: himalaya-shaderc-server start)"))


def run() -> None:
    server(prog_name="himalaya-shaderc-server")
