"""Redis (and Redis over TLS), through redis-py. Eviction is Redis's own:
run the server with ``maxmemory-policy allkeys-lru``."""
from __future__ import annotations

from typing import Any

from . import RemoteError, RemoteStorage


class RedisStorage(RemoteStorage):
    def __init__(self, url: str, namespace: str, timeout: float) -> None:
        super().__init__(url, namespace, timeout)
        try:
            import redis
        except ImportError as e:  # pragma: no cover - in requirements.lock
            raise RemoteError("the redis package is missing (pip install redis)") from e
        self._redis = redis
        try:
            self._client: Any = redis.Redis.from_url(url, socket_timeout=timeout, socket_connect_timeout=timeout,
                                                     retry_on_timeout=False, health_check_interval=0)
        except ValueError as e:
            raise RemoteError(f"bad Redis URL: {e}") from None

    def _call(self, what: str, fn: Any, *args: Any) -> Any:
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

    def get(self, key: str) -> bytes | None:
        value = self._call("GET", self._client.get, self.full_key(key))
        return bytes(value) if value is not None else None

    def put(self, key: str, blob: bytes) -> None:
        self._call("SET", self._client.set, self.full_key(key), blob)

    def close(self) -> None:
        try:
            self._client.close()
        except Exception:
            pass
