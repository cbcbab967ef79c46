"""One judge of an entry (cache/entry.py) for the build and ``cache verify``,
and the disk tier's writer under a fault plan: in-process, no CLI."""
from __future__ import annotations

import json
import os
import signal
from pathlib import Path
from typing import Any, Callable

import pytest

from himalaya_shaderc.cache import manage
from himalaya_shaderc.cache.disk import DiskCache
from himalaya_shaderc.cache.entry import EntryState, judge
from himalaya_shaderc.cache.files import content_digest
from himalaya_shaderc.cache.key import FORMAT_VERSION
from himalaya_shaderc.cache.layout import CacheLayout
from himalaya_shaderc.faults import FaultPlan

KEY = "ab" + "0" * 62
SPIRV = (0x07230203).to_bytes(4, "little") + bytes(60)


def meta_of(spirv: bytes = SPIRV, **over: Any) -> dict[str, Any]:
    m: dict[str, Any] = {"format": FORMAT_VERSION, "key": KEY, "includes": [], "probes": [], "diagnostics": [],
                         "spv_blake3": content_digest(spirv), "spv_size": len(spirv)}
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
    "other key": (json.dumps(meta_of(key="cd" + "0" * 62)).encode(), lambda: SPIRV, EntryState.CORRUPT,
                  ".meta names another key"),
    "no includes": (json.dumps(meta_of(includes=None)).encode(), lambda: SPIRV, EntryState.CORRUPT,
                    ".meta lacks its includes"),
    "failure without diagnostics": (json.dumps(meta_of(b"", failed=True, diagnostics=None)).encode(), no_spv,
                                    EntryState.CORRUPT, ".meta of a failure lacks diagnostics"),
    "unreadable .spv": (json.dumps(meta_of()).encode(), unreadable, EntryState.CORRUPT, "unreadable .spv"),
    "not SPIR-V": (json.dumps(meta_of(bytes(64))).encode(), lambda: bytes(64), EntryState.CORRUPT,
                   "the .spv is not SPIR-V"),
    "mismatched .spv": (json.dumps(meta_of()).encode(), lambda: SPIRV[:-4] + b"\x01\x00\x00\x00",
                        EntryState.CORRUPT, "the .spv does not match its .meta (size or BLAKE3)"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_judge(case: str) -> None:
    meta, spv, state, reason = CASES[case]
    v = judge(KEY, meta, spv)
    assert (v.state, v.reason) == (state, reason)
    assert v.intact == (state is EntryState.INTACT)


def store(cache: Path, meta: bytes, spirv: bytes | None) -> None:
    spv_path, meta_path = CacheLayout(cache).entry(KEY)
    spv_path.parent.mkdir(parents=True, exist_ok=True)
    meta_path.write_bytes(meta)
    if spirv is not None:
        spv_path.write_bytes(spirv)


@pytest.mark.parametrize("case", sorted(c for c in CASES if c not in ("no .meta", "unreadable .spv")))
def test_the_build_and_verify_agree(tmp_path: Path, case: str) -> None:
    """What the disk tier serves, ``cache verify`` keeps, and the reverse;
    a newer tool's entry is kept by both, served by neither."""
    meta, spv, state, reason = CASES[case]
    try:
        spirv: bytes | None = spv()
    except OSError:
        spirv = None
    store(tmp_path, meta or b"", spirv)
    disk = DiskCache(tmp_path)
    served = disk.read_all(KEY) != []
    assert served == (state is EntryState.INTACT)
    assert disk.stats["rejected"] == (1 if state is EntryState.CORRUPT else 0)
    got = manage.verify(tmp_path)
    kept = got["removed"] == 0
    assert kept == (state in (EntryState.INTACT, EntryState.NEWER)), got
    assert got["reasons"] == ({} if kept else {reason: 1})


def test_a_build_does_not_replace_a_newer_tools_entry(tmp_path: Path) -> None:
    newer = json.dumps(meta_of(format=FORMAT_VERSION + 1, note="a newer tool's")).encode()
    store(tmp_path, newer, SPIRV)
    disk = DiskCache(tmp_path)
    assert disk.read_all(KEY) == []
    disk.write(KEY, SPIRV, meta_of(includes=[{"path": "h.glsl", "blake3": "0"}]))
    assert CacheLayout(tmp_path).meta(KEY).read_bytes() == newer
    assert not CacheLayout(tmp_path).meta(KEY, 1).exists()
    assert disk.stats["stored"] == 0 and len(disk.warnings) == 1 and "newer himalaya-shaderc" in disk.warnings[0]


def killed_writer(cache: Path, nth: int, spirv: bytes, meta: dict[str, Any]) -> None:
    """Fork a child that runs the real disk writer under a plan that SIGKILLs
    it half-way through its ``nth`` write; return once it is dead."""
    pid = os.fork()
    if pid == 0:
        try:
            DiskCache(cache, faults=FaultPlan(kill_at_write=nth)).write(KEY, spirv, meta)
        finally:
            os._exit(0)     # not reached when the plan fired
    _, status = os.waitpid(pid, 0)
    assert os.WIFSIGNALED(status) and os.WTERMSIG(status) == signal.SIGKILL


@pytest.mark.parametrize("nth", [1, 2])
@pytest.mark.parametrize("before", ["empty", "same inputs", "other inputs"])
def test_a_writer_killed_mid_write_leaves_nothing_half_written(tmp_path: Path, nth: int, before: str) -> None:
    """Killed in its .spv (1) or its .meta (2) write: the target files are
    whole (old or new), the half-written bytes sit only in a temp file, a
    build never serves a mismatched pair, and ``cache verify`` agrees."""
    old_spirv = SPIRV[:-4] + b"\x02\x00\x00\x00"
    old_meta = meta_of(old_spirv, includes=[{"path": "h.glsl", "blake3": "1"}] if before == "other inputs" else [])
    if before != "empty":
        store(tmp_path, json.dumps(old_meta).encode(), old_spirv)
    killed_writer(tmp_path, nth, SPIRV, meta_of())
    layout = CacheLayout(tmp_path)
    temps = list(layout.key_dir(KEY).glob(".*.tmp"))
    assert len(temps) == 1
    finals = {p.name: p.read_bytes() for p in layout.key_dir(KEY).iterdir() if not p.name.startswith(".")}
    for name, data in finals.items():
        if name.endswith(".spv"):
            assert data in (SPIRV, old_spirv), name
        else:
            assert json.loads(data) in (meta_of(), old_meta), name
    for _slot, (spirv, meta) in DiskCache(tmp_path).read_all(KEY):
        assert (spirv, meta) in ((SPIRV, meta_of()), (old_spirv, old_meta))
    for t in temps:
        os.utime(t, (10**9, 10**9))          # old debris of a killed writer
    manage.verify(tmp_path)
    assert not list(layout.key_dir(KEY).glob(".*.tmp"))
    assert manage.verify(tmp_path)["removed"] == 0
