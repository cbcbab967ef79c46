"""The build server's socket, identity and messages, shared by the client
(client.py, which must stay light), the commands and the server (daemon.py).

Socket, lock and log live in a folder only the user can enter
(``$HIMALAYA_SHADERC_SERVER_DIR``, default ``$TMPDIR/himalaya-shaderc-<uid>``),
checked before anything is written there (``state_dir_problem``, as
ssh-agent and tmux check their socket folders): a folder someone else made
first in a shared ``/tmp`` is refused, never used;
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


def state_dir_problem(folder: Path) -> str | None:
    """Make ``folder`` (mode 0700) if it is missing; why it is no state folder
    of ours, or None when it is one: a real folder (not a link), owned by
    this user, that nobody else can enter."""
    try:
        folder.parent.mkdir(parents=True, exist_ok=True)
        os.mkdir(folder, 0o700)
    except FileExistsError:
        pass
    except OSError as e:
        return f"cannot be made ({e.strerror})"
    try:
        st = os.lstat(folder)
    except OSError as e:
        return f"cannot be read ({e.strerror})"
    import stat

    if stat.S_ISLNK(st.st_mode):
        return "is a symbolic link"
    if not stat.S_ISDIR(st.st_mode):
        return "is not a folder"
    if st.st_uid != os.getuid():
        return f"belongs to another user (uid {st.st_uid})"
    if st.st_mode & 0o077:
        return f"can be entered by other users (mode {stat.S_IMODE(st.st_mode):04o})"
    return None


def state_dir_message(folder: Path, why: str) -> str:
    """The error for a state folder that is not ours (``state_dir_problem``)."""
    return (f"{folder}: {why}; the build server keeps its socket and log only in a folder of yours that only "
            f"you can enter. Remove it, or chmod 700 it if you made it and nothing in it is someone else's, or set "
            f"{DIR_ENV} to another folder")


def open_log(path: Path) -> int:
    """The server's log opened for appending, never through a link (mode
    0600). Raises OSError."""
    return os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC, 0o600)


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
