"""One judge of an entry (cache/entry.py) for the build and ``cache verify``:
in-process, no CLI."""
from __future__ import annotations

import json
from typing import Any, Callable

import pytest

from himalaya_shaderc.cache.entry import EntryState, judge
from himalaya_shaderc.cache.files import file_digest
from himalaya_shaderc.cache.key import FORMAT_VERSION

KEY = "ab" + "0" * 30
SPIRV = (0x07230203).to_bytes(4, "little") + bytes(60)


def meta_of(spirv: bytes = SPIRV, **over: Any) -> dict[str, Any]:
    m: dict[str, Any] = {"format": FORMAT_VERSION, "key": KEY, "includes": [], "probes": [], "diagnostics": [],
                         "spv_xxh3": file_digest(spirv), "spv_size": len(spirv)}
    return m | over


def no_spv() -> bytes:
    raise FileNotFoundError("x.spv")


def unreadable() -> bytes:
    raise PermissionError("x.spv")


CASES: dict[str, tuple[bytes | None, Callable[[], bytes], EntryState, str | None]] = {
    "intact": (json.dumps(meta_of()).encode(), lambda: SPIRV, EntryState.INTACT, None),
    "cached failure": (json.dumps(meta_of(b"", failed=True)).encode(), no_spv, EntryState.INTACT, None),
    "no .meta": (None, lambda: SPIRV, EntryState.MISSING, None),
    "no .spv": (json.dumps(meta_of()).encode(), no_spv, EntryState.INCOMPLETE, "a .meta without its .spv"),
    "newer format": (json.dumps(meta_of(format=FORMAT_VERSION + 1)).encode(), lambda: SPIRV, EntryState.NEWER,
                     f".meta format {FORMAT_VERSION + 1} of a newer himalaya-shaderc"),
    "garbage .meta": (b"\x00\xffnot json", lambda: SPIRV, EntryState.CORRUPT, "unreadable .meta"),
    ".meta is a list": (b"[]", lambda: SPIRV, EntryState.CORRUPT, "unreadable .meta"),
    "older format": (json.dumps(meta_of(format=1)).encode(), lambda: SPIRV, EntryState.CORRUPT,
                     "unknown .meta format"),
    "other key": (json.dumps(meta_of(key="cd" + "0" * 30)).encode(), lambda: SPIRV, EntryState.CORRUPT,
                  ".meta names another key"),
    "no includes": (json.dumps(meta_of(includes=None)).encode(), lambda: SPIRV, EntryState.CORRUPT,
                    ".meta lacks its includes"),
    "failure without diagnostics": (json.dumps(meta_of(b"", failed=True, diagnostics=None)).encode(), no_spv,
                                    EntryState.CORRUPT, ".meta of a failure lacks diagnostics"),
    "unreadable .spv": (json.dumps(meta_of()).encode(), unreadable, EntryState.CORRUPT, "unreadable .spv"),
    "not SPIR-V": (json.dumps(meta_of(bytes(64))).encode(), lambda: bytes(64), EntryState.CORRUPT,
                   "the .spv is not SPIR-V"),
    "mismatched .spv": (json.dumps(meta_of()).encode(), lambda: SPIRV[:-4] + b"\x01\x00\x00\x00",
                        EntryState.CORRUPT, "the .spv does not match its .meta (size or XXH3)"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_judge(case: str) -> None:
    meta, spv, state, reason = CASES[case]
    v = judge(KEY, meta, spv)
    assert (v.state, v.reason) == (state, reason)
    assert v.intact == (state is EntryState.INTACT)
