"""The build server's socket, identity and messages, shared by the client
(client.py, which must stay light), the commands and the server (daemon.py).

Socket and lock live in a folder only the user can enter
(``$HIMALAYA_SHADERC_SERVER_DIR``, default ``$TMPDIR/himalaya-shaderc-<uid>``),
named after the installation (interpreter prefix and package folder), so
two virtual environments never share a server. A request is a 4-byte
length, JSON, and optionally descriptors (SCM_RIGHTS); a reply is one line
of JSON.
"""
from __future__ import annotations

import json
import os
import socket
import sys
from pathlib import Path
from typing import Any

import xxhash

from .. import __version__

PACKAGE = Path(__file__).resolve().parent.parent     # the whole himalaya_shaderc package
DIR_ENV = "HIMALAYA_SHADERC_SERVER_DIR"
# Environment read when the libraries are loaded (compile/native_libs.py):
# a client that sets it differently is not served by this process.
LOAD_ENV = ("HIMALAYA_SHADERC_GLSLANG_PREFIX",)
MAX_HEADER = 1 << 20


def server_dir() -> Path:
    base = os.environ.get(DIR_ENV)
    if base:
        return Path(base)
    return Path(os.environ.get("TMPDIR") or "/tmp") / f"himalaya-shaderc-{os.getuid()}"


def socket_path() -> Path:
    """This installation's socket (and, beside it, ``.lock`` and ``.log``)."""
    name = xxhash.xxh3_64_hexdigest(f"{sys.prefix}\0{PACKAGE}".encode())
    return server_dir() / f"{name}.sock"


def identity() -> str:
    """The code a build would run: version, interpreter, and the size and
    mtime of every file of the package (a stat each, no read)."""
    h = xxhash.xxh3_128(f"{__version__}\0{sys.executable}".encode())
    for dirpath, dirs, files in os.walk(PACKAGE):
        dirs[:] = sorted(d for d in dirs if d != "__pycache__")
        for f in sorted(files):
            st = os.stat(os.path.join(dirpath, f))
            h.update(f"{dirpath}/{f}\0{st.st_size}\0{st.st_mtime_ns}\n".encode())
    return h.hexdigest()


def load_env(env: dict[str, str]) -> list[str | None]:
    return [env.get(k) for k in LOAD_ENV]

def send_msg(sock: socket.socket, doc: dict[str, Any], fds: list[int] | None = None) -> None:
    """A request: 4-byte length, JSON, and optionally descriptors."""
    data = json.dumps(doc).encode()
    payload = len(data).to_bytes(4, "big") + data
    if fds:
        sent = socket.send_fds(sock, [payload], fds)
        if sent < len(payload):
            sock.sendall(payload[sent:])
    else:
        sock.sendall(payload)


def recv_msg(sock: socket.socket, maxfds: int = 0) -> tuple[dict[str, Any], list[int]]:
    data, fds, _flags, _addr = socket.recv_fds(sock, 65536, maxfds) if maxfds else (sock.recv(65536), [], 0, None)
    while len(data) < 4:
        more = sock.recv(65536)
        if not more:
            raise ConnectionError("short request")
        data += more
    size = int.from_bytes(data[:4], "big")
    if size > MAX_HEADER:
        raise ConnectionError("request too large")
    while len(data) < 4 + size:
        more = sock.recv(65536)
        if not more:
            raise ConnectionError("short request")
        data += more
    return json.loads(data[4:4 + size]), list(fds)


def peer_uid(sock: socket.socket) -> int:
    """The user id of the process at the other end of a unix socket."""
    import struct

    try:
        _pid, uid, _gid = struct.unpack("3i", sock.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED,
                                                              struct.calcsize("3i")))
    except OSError:
        return -1
    return int(uid)


def reply(conn: socket.socket, doc: dict[str, Any]) -> None:
    try:
        conn.sendall(json.dumps(doc).encode() + b"\n")
    except OSError:
        pass


def ask(op: str, timeout: float = 5.0) -> dict[str, Any] | None:
    """Send ``op`` (ping, status, stop) to this installation's server; None
    when none is listening."""
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(timeout)
    try:
        s.connect(str(socket_path()))
        send_msg(s, {"op": op})
        line = s.makefile("rb").readline()
        return json.loads(line) if line else None
    except (OSError, ValueError):
        return None
    finally:
        s.close()
