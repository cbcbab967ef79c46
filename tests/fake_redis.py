"""A fake Redis on 127.0.0.1 that misbehaves on purpose, for the remote's
fault tests and bench/reliability.py: it reads real RESP commands and
answers each one after ``delay`` seconds, one byte every ``trickle``
seconds, or with ``reply`` (a malformed answer) in place of every answer.
Loopback only; a thread per connection; ``stop()`` closes them all.
"""
from __future__ import annotations

import socket
import threading
import time


def _answer(args: list[bytes]) -> bytes:
    """A well-formed RESP3 answer to one command: what the build needs."""
    name = args[0].upper() if args else b""
    if name == b"HELLO":
        return b"%1\r\n$5\r\nproto\r\n:3\r\n"
    if name == b"GET":
        return b"_\r\n"
    if name == b"PING":
        return b"+PONG\r\n"
    return b"+OK\r\n"


def _read_command(f: "socket.SocketIO | object") -> list[bytes] | None:
    line = f.readline()          # type: ignore[attr-defined]
    if not line:
        return None
    if not line.startswith(b"*"):
        return [line.strip()]
    args = []
    for _ in range(int(line[1:])):
        n = int(f.readline()[1:])    # type: ignore[attr-defined]
        args.append(f.read(n + 2)[:n])   # type: ignore[attr-defined]
    return args


class FakeRedis:
    def __init__(self, delay: float = 0.0, trickle: float | None = None, reply: bytes | None = None) -> None:
        self.delay, self.trickle, self.reply = delay, trickle, reply
        self.srv = socket.socket()
        self.srv.bind(("127.0.0.1", 0))
        self.srv.listen(64)
        self.port = int(self.srv.getsockname()[1])
        self.url = f"redis://127.0.0.1:{self.port}/0"
        self.commands = 0
        self._stop = threading.Event()
        self._conns: list[socket.socket] = []
        self._thread = threading.Thread(target=self._accept, daemon=True)
        self._thread.start()

    def _accept(self) -> None:
        self.srv.settimeout(0.1)
        while not self._stop.is_set():
            try:
                c, _ = self.srv.accept()
            except OSError:
                continue
            self._conns.append(c)
            threading.Thread(target=self._serve, args=(c,), daemon=True).start()

    def _serve(self, c: socket.socket) -> None:
        try:
            f = c.makefile("rb")
            while not self._stop.is_set():
                args = _read_command(f)
                if args is None:
                    return
                self.commands += 1
                answer = self.reply if self.reply is not None else _answer(args)
                if self.delay:
                    time.sleep(self.delay)
                if self.trickle is None:
                    c.sendall(answer)
                    continue
                for i in range(len(answer)):
                    if self._stop.wait(self.trickle):
                        return
                    c.sendall(answer[i:i + 1])
        except (OSError, ValueError):
            return

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()
        self.srv.close()
        for c in self._conns:
            try:
                c.close()
            except OSError:
                pass

    def __enter__(self) -> "FakeRedis":
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
