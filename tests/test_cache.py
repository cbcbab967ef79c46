"""The disk cache: anything broken is a miss, rebuilt silently."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from support import DATA, N_BUNDLED, cli, cli_json, run_subprocess


def entries(cache: Path) -> list[Path]:
    return sorted(cache.rglob("*.meta"))


def build_ok(project: Path) -> dict:
    return cli_json(cwd=project, check_rc=0)


def clean_outputs(project: Path) -> dict[str, bytes]:
    return {str(p.relative_to(project / "build")): p.read_bytes()
            for p in sorted((project / "build").rglob("*.spv"))}


CORRUPTION = DATA / "cache_corruption"
# how case.toml's "spv" and "meta" change a cache file (``case`` is the case folder)
DAMAGE: dict[str, Callable[[Path, Path, dict[str, Any]], object]] = {
    "replace": lambda f, case, spec: f.write_bytes((case / ("entry" + f.suffix)).read_bytes()),
    "truncate": lambda f, case, spec: f.write_bytes(f.read_bytes()[:-8] if f.suffix == ".spv" else f.read_bytes()[:30]),
    "bitflip": lambda f, case, spec: f.write_bytes(f.read_bytes()[:40] + bytes([f.read_bytes()[40] ^ 1])
                                                   + f.read_bytes()[41:]),
    "empty": lambda f, case, spec: f.write_bytes(b""),
    "delete": lambda f, case, spec: f.unlink(),
    "nest": lambda f, case, spec: f.write_bytes(b"[" * 100_000 + b"]" * 100_000),
    "fifo": lambda f, case, spec: (f.unlink(), os.mkfifo(f)),
    "null_include": lambda f, case, spec: f.write_text(json.dumps(
        {**json.loads(f.read_text()), "includes": json.loads(f.read_text())["includes"] + [{"path": None}]})),
}


def within(seconds: float, *args: str, cwd: Path, rc: int) -> dict[str, Any]:
    """``himalaya-shaderc ARGS --json``'s document, run in a subprocess that
    fails the test, instead of hanging it, past ``seconds`` (a reader
    blocked on a FIFO)."""
    p = run_subprocess([sys.executable, "-m", "himalaya_shaderc", *args, "--json"], cwd=cwd, timeout=seconds)
    assert p.returncode == rc and "Traceback" not in p.stderr, p.stderr
    doc: dict[str, Any] = json.loads(p.stdout)
    return doc


def damage(project: Path, case: Path) -> list[Path]:
    """Every entry's files damaged as ``case``'s case.toml says; the .meta paths."""
    spec = tomllib.loads((case / "case.toml").read_text())
    assert set(spec) <= {"spv", "meta"} and {"spv", "meta"} & set(spec), spec
    metas = entries(project / "cache")
    for meta in metas:
        for part in ("spv", "meta"):
            if part in spec:
                DAMAGE[spec[part]](meta.with_suffix("." + part), case, spec)
    return metas


@pytest.mark.parametrize("kind", sorted(p.name for p in CORRUPTION.iterdir()))
def test_corrupt_entries_are_rebuilt(project, kind):
    """tests/data/cache_corruption/KIND: every entry damaged as case.toml says is a miss, rebuilt."""
    build_ok(project)
    reference = clean_outputs(project)
    shutil.rmtree(project / "build")
    metas = damage(project, CORRUPTION / kind)
    report = within(120, "build", cwd=project, rc=0)
    assert report["summary"]["compiled"] == len(metas), kind
    assert report["summary"]["failed"] == 0
    assert clean_outputs(project) == reference
    report = build_ok(project)  # and the cache is healthy again
    assert report["summary"]["cached"] == len(metas)


@pytest.mark.parametrize("kind", sorted(p.name for p in CORRUPTION.iterdir()))
def test_verify_counts_and_removes_every_damaged_entry(project: Path, kind: str) -> None:
    """tests/data/cache_corruption/KIND: ``cache verify`` finds each entry
    damaged as case.toml says, removes it and exits 1; then the cache is clean."""
    build_ok(project)
    metas = damage(project, CORRUPTION / kind)
    got = within(120, "cache", "verify", cwd=project, rc=1)
    assert got["removed"] == len(metas), got
    assert json.loads(cli("cache", "verify", "--json", cwd=project, check_rc=0).stdout)["removed"] == 0


def test_a_newer_tools_entries_are_neither_trusted_nor_replaced(project):
    """Two tool versions share one cache folder: this tool compiles the
    shaders whose entries a newer tool wrote, leaves those entries as they
    are (build after build), warns once, and ``cache verify`` keeps them."""
    build_ok(project)
    reference = clean_outputs(project)
    metas = entries(project / "cache")
    for meta in metas:
        meta.write_text(json.dumps({**json.loads(meta.read_text()), "format": 99}))
    newer = {m: m.read_bytes() for m in metas}
    for _ in range(2):
        shutil.rmtree(project / "build")
        report = build_ok(project)
        assert report["summary"]["compiled"] == len(metas)
        assert clean_outputs(project) == reference
        assert {m: m.read_bytes() for m in entries(project / "cache")} == newer
        assert [w for w in report["summary"]["warnings"] if "newer himalaya-shaderc" in w] != []
    got = json.loads(cli("cache", "verify", "--json", cwd=project, check_rc=0).stdout)
    assert got["removed"] == 0
    assert {m: m.read_bytes() for m in entries(project / "cache")} == newer


def test_swapped_spv_and_meta_is_detected(project):
    build_ok(project)
    reference = clean_outputs(project)
    shutil.rmtree(project / "build")
    a, b = entries(project / "cache")[:2]
    spv_a, spv_b = a.with_suffix(".spv").read_bytes(), b.with_suffix(".spv").read_bytes()
    a.with_suffix(".spv").write_bytes(spv_b)
    b.with_suffix(".spv").write_bytes(spv_a)
    report = build_ok(project)
    assert report["summary"]["compiled"] == 2
    assert clean_outputs(project) == reference


def test_concurrent_writers_leave_valid_entries(project):
    env = dict(os.environ, NO_COLOR="1")
    procs = [subprocess.Popen([sys.executable, "-m", "himalaya_shaderc", "build", "-q", "-j", "1"], cwd=project,
                              env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE) for _ in range(4)]
    assert [p.wait(timeout=300) for p in procs] == [0, 0, 0, 0], [p.stderr.read() for p in procs]
    reference = clean_outputs(project)
    shutil.rmtree(project / "build")
    report = build_ok(project)
    assert report["summary"]["compiled"] == 0  # every entry valid
    assert clean_outputs(project) == reference
    assert not list((project / "cache").rglob("*.tmp"))


def test_unwritable_cache_still_builds(project):
    """A cache folder that cannot be created (even as root): one warning, outputs still built."""
    (project / "blocker").write_text("a file where the cache folder should be")
    report = cli_json("--cache-dir", "blocker/cache", cwd=project, check_rc=0)
    assert report["summary"]["compiled"] >= N_BUNDLED
    assert any("not writable" in w for w in report["summary"]["warnings"])
    assert len(list((project / "build/shaders").rglob("*.spv"))) == report["summary"]["compiled"]


def test_failures_are_cached_and_invalidated_like_successes(tmp_path):
    """A failing shader is not recompiled while nothing it read changes; a
    fixed header, or a header created where a lookup found nothing,
    recompiles it."""
    from support import cli_json, write

    write(tmp_path, {"shaders/a.frag": '#version 450\n#include "lib.glsl"\n#include "gone.glsl"\nvoid main() {}\n',
                     "shaders/lib.glsl": "float f() { return 1.0; }\n"})
    first = cli_json("shaders", real=True, cwd=tmp_path, check_rc=1)
    assert first["shaders"][0]["status"] == "failed"
    assert "gone.glsl" in first["shaders"][0]["diagnostics"][0]["message"]
    again = cli_json("shaders", cwd=tmp_path, check_rc=1)
    assert again["shaders"][0]["diagnostics"] == first["shaders"][0]["diagnostics"]
    write(tmp_path, {"shaders/gone.glsl": "float g() { return 2.0; }\n"})
    fixed = cli_json("shaders", cwd=tmp_path, check_rc=0)
    assert fixed["shaders"][0]["status"] == "compiled"
    # a syntax error in a header: cached failure, then fixing the header recompiles
    write(tmp_path, {"shaders/lib.glsl": "float f() { return 1.0 }\n"})
    broken = cli_json("shaders", cwd=tmp_path, check_rc=1)
    assert broken["shaders"][0]["diagnostics"][0]["file"].endswith("lib.glsl")
    assert cli_json("shaders", cwd=tmp_path, check_rc=1)["shaders"][0]["diagnostics"] == broken["shaders"][0]["diagnostics"]
    write(tmp_path, {"shaders/lib.glsl": "float f() { return 3.0; }\n"})
    assert cli_json("shaders", cwd=tmp_path, check_rc=0)["shaders"][0]["status"] == "compiled"
