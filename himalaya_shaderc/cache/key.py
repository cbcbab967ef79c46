"""The disk key: BLAKE3 over every input that decides the output bytes.

A cryptographic hash: two inputs with one key cannot be crafted (a fast
hash such as XXH3 has published collision generators), so a crafted
source in a pull request cannot take over another shader's entry."""
from __future__ import annotations

import json
from typing import Any

import blake3

FORMAT_VERSION = 3      # 2: a success records its warnings; 3: BLAKE3 keys and digests


def cache_key(*, identity: str, stage: str, flags: dict[str, Any], source_path: str, source: bytes,
              extra: dict[str, object] | None = None) -> str:
    """Hex BLAKE3 (256 bits) of the cache format version, the engine identity (name and
    exact versions of front end, optimiser and validator), the stage, the
    compile flags (``CompileOptions.flags()``: target env, profile,
    optimisation and strip, the sorted defines, the include roots relative to
    the project), the shader's path relative to its root, and its source
    bytes. No absolute path enters the key."""
    header = json.dumps({
        "format": FORMAT_VERSION, "identity": identity, "stage": stage, **flags,
        "source_path": source_path, "extra": extra or {},
    }, sort_keys=True, separators=(",", ":")).encode()
    h = blake3.blake3()
    h.update(len(header).to_bytes(8, "little"))
    h.update(header)
    h.update(source)
    return h.hexdigest()
