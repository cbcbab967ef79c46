"""The build server's process: one warm process per installation that runs builds.

A one-shot ``build`` pays, before it compiles anything, for the
interpreter, its imports, loading glslang and SPIRV-Tools, and glslang's
built-in symbol tables (for each family of stages, in every worker
process). ``himalaya-shaderc-server start`` pays that once (warm.py): it
imports the build modules, loads both libraries, compiles a tiny shader of
every stage to build the tables, freezes that heap, and waits on a unix
socket (protocol.py).

For each ``himalaya-shaderc-server build`` the client (client.py) sends
its argv, folder, environment and umask, and its stdin/stdout/stderr
descriptors. The server hands them to a child forked from it beforehand
(child.py; the spare, forked whenever the server is idle, which has
already run one tiny build so that the copy-on-write and first-use costs
of a build are paid before the request; with builds back to back there is
none ready and a plain fork serves). The server reaps the child, keeps its
CPU time and peak memory for ``server status``, and tells the caller
itself when the child died by a signal. Every build starts from the same
warm, build-free state (no results kept in memory, no memo of paths),
which is why a cold build through the server is still a cold build.

A server whose code is older than the client's (any package file changed)
refuses the build, which then runs in-process, and exits. It exits by
itself after ``--idle`` seconds without a request.
"""
from __future__ import annotations

import errno
import fcntl
import gc
import json
import os
import selectors
import signal
import socket
import sys
import time
from pathlib import Path
from typing import Any

from .. import __version__
from . import child
from .protocol import (LOAD_ENV, identity, load_env, peer_uid, recv_msg, reply, send_msg, socket_path,
                       state_dir_message, state_dir_problem)
from .warm import warm_up

IDLE_S = 1800


class Server:
    def __init__(self, path: Path, idle_s: float) -> None:
        self.path = path
        self.idle_s = idle_s
        self.ident = identity()
        self.load_env = load_env(dict(os.environ))
        self.sel = selectors.DefaultSelector()
        self.children: dict[int, dict[str, Any]] = {}   # pid -> conn, pidfd, start
        self.started = time.time()
        self.last = time.monotonic()
        self.stopping = False
        self.served = 0
        self.cpu_s = 0.0
        self.peak_kb = 0
        self.last_build: dict[str, Any] | None = None
        self.times: dict[str, float] = {}
        self.lock_fd = -1
        self.listener: socket.socket | None = None
        self.poll = False
        self.spare: dict[str, Any] | None = None

    def open(self) -> bool:
        """Take the lock and bind; False when another server holds it."""
        self.lock_fd = os.open(str(self.path.with_suffix(".lock")), os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o600)
        try:
            fcntl.flock(self.lock_fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            if e.errno in (errno.EAGAIN, errno.EACCES):
                return False
            raise
        self.times = warm_up()
        gc.collect()
        gc.freeze()          # children share the warm heap instead of copying it on their first collection
        try:
            self.path.unlink()   # a crashed server's socket
        except FileNotFoundError:
            pass
        listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        old = os.umask(0o177)
        try:
            listener.bind(str(self.path))
        finally:
            os.umask(old)
        listener.listen(64)
        listener.setblocking(False)
        self.listener = listener
        self.sel.register(listener, selectors.EVENT_READ, ("accept", None))
        self.spare = self.fork_spare()
        return True

    def loop(self) -> None:
        assert self.listener is not None
        while True:
            if self.stopping and self.spare is not None:
                self.close_pair(self.spare)      # EOF: the spare exits, reap() collects it
                self.spare = None
            if self.stopping and not self.children:
                break
            timeout = 0.02 if self.poll and self.children else 1.0
            for key, _ in self.sel.select(timeout):
                kind, pid = key.data
                if kind == "accept":
                    self.accept()
                elif kind == "child":
                    self.reap(pid)
                elif kind == "conn":
                    self.client_gone(pid)
                elif kind == "ready":
                    self.spare_ready(pid)
            if self.poll:
                for pid in list(self.children):
                    self.reap(pid, block=False)
            if not self.active() and time.monotonic() - self.last > self.idle_s:
                self.stopping = True
        self.close()

    def close(self) -> None:
        if self.listener is not None:
            try:
                self.path.unlink()     # ours: no other server binds it without the lock we hold
            except OSError:
                pass
            self.listener.close()
            self.listener = None

    def accept(self) -> None:
        assert self.listener is not None
        try:
            conn, _ = self.listener.accept()
        except BlockingIOError:
            return
        conn.setblocking(True)
        conn.settimeout(5.0)
        fds: list[int] = []
        if peer_uid(conn) != os.getuid():     # the folder is ours alone; this is the second lock
            conn.close()
            return
        try:
            req, fds = recv_msg(conn, maxfds=3)
            op = req.get("op")
            if op == "build" and not self.stopping:
                self.build(conn, req, fds)
                fds = []
                return
            if op == "build":
                reply(conn, {"refused": "stopping"})
            elif op == "ping":
                reply(conn, {"ok": True, "pid": os.getpid(), "id": self.ident})
            elif op == "status":
                reply(conn, self.status())
            elif op == "stop":
                self.stopping = True
                reply(conn, {"ok": True, "pid": os.getpid(), "running": self.active()})
            else:
                reply(conn, {"error": f"unknown op {op!r}"})
        except (OSError, ValueError, ConnectionError) as e:
            reply(conn, {"error": str(e)})
        finally:
            for fd in fds:
                os.close(fd)
        conn.close()

    def active(self) -> int:
        """Builds running now (the spare waiting for one is not counted)."""
        return sum(1 for c in self.children.values() if "conn" in c)

    def status(self) -> dict[str, Any]:
        rss = 0
        try:
            for line in Path("/proc/self/status").read_text().splitlines():
                if line.startswith("VmRSS:"):
                    rss = int(line.split()[1])
        except OSError:
            pass
        return {"ok": True, "pid": os.getpid(), "id": self.ident, "version": __version__,
                "socket": str(self.path), "uptime_s": round(time.time() - self.started, 3),
                "idle_s": self.idle_s, "builds": self.served, "active": self.active(),
                "builds_cpu_s": round(self.cpu_s, 4), "builds_peak_kb": self.peak_kb, "rss_kb": rss,
                "start": {k: round(v, 4) for k, v in self.times.items()}, "last_build": self.last_build}

    def build(self, conn: socket.socket, req: dict[str, Any], fds: list[int]) -> None:
        if req.get("id") != self.ident:
            reply(conn, {"refused": "stale", "detail": "the server runs other code than the client"})
            self.stopping = True     # a server of old code serves nobody; the next `server start` gets a fresh one
        elif load_env(req.get("env") or {}) != self.load_env:
            reply(conn, {"refused": "env", "detail": f"{', '.join(LOAD_ENV)} differs from the server's"})
        elif len(fds) != 3:
            reply(conn, {"refused": "fds"})
        else:
            self.last = time.monotonic()     # only builds keep the server up: status and ping do not
            if self.spare is not None and self.spare["ready"]:
                spare, self.spare = self.spare, None
            else:
                # None ready (builds back to back, or it is still warming up):
                # a plain fork now; a warming spare stays for the next build.
                spare = self.fork_spare(warm=False)
            pid = spare["pid"]
            info: dict[str, Any] = {**spare, "conn": conn, "start": time.perf_counter()}
            self.children[pid] = info
            reply(conn, {"pid": pid})        # before the hand-over, so it always precedes the child's own reply
            try:
                send_msg(spare["sock"], req, [conn.fileno(), *fds])
            except OSError:
                pass                         # the spare died; reap() reports it to the client
            self.sel.register(conn, selectors.EVENT_READ, ("conn", pid))
            for fd in fds:
                os.close(fd)
            return
        for fd in fds:
            os.close(fd)
        conn.close()

    def close_pair(self, info: dict[str, Any]) -> None:
        """Close the server's end of a child's socket pair (registered for
        its ready byte until the child sent it)."""
        if info.get("sock") is None:
            return
        if not info["ready"]:
            try:
                self.sel.unregister(info["sock"])
            except KeyError:             # it died warming up: spare_ready() saw the EOF already
                pass
        info["sock"].close()
        info["sock"] = None

    def spare_ready(self, pid: int) -> None:
        info = self.children.get(pid)
        if info is None or info.get("sock") is None:
            return
        self.sel.unregister(info["sock"])
        try:
            info["ready"] = info["sock"].recv(1) == b"R"     # b"": it died warming up; reap() says so
        except OSError:
            info["ready"] = False

    def fork_spare(self, warm: bool = True) -> dict[str, Any]:
        """Fork the child that will run the next build: it does the warm-up
        build (``warm``), then waits for a request on its socket pair."""
        ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
        pid = os.fork()
        if pid == 0:
            ours.close()
            child.serve(theirs, warm, self.close_inherited)     # never returns
        theirs.close()
        spare: dict[str, Any] = {"pid": pid, "sock": ours, "pidfd": None, "start": time.perf_counter(),
                                 "ready": not warm}
        if warm:
            self.sel.register(ours, selectors.EVENT_READ, ("ready", pid))
        try:
            spare["pidfd"] = os.pidfd_open(pid)
            self.sel.register(spare["pidfd"], selectors.EVENT_READ, ("child", pid))
        except (AttributeError, OSError):
            self.poll = True
        self.children[pid] = spare
        return spare

    def close_inherited(self) -> None:
        """In a forked child: close the server's listener, lock and selector,
        and the other children's descriptors."""
        self.sel.close()
        if self.listener is not None:
            self.listener.close()
        os.close(self.lock_fd)
        for info in self.children.values():
            if "conn" in info:
                info["conn"].close()
            if info.get("sock") is not None:
                info["sock"].close()
            if info["pidfd"] is not None:
                os.close(info["pidfd"])

    def reap(self, pid: int, block: bool = True) -> None:
        info = self.children.get(pid)
        if info is None:
            return
        try:
            got, status, _usage = os.wait4(pid, 0 if block else os.WNOHANG)
        except ChildProcessError:
            got, status = pid, 0
        if got == 0:
            return
        del self.children[pid]
        if info["pidfd"] is not None:
            self.sel.unregister(info["pidfd"])
            os.close(info["pidfd"])
        if "conn" not in info:               # a spare that never got a build
            self.close_pair(info)
            if self.spare is info:
                self.spare = None
                print(f"himalaya-shaderc server: spare child {pid} exited early "
                      f"({os.waitstatus_to_exitcode(status)})", file=sys.stderr, flush=True)
            return
        report: dict[str, Any] = {}
        try:
            info["sock"].setblocking(False)
            report = json.loads(info["sock"].recv(4096).split(b"\n")[0] or b"{}")
        except (OSError, ValueError):
            pass
        self.close_pair(info)
        conn = info["conn"]
        if not info.get("gone"):
            self.sel.unregister(conn)
        code = os.waitstatus_to_exitcode(status)
        sig = -code if code < 0 else None
        done: dict[str, Any] = {"exit": 128 + sig if sig else code, "signal": sig,
                                "wall_s": round(time.perf_counter() - info["start"], 4),
                                "cpu_s": report.get("cpu_s"), "peak_kb": report.get("peak_kb")}
        if sig:
            reply(conn, done)                # a child that died by a signal could not say so itself
        if done["cpu_s"] is not None:
            self.cpu_s += done["cpu_s"]
            self.peak_kb = max(self.peak_kb, done["peak_kb"] or 0)
        self.served += 1
        self.last_build = done
        self.last = time.monotonic()
        conn.close()
        if not self.stopping and self.spare is None and not self.active():
            self.spare = self.fork_spare()   # idle again: the next build's child warms up now

    def client_gone(self, pid: int) -> None:
        """The caller's connection closed (or sent something) mid-build: it
        was killed, so the build is interrupted as Ctrl-C would."""
        info = self.children.get(pid)
        if info is None:
            return
        try:
            data = info["conn"].recv(1, socket.MSG_PEEK | socket.MSG_DONTWAIT)
        except BlockingIOError:
            return
        except OSError:
            data = b""
        if data:
            return
        self.sel.unregister(info["conn"])
        info["gone"] = True          # reap() still collects the child; its reply goes nowhere
        try:
            os.kill(pid, signal.SIGINT)
        except ProcessLookupError:
            pass


def main(argv: list[str] | None = None) -> int:
    import argparse

    parser = argparse.ArgumentParser(prog="python -m himalaya_shaderc.server.daemon",
                                     description="the himalaya-shaderc build server (use `himalaya-shaderc-server start`)")
    parser.add_argument("--idle", type=float, default=IDLE_S, help="exit after this many seconds without a request")
    args = parser.parse_args(argv)
    path = socket_path()
    why = state_dir_problem(path.parent)
    if why is not None:
        print(f"error: {state_dir_message(path.parent, why)}", file=sys.stderr)
        return 2
    server = Server(path, args.idle)
    if not server.open():
        print(f"a server is already running on {path}", file=sys.stderr)
        return 0
    signal.signal(signal.SIGTERM, lambda *_: setattr(server, "stopping", True))
    signal.signal(signal.SIGINT, lambda *_: setattr(server, "stopping", True))
    print(f"himalaya-shaderc server {__version__}: pid {os.getpid()} on {path}; "
          f"warm in {server.times.get('warm_s', 0):.3f} s", flush=True)
    server.loop()
    print("himalaya-shaderc server: stopped", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
