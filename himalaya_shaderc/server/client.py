"""The entry point of ``himalaya-shaderc-server``. ``build ARGS`` goes to
this installation's build server when one is running (started with
``himalaya-shaderc-server start``; see daemon.py); with none, or when it
refuses, the build runs in this process, as ``himalaya-shaderc build
ARGS``. Imports nothing heavy: a served build never loads click, the build
modules or glslang here. ``start``, ``stop`` and ``status`` are
commands.py."""
from __future__ import annotations

import json
import os
import signal
import socket
import sys


def run() -> None:
    argv = sys.argv[1:]
    if argv[:1] == ["build"]:
        build(argv[1:])
    from .commands import run as commands

    commands()


def build(args: list[str]) -> None:
    """``himalaya-shaderc build ARGS``, served or else in this process; exits."""
    code = served(["build", *args])
    if code is not None:
        sys.exit(code)
    from ..cli import run as run_here

    sys.argv = ["himalaya-shaderc", "build", *args]
    run_here()
    sys.exit(0)


def _stdio() -> list[int]:
    """Descriptors 0-2 to hand over; a closed one is replaced by /dev/null."""
    fds = []
    for fd in (0, 1, 2):
        try:
            os.fstat(fd)
            fds.append(fd)
        except OSError:
            fds.append(os.open(os.devnull, os.O_RDWR))
    return fds


def served(argv: list[str]) -> int | None:
    """Run ``argv`` in the build server. The exit code, or None when no
    server took it (nothing was run: the caller builds in-process)."""
    from . import protocol as server

    path = server.socket_path()
    if not path.exists():
        return None
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        sock.connect(str(path))
        cwd = os.getcwd()
    except OSError:
        sock.close()
        return None
    if server.peer_uid(sock) != os.getuid():
        # Not our server (someone made the folder first): it gets neither our
        # descriptors nor our environment.
        print(f"warning: {path} belongs to another user; building in-process", file=sys.stderr)
        sock.close()
        return None
    umask = os.umask(0o022)
    os.umask(umask)
    enc = {"in": getattr(sys.stdin, "encoding", None), "out": getattr(sys.stdout, "encoding", None),
           "out_errors": getattr(sys.stdout, "errors", None), "err": getattr(sys.stderr, "encoding", None)}
    request = {"op": "build", "id": server.identity(), "argv": argv, "cwd": cwd, "env": dict(os.environ),
               "umask": umask, "stdio": enc}
    lines = sock.makefile("rb")
    try:
        server.send_msg(sock, request, _stdio())
        first = json.loads(lines.readline() or b"{}")
    except (OSError, ValueError):
        sock.close()
        return None
    if "pid" not in first:
        if first.get("refused") == "stale":
            print("note: the build server runs older code; this build runs in-process "
                  "(`himalaya-shaderc-server start` starts a current one)", file=sys.stderr)
        sock.close()
        return None
    child = int(first["pid"])

    def forward(sig: int, _frame: object) -> None:
        try:
            os.kill(child, sig)
        except ProcessLookupError:
            pass

    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, forward)
    try:
        line = lines.readline()       # a forwarded signal does not interrupt it (PEP 475)
    except OSError:
        line = b""
    sock.close()
    try:
        done = json.loads(line) if line else {}
    except ValueError:
        done = {}
    if "exit" not in done:
        print("error: the build server stopped before the build finished; run the build again "
              "(or in-process: himalaya-shaderc build)", file=sys.stderr)
        return 2
    if done.get("signal") and done["signal"] != signal.SIGINT:
        print(f"error: the build was killed by signal {done['signal']} in the build server; "
              "run it again with himalaya-shaderc build to see it in-process", file=sys.stderr)
    return int(done["exit"])
