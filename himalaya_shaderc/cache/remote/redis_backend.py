"""Redis (and Redis over TLS), through redis-py. Eviction is Redis's own:
run the server with ``maxmemory-policy allkeys-lru``.

Each call ends by its deadline (the build's remote time budget, given by
RemoteTier): redis-py's socket timeout bounds one read, so a server that
trickles a byte at a time would keep a call going for ever; here every
read and write of a connection's socket waits at most until the deadline.
"""
from __future__ import annotations

import socket
import threading
import time
from typing import Any

from . import RemoteError, RemoteStorage


class _Deadline(threading.local):
    """The deadline (time.monotonic) of the call this thread is making."""

    at: float | None = None


class _BoundedSocket:
    """A connected socket whose reads and writes wait no longer than the
    call's deadline, nor than the timeout redis-py sets on it."""

    def __init__(self, sock: Any, deadline: _Deadline) -> None:
        self._sock, self._deadline = sock, deadline
        self._timeout = sock.gettimeout()

    def __getattr__(self, name: str) -> Any:
        return getattr(self._sock, name)

    def settimeout(self, timeout: float | None) -> None:
        self._timeout = timeout
        self._sock.settimeout(timeout)

    def _arm(self) -> None:
        at = self._deadline.at
        if at is None:
            return
        left = at - time.monotonic()
        if left <= 0:
            raise socket.timeout("the remote's time budget is spent")
        self._sock.settimeout(left if self._timeout is None else min(self._timeout, left))

    def recv(self, *args: Any) -> Any:
        self._arm()
        return self._sock.recv(*args)

    def recv_into(self, *args: Any) -> Any:
        self._arm()
        return self._sock.recv_into(*args)

    def send(self, *args: Any) -> Any:
        self._arm()
        return self._sock.send(*args)

    def sendall(self, *args: Any) -> Any:
        self._arm()
        return self._sock.sendall(*args)


def _bounded(base: type[Any], deadline: _Deadline, connect_timeout: float) -> type[Any]:
    """``base`` (redis-py's connection class) whose sockets end by ``deadline``;
    a connect waits no longer than it either."""

    def _connect(self: Any) -> Any:
        at = deadline.at
        if at is not None:
            left = at - time.monotonic()
            if left <= 0:
                raise socket.timeout("the remote's time budget is spent")
            self.socket_connect_timeout = min(connect_timeout, left)
        return _BoundedSocket(base._connect(self), deadline)

    return type(f"Bounded{base.__name__}", (base,), {"_connect": _connect})


class RedisStorage(RemoteStorage):
    def __init__(self, url: str, namespace: str, timeout: float) -> None:
        super().__init__(url, namespace, timeout)
        try:
            import redis
            from redis.backoff import NoBackoff
            from redis.connection import Connection, SSLConnection
            from redis.retry import Retry
        except ImportError as e:  # pragma: no cover - in requirements.lock
            raise RemoteError("the redis package is missing (pip install redis)") from e
        self._redis = redis
        self._deadline = _Deadline()
        base = SSLConnection if url.lower().startswith("rediss:") else Connection
        try:
            # no retries: one failed call is one warning and the remote is left alone (RemoteTier)
            self._client: Any = redis.Redis.from_url(
                url, socket_timeout=timeout, socket_connect_timeout=timeout, retry=Retry(NoBackoff(), 0),
                health_check_interval=0, connection_class=_bounded(base, self._deadline, timeout))
        except ValueError as e:
            raise RemoteError(f"bad Redis URL: {e}") from None

    def _call(self, what: str, deadline: float | None, fn: Any, *args: Any) -> Any:
        self._deadline.at = deadline
        try:
            return fn(*args)
        except self._redis.exceptions.AuthenticationError:
            raise RemoteError("the server rejected the credentials") from None
        except self._redis.exceptions.ResponseError as e:
            text = str(e)
            if "NOAUTH" in text or "WRONGPASS" in text or "invalid password" in text:
                raise RemoteError("the server rejected the credentials") from None
            raise RemoteError(f"{what} failed: {text.split(chr(10))[0]}") from None
        except self._redis.exceptions.TimeoutError:
            raise RemoteError(f"no answer within {self.timeout:g} s") from None
        except self._redis.exceptions.ConnectionError as e:
            raise RemoteError(f"cannot connect ({str(e).split(chr(10))[0]})") from None
        except self._redis.exceptions.RedisError as e:
            raise RemoteError(f"{what} failed: {type(e).__name__}") from None
        except Exception as e:      # redis-py trips over a reply that is not Redis's (a proxy, another service)
            raise RemoteError(f"{what} failed: unexpected reply ({type(e).__name__} in redis-py)") from None
        finally:
            self._deadline.at = None

    def get(self, key: str, deadline: float | None = None) -> bytes | None:
        value = self._call("GET", deadline, self._client.get, self.full_key(key))
        return bytes(value) if value is not None else None

    def put(self, key: str, blob: bytes, deadline: float | None = None) -> None:
        self._call("SET", deadline, self._client.set, self.full_key(key), blob)

    def close(self) -> None:
        try:
            self._client.close()
        except Exception:
            pass
