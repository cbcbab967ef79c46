"""The disk key: XXH3-128 over every input that decides the output bytes."""
from __future__ import annotations

import json
from typing import Any

import xxhash

FORMAT_VERSION = 2      # 2: a success records its warnings


def cache_key(*, identity: str, stage: str, flags: dict[str, Any], source_path: str, source: bytes,
              extra: dict[str, object] | None = None) -> str:
    """Hex XXH3-128 of the cache format version, the engine identity (name and
    exact versions of front end, optimiser and validator), the stage, the
    compile flags (``CompileOptions.flags()``: target env, profile,
    optimisation and strip, the sorted defines, the include roots relative to
    the project), the shader's path relative to its root, and its source
    bytes. No absolute path enters the key."""
    header = json.dumps({
        "format": FORMAT_VERSION, "identity": identity, "stage": stage, **flags,
        "source_path": source_path, "extra": extra or {},
    }, sort_keys=True, separators=(",", ":")).encode()
    h = xxhash.xxh3_128()
    h.update(len(header).to_bytes(8, "little"))
    h.update(header)
    h.update(source)
    return h.hexdigest()
