"""The build index (builder/index.py): a no-op costs a stat per file, and the
index never serves an output whose inputs changed.

The index trusts a stat only for files too old, when it was recorded, to
have been written again since with the same stat (cache.racy); these
tests set that window to zero (the timestamps of this filesystem are
nanoseconds, and the builds are a clock tick apart) so that every build
right after another can be served from it, which is the hardest case for
staleness."""
from __future__ import annotations

import io  # noqa: F401
import json
import os
import shutil
import time
from pathlib import Path

import pytest

from himalaya_shaderc.builder import index as index_mod
from himalaya_shaderc.builder.runner import BuildSettings, run_build
from himalaya_shaderc.compile.types import CompileOptions

HEADER = b"#ifndef H\n#define H\nconst float K = 1.0;\n#endif\n"
FRAG = b'#version 450\n#include "h.glsl"\nlayout(location=0) out vec4 c;\nvoid main(){ c = vec4(K); }\n'
VERT = b"#version 450\nvoid main(){ gl_Position = vec4(0.0); }\n"


@pytest.fixture(autouse=True)
def no_racy_window(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(index_mod, "RACY_NS", -1)
    monkeypatch.setattr(index_mod, "racy", lambda stamp_ns, since_ns: stamp_ns >= since_ns)


def tree(root: Path) -> Path:
    src = root / "src"
    (src / "sub").mkdir(parents=True)
    (src / "h.glsl").write_bytes(HEADER)
    (src / "a.frag").write_bytes(FRAG)
    (src / "sub" / "b.frag").write_bytes(FRAG)
    (src / "v.vert").write_bytes(VERT)
    return src


def settings(root: Path, **kw) -> BuildSettings:  # type: ignore[no-untyped-def]
    src = (root / "src").resolve()
    opts = CompileOptions(include_roots=(src,), project_dir=root.resolve(), **kw.pop("options", {}))
    return BuildSettings(sources=[src], out_dir=root / "out", cache_dir=root / "cache", options=opts, jobs=2, **kw)


def build(root: Path, **kw):  # type: ignore[no-untyped-def]
    time.sleep(0.01)      # a new clock tick between builds and edits
    r = run_build(settings(root, **kw))
    time.sleep(0.01)
    return r


def fast(report) -> set[str]:  # type: ignore[no-untyped-def]
    return {r.job.rel for r in report.shaders if r.from_index}


def outputs(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root / "out").as_posix(): p.read_bytes() for p in (root / "out").rglob("*.spv")}


def clean_outputs(root: Path, name: str) -> dict[str, bytes]:
    ref = root.parent / name
    shutil.rmtree(ref, ignore_errors=True)
    shutil.copytree(root / "src", ref / "src")
    run_build(settings(ref))
    return outputs(ref)


def test_noop_is_served_from_the_index_and_reads_nothing(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    tree(tmp_path)
    assert build(tmp_path).count("compiled") == 3
    build(tmp_path)                          # settles the stat of the outputs written by the first build
    reads: list[str] = []
    real_open = open

    def spy(path, *a, **k):  # type: ignore[no-untyped-def]
        reads.append(str(path))
        return real_open(path, *a, **k)

    monkeypatch.setattr("builtins.open", spy)
    monkeypatch.setattr("io.open", spy)          # what pathlib's read_bytes calls
    r = build(tmp_path)
    monkeypatch.undo()
    assert fast(r) == {"a.frag", "sub/b.frag", "v.vert"}
    assert not [p for p in reads if "/src/" in p or p.endswith((".spv", ".meta"))], reads
    log = (tmp_path / "cache" / "stats.log").read_text().splitlines()
    assert json.loads(log[-1])["index_hits"] == 3


def test_header_edit_rebuilds_exactly_its_dependents(tmp_path: Path) -> None:
    src = tree(tmp_path)
    build(tmp_path)
    build(tmp_path)
    (src / "h.glsl").write_bytes(HEADER.replace(b"1.0", b"2.0"))
    r = build(tmp_path)
    assert fast(r) == {"v.vert"}
    assert {s.job.rel for s in r.shaders if s.changed} == {"a.frag", "sub/b.frag"}
    assert outputs(tmp_path) == clean_outputs(tmp_path, "ref")


def test_restore_with_old_mtime_and_same_size_is_not_served(tmp_path: Path) -> None:
    """cp -p: same size, same mtime, new ctime, other content."""
    src = tree(tmp_path)
    h = src / "h.glsl"
    build(tmp_path)
    old = h.stat()
    h.write_bytes(HEADER.replace(b"1.0", b"3.0"))
    build(tmp_path)
    build(tmp_path)
    h.write_bytes(HEADER)                          # the old content back, same size
    os.utime(h, ns=(old.st_atime_ns, old.st_mtime_ns))
    r = build(tmp_path)
    assert "a.frag" not in fast(r) and "sub/b.frag" not in fast(r)
    assert outputs(tmp_path) == clean_outputs(tmp_path, "ref")


def test_tampered_or_deleted_output_is_rewritten(tmp_path: Path) -> None:
    tree(tmp_path)
    build(tmp_path)
    build(tmp_path)
    good = outputs(tmp_path)
    out_a = tmp_path / "out" / "a.frag.spv"
    data = bytearray(out_a.read_bytes())
    data[-5] ^= 0xFF
    out_a.write_bytes(bytes(data))                 # same size, other bytes
    (tmp_path / "out" / "v.vert.spv").unlink()
    r = build(tmp_path)
    assert fast(r) == {"sub/b.frag"}
    assert outputs(tmp_path) == good


def test_probe_created_later_is_seen(tmp_path: Path) -> None:
    """sub/b.frag includes "h.glsl": its own folder first, so a new
    sub/h.glsl shadows the root one."""
    src = tree(tmp_path)
    build(tmp_path)
    build(tmp_path)
    (src / "sub" / "h.glsl").write_bytes(HEADER.replace(b"1.0", b"4.0"))
    r = build(tmp_path)
    assert "sub/b.frag" not in fast(r)
    assert outputs(tmp_path) == clean_outputs(tmp_path, "ref")


def test_other_flags_are_not_served_from_the_index(tmp_path: Path) -> None:
    tree(tmp_path)
    build(tmp_path)
    build(tmp_path)
    r = build(tmp_path, options={"defines": (("EXTRA", "1"),)})
    assert fast(r) == set()
    r = build(tmp_path, options={"defines": (("EXTRA", "1"),)})
    assert fast(r) == {"a.frag", "sub/b.frag", "v.vert"}
    r = build(tmp_path)
    assert fast(r) == set()


def test_depfile_requested_later_is_written(tmp_path: Path) -> None:
    tree(tmp_path)
    build(tmp_path)
    build(tmp_path)
    r = build(tmp_path, depfile=True)
    assert fast(r) == set()
    assert (tmp_path / "out" / "a.frag.spv.d").is_file()
    (tmp_path / "out" / "a.frag.spv.d").unlink()
    r = build(tmp_path, depfile=True)
    assert "a.frag" not in fast(r) and (tmp_path / "out" / "a.frag.spv.d").is_file()


@pytest.mark.parametrize("garbage", [b"", b"{ not json", b'{"format": 1, "jobs": 7}', b"\x00" * 64,
                                     b'{"format":1,"fingerprint":"x","paths":[[1]],"jobs":{"a.frag.spv":{}}}'])
def test_corrupt_index_is_ignored_and_rewritten(tmp_path: Path, garbage: bytes) -> None:
    tree(tmp_path)
    build(tmp_path)
    build(tmp_path)
    [idx] = (tmp_path / "cache" / "builds").iterdir()
    idx.write_bytes(garbage)
    r = build(tmp_path)
    assert r.failed == 0 and fast(r) == set()
    assert outputs(tmp_path) == clean_outputs(tmp_path, "ref")
    assert fast(build(tmp_path)) == {"a.frag", "sub/b.frag", "v.vert"}


def test_index_with_a_wrong_entry_cannot_serve_another_source(tmp_path: Path) -> None:
    """An index entry vouches only for the source path it recorded."""
    src = tree(tmp_path)
    build(tmp_path)
    build(tmp_path)
    [idx] = (tmp_path / "cache" / "builds").iterdir()
    doc = json.loads(idx.read_bytes())
    doc["jobs"]["a.frag.spv"]["src"] = doc["jobs"]["v.vert.spv"]["src"]
    idx.write_text(json.dumps(doc))
    r = build(tmp_path)
    assert "a.frag" not in fast(r)
    assert outputs(tmp_path) == clean_outputs(tmp_path, "ref")


def test_racy_window_keeps_fresh_files_out(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """With the real window, files written just before a build are not
    trusted by stat on the next one: it decides by content instead."""
    monkeypatch.setattr(index_mod, "RACY_NS", 3600 * 10**9)
    monkeypatch.setattr(index_mod, "racy", lambda stamp_ns, since_ns: stamp_ns >= since_ns - 3600 * 10**9)
    tree(tmp_path)
    build(tmp_path)
    r = build(tmp_path)
    assert fast(r) == set() and r.count("cached") == 3


def test_flags_that_report_bytes_saved_are_not_served(tmp_path: Path) -> None:
    """--report-size with --strip / --optimize against the profile also
    builds each shader with the defaults for bytes_saved: a second build
    must report the same. Without --report-size the index serves them."""
    tree(tmp_path)
    first = build(tmp_path, options={"optimize": "size"}, report_size=True)
    second = build(tmp_path, options={"optimize": "size"}, report_size=True)
    assert fast(second) == set()
    assert second.bytes_saved == first.bytes_saved is not None
    build(tmp_path, options={"optimize": "size"})
    third = build(tmp_path, options={"optimize": "size"})
    assert len(fast(third)) == len(third.shaders) == 3 and third.bytes_saved is None


def _twins(a: Path, b: Path, data_a: bytes, data_b: bytes) -> None:
    """Write two files of one size whose size, mtime and ctime are equal:
    only their inode tells them apart (as after swapping folders by mv)."""
    assert len(data_a) == len(data_b)
    for _ in range(200):
        a.write_bytes(data_a)
        b.write_bytes(data_b)
        os.utime(a, ns=(10**18, 10**18))
        os.utime(b, ns=(10**18, 10**18))
        if a.stat().st_ctime_ns == b.stat().st_ctime_ns:
            return
    pytest.skip("could not give two files one ctime")


def test_folders_swapped_by_mv_are_not_served(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """mv keeps a file's size, mtime and ctime: two folders whose files
    have equal stats, swapped, differ only in the files' inodes. Neither
    the index nor the .meta's include stats may serve the old outputs."""
    from himalaya_shaderc.cache import compiler as cache_compiler

    monkeypatch.setattr(cache_compiler, "RACY_NS", -1, raising=False)   # its .meta stat rule, if any
    src = tmp_path / "src"
    for d in ("dirA", "dirB"):
        (src / d).mkdir(parents=True)
    frag = b'#version 450\n#include "h.glsl"\nlayout(location=0) out vec4 o;\nvoid main(){ o = vec4(K); }\n'
    _twins(src / "dirA" / "x.frag", src / "dirB" / "x.frag", frag, frag.replace(b"(K)", b"(J)"))
    _twins(src / "dirA" / "y.frag", src / "dirB" / "y.frag", frag, frag)   # one key: only h.glsl differs
    _twins(src / "dirA" / "h.glsl", src / "dirB" / "h.glsl", b"const float K = 0.111, J = 0.5;\n",
           b"const float K = 0.999, J = 0.7;\n")
    build(tmp_path)
    build(tmp_path)
    (src / "dirA").rename(src / "dirC")
    (src / "dirB").rename(src / "dirA")
    (src / "dirC").rename(src / "dirB")
    r = build(tmp_path)
    assert fast(r) == set()
    assert outputs(tmp_path) == clean_outputs(tmp_path, "ref")


def test_the_stat_signatures_hold_the_inode() -> None:
    from himalaya_shaderc.cache.files import FileHashes

    from types import SimpleNamespace
    from typing import Any

    st: Any = os.stat(__file__)
    fields = ("st_size", "st_mtime_ns", "st_ctime_ns", "st_ino", "st_dev")
    st = SimpleNamespace(**{f: getattr(st, f) for f in fields})
    moved: Any = SimpleNamespace(**{**vars(st), "st_ino": st.st_ino + 1})
    assert index_mod._sig(st) != index_mod._sig(moved)
    hashes = FileHashes()
    hashes.digest(Path(__file__), st)
    from himalaya_shaderc.cache import files as files_mod

    calls: list[Path] = []
    real = files_mod.read_with_stat

    def spy(path: Path) -> Any:
        calls.append(path)
        return real(path)

    import unittest.mock

    with unittest.mock.patch.object(files_mod, "read_with_stat", spy):
        hashes.digest(Path(__file__), st)
        assert calls == []
        hashes.digest(Path(__file__), moved)
    assert calls == [Path(__file__)]


def _wrapper(path: Path, real: str, args: str) -> str:
    path.write_text(f'#!/bin/sh\nexec {real} {args} "$@"\n')
    path.chmod(0o755)
    return str(path)


def test_another_glslang_validator_with_the_same_version_is_not_served(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """HIMALAYA_SHADERC_GLSLANG_VALIDATOR pointed at another program (or
    the program changed in place) with the same --version: neither the
    index nor the cache serves the old outputs (ccache's compiler_check =
    mtime)."""
    real = shutil.which("glslangValidator")
    if real is None:
        pytest.skip("no glslangValidator")
    src = tmp_path / "src"
    src.mkdir()
    (src / "a.frag").write_bytes(b"#version 450\n#ifndef EXTRA\n#define EXTRA 1.0\n#endif\n"
                                 b"layout(location=0) out vec4 c;\nvoid main(){ c = vec4(EXTRA); }\n")
    plain = _wrapper(tmp_path / "plain.sh", real, "")
    monkeypatch.setenv("HIMALAYA_SHADERC_GLSLANG_VALIDATOR", plain)
    build(tmp_path, engine="glslangValidator")
    before = outputs(tmp_path)
    build(tmp_path, engine="glslangValidator")
    monkeypatch.setenv("HIMALAYA_SHADERC_GLSLANG_VALIDATOR",
                       _wrapper(tmp_path / "extra.sh", real, "-DEXTRA=7.0"))
    r = build(tmp_path, engine="glslangValidator")
    assert r.count("compiled") == 1
    assert outputs(tmp_path) != before
    monkeypatch.setenv("HIMALAYA_SHADERC_GLSLANG_VALIDATOR", plain)
    build(tmp_path, engine="glslangValidator")
    assert outputs(tmp_path) == before
    _wrapper(tmp_path / "plain.sh", real, "-DEXTRA=3.0")       # changed in place
    r = build(tmp_path, engine="glslangValidator")
    assert r.count("compiled") == 1 and outputs(tmp_path) != before


def test_a_fallback_to_glslang_validator_leaves_no_noop_record(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The no-op fast path replays without loading the engine, so it must
    not stand in for a program it never stats: only an in-process engine's
    no-op is offered to it (cli/noop.py)."""
    from himalaya_shaderc.compile import glslang_lib
    from himalaya_shaderc.errors import EnvironmentError_

    if shutil.which("glslangValidator") is None:
        pytest.skip("no glslangValidator")

    def unavailable(self: object) -> None:
        raise EnvironmentError_("not here")

    monkeypatch.setattr(glslang_lib.GlslangLibEngine, "__init__", unavailable)
    tree(tmp_path)
    build(tmp_path)
    build(tmp_path)
    r = build(tmp_path)
    assert fast(r) == {"a.frag", "sub/b.frag", "v.vert"} and r.noop is None


def test_the_racy_rule_of_fine_and_coarse_timestamps() -> None:
    """A stamp with a sub-millisecond part (a filesystem with fine
    timestamps) is racy only within FINE_NS of the read; one without (whole
    seconds, FAT's two) within RACY_NS."""
    from himalaya_shaderc.cache.racy import FINE_NS, RACY_NS, racy

    read = 1_700_000_000_000_000_000
    fine = read - FINE_NS - 1_234
    assert not racy(fine, read) and racy(read - FINE_NS + 1_234, read)
    assert racy(read - 1_234, read) and racy(read + 5_678, read)
    coarse = read - 10**9          # whole seconds: maybe from a filesystem that keeps only those
    assert racy(coarse, read) and not racy(read - RACY_NS - 10**9, read)


def test_a_header_edited_a_moment_before_the_build_is_trusted_on_the_next(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """With the real rule, on this filesystem of fine timestamps, an edit
    more than FINE_NS before a build is trusted by stat on the next build:
    the no-op right after a build costs a stat per file."""
    from himalaya_shaderc.cache import racy as racy_mod

    monkeypatch.setattr(index_mod, "racy", racy_mod.racy)
    src = tree(tmp_path)
    build(tmp_path)
    (src / "h.glsl").write_bytes(HEADER.replace(b"1.0", b"2.0"))
    if os.stat(src / "h.glsl").st_ctime_ns % 1_000_000 == 0:
        pytest.skip("this filesystem's timestamps look coarse")
    time.sleep(racy_mod.FINE_NS / 1e9 + 0.02)
    assert build(tmp_path).count("compiled") == 2
    assert fast(build(tmp_path)) == {"a.frag", "sub/b.frag", "v.vert"}
