"""Compile worker processes (builder/workers.py): same bytes as one process,
a crash fails one shader, --fail-fast stops them."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

import faults as fault_driver
from himalaya_shaderc.builder.workers import FORK_AT
from himalaya_shaderc.faults import FaultPlan

REPO = Path(__file__).resolve().parent.parent


def tree(root: Path, n: int) -> None:
    src = root / "src"
    src.mkdir(parents=True)
    (src / "common.glsl").write_text("#ifndef C\n#define C\nfloat k(float x) { return x * 2.0; }\n#endif\n")
    for i in range(n):
        (src / f"s{i:02d}.frag").write_text(
            f'#version 450\n#include "common.glsl"\nlayout(location = 0) out vec4 o;\n'
            f"void main() {{ o = vec4(k({i}.0)); }}\n")


def build(root: Path, *args: str, faults: FaultPlan | None = None) -> tuple[int, dict]:
    if faults is not None:
        p = fault_driver.run(faults, "build", "src", "--json", *args, cwd=root)
        return p.returncode, json.loads(p.stdout)
    p = subprocess.run([sys.executable, "-m", "himalaya_shaderc", "build", "src", "--json", *args], cwd=root,
                       capture_output=True, text=True, env=dict(os.environ), timeout=300)
    assert "Traceback" not in p.stderr, p.stderr
    return p.returncode, json.loads(p.stdout)


def build_here(root: Path, *args: str) -> tuple[int, dict]:
    """``build`` in this process: for a one-process reference build."""
    from support import cli

    p = cli("build", "src", "--json", *args, cwd=root)
    return p.returncode, json.loads(p.stdout)


def run_build_j2(root: Path) -> Any:
    """``run_build`` of ``root``/src at -j2 in this process: its BuildReport."""
    from himalaya_shaderc.builder.runner import run_build
    from himalaya_shaderc.builder.settings import BuildSettings
    from himalaya_shaderc.compile.types import CompileOptions

    src = (root / "src").resolve()
    return run_build(BuildSettings(sources=[src], out_dir=root / "out", cache_dir=root / "cache",
                                   options=CompileOptions(include_roots=(src,), project_dir=root.resolve()), jobs=2))


def outputs(root: Path, out: str) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in (root / out).rglob("*.spv")}


def test_processes_give_the_bytes_of_one_process(tmp_path: Path) -> None:
    n = FORK_AT + 8
    tree(tmp_path, n)
    rc1, one = build_here(tmp_path, "-j1", "-o", "one", "--cache-dir", "c1")
    rc2, two = build(tmp_path, "-j2", "-o", "two", "--cache-dir", "c2")
    assert rc1 == rc2 == 0
    assert one["summary"]["compiled"] == two["summary"]["compiled"] == n
    assert outputs(tmp_path, "one") == outputs(tmp_path, "two")
    assert [s["key"] for s in one["shaders"]] == [s["key"] for s in two["shaders"]]
    assert [s["source"] for s in two["shaders"]] == sorted(s["source"] for s in two["shaders"])
    runs = (tmp_path / "c2" / "stats.log").read_text().splitlines()
    assert json.loads(runs[-1])["stored"] == n           # the workers' counters reach the parent
    rc, again = build(tmp_path, "-j2", "-o", "two", "--cache-dir", "c2")
    assert rc == 0 and again["summary"]["cached"] == n


def test_a_crashing_compile_fails_only_its_shader(tmp_path: Path) -> None:
    n = FORK_AT + 8
    tree(tmp_path, n)
    rc, doc = build(tmp_path, "-j2", faults=FaultPlan(crash_at=frozenset({"s05.frag"})))
    assert rc == 1
    by = {Path(s["source"]).name: s for s in doc["shaders"]}
    assert by["s05.frag"]["status"] == "failed"
    assert "compiler crashed" in by["s05.frag"]["diagnostics"][0]["message"]
    assert "signal SIGSEGV" in by["s05.frag"]["diagnostics"][0]["message"]
    # the others are built, each once: only the crashed worker's shader is lost
    assert all(s["status"] == "compiled" for name, s in by.items() if name != "s05.frag")
    assert not (tmp_path / "build/shaders/s05.frag.spv").exists()
    rc, _ = build_here(tmp_path, "-j1", "-o", "ref", "--cache-dir", "ref-cache")
    ref = outputs(tmp_path, "ref")
    assert rc == 0 and {k: v for k, v in ref.items() if k != "s05.frag.spv"} == outputs(tmp_path, "build/shaders")
    rc, doc = build(tmp_path, "-j2")
    assert rc == 0 and doc["summary"]["compiled"] == 1 and doc["summary"]["cached"] == n - 1


@pytest.mark.parametrize("jobs", ["-j1", "-j2"])
def test_a_crash_among_few_misses_fails_only_its_shader(tmp_path: Path, jobs: str) -> None:
    """7 misses, fewer than FORK_AT: a compiler crash there fails its shader
    as it does among many, and the build goes on."""
    tree(tmp_path, 7)
    rc, doc = build(tmp_path, jobs, faults=FaultPlan(crash_at=frozenset({"s03.frag"})))
    assert rc == 1
    by = {Path(s["source"]).name: s for s in doc["shaders"]}
    assert by["s03.frag"]["status"] == "failed"
    message = by["s03.frag"]["diagnostics"][0]["message"]
    assert "compiler crashed" in message and "signal SIGSEGV" in message, message
    assert all(s["status"] == "compiled" for name, s in by.items() if name != "s03.frag")
    assert sorted(outputs(tmp_path, "build/shaders")) == sorted(f"s{i:02d}.frag.spv" for i in range(7) if i != 3)


def test_fail_fast_stops_the_workers(tmp_path: Path) -> None:
    n = 6 * FORK_AT
    tree(tmp_path, n)
    (tmp_path / "src" / "s00.frag").write_text("#version 450\nvoid main() { int x = ; }\n")
    rc, doc = build(tmp_path, "-j2", "--fail-fast")
    assert rc == 1
    stopped = [s for s in doc["shaders"] if s["status"] == "skipped"]
    assert stopped, "no shader was left unbuilt"
    assert doc["summary"]["failed"] == 1 and doc["summary"]["skipped"] == len(stopped)
    assert doc["summary"]["compiled"] < n - 1


def test_few_misses_fork_their_workers_once_the_lookups_are_done(tmp_path: Path, monkeypatch: Any) -> None:
    # 24 misses, as a shared header's dependents: no worker is forked before the last lookup
    # (a fork then would not pay), and then as many as -j, the cores and the misses allow
    from himalaya_shaderc.builder import workers

    events: list[str] = []
    add = workers.MissCompiler.add

    def added(self: workers.MissCompiler, i: int, prep: Any) -> None:
        events.append("miss")
        add(self, i, prep)

    class Pool(workers.ProcessPool):
        def __init__(self, make: Any, size: int, **kw: Any) -> None:
            events.append(f"fork {size}")
            super().__init__(make, size, **kw)

    monkeypatch.setattr(workers.MissCompiler, "add", added)
    monkeypatch.setattr(workers, "ProcessPool", Pool)
    tree(tmp_path, 24)
    report = run_build_j2(tmp_path)
    assert [s.status.value for s in report.shaders] == ["compiled"] * 24
    assert events == ["miss"] * 24 + [f"fork {min(2, len(os.sched_getaffinity(0)))}"]


def test_the_parent_builds_the_first_misss_tables_before_it_forks(tmp_path: Path, monkeypatch: Any) -> None:
    from himalaya_shaderc.builder import workers
    from himalaya_shaderc.compile.glslang_lib import GlslangLibEngine

    events: list[tuple[str, str]] = []
    prewarm = GlslangLibEngine.prewarm

    def recorded(self: GlslangLibEngine, tables: str) -> None:
        prewarm(self, tables)
        events.append(("built", tables))

    class Pool(workers.ProcessPool):
        def __init__(self, *a: Any, **kw: Any) -> None:
            events.append(("fork", ""))
            super().__init__(*a, **kw)

    monkeypatch.setattr(GlslangLibEngine, "prewarm", recorded)
    monkeypatch.setattr(workers, "ProcessPool", Pool)
    tree(tmp_path, 2 * FORK_AT)
    report = run_build_j2(tmp_path)
    assert [s.status.value for s in report.shaders] == ["compiled"] * (2 * FORK_AT)
    assert events == [("built", "450"), ("fork", "")]      # once, in the parent, before the workers exist


def test_few_misses_have_their_tables_built_once_after_the_lookups(tmp_path: Path, monkeypatch: Any) -> None:
    """Few misses: no table is built while lookups go on (a thread building
    them ahead made a leaf edit slower and a header edit no faster,
    docs/performance.md), then the parent builds them once, before it forks."""
    from himalaya_shaderc.builder import workers
    from himalaya_shaderc.compile.glslang_lib import GlslangLibEngine

    events: list[str] = []
    prewarm, add = GlslangLibEngine.prewarm, workers.MissCompiler.add

    def recorded(self: GlslangLibEngine, tables: str) -> None:
        events.append(f"tables {tables}")
        prewarm(self, tables)

    def added(self: workers.MissCompiler, i: int, prep: Any) -> None:
        events.append("miss")
        add(self, i, prep)

    class Pool(workers.ProcessPool):
        def __init__(self, *a: Any, **kw: Any) -> None:
            events.append("fork")
            super().__init__(*a, **kw)

    monkeypatch.setattr(GlslangLibEngine, "prewarm", recorded)
    monkeypatch.setattr(workers.MissCompiler, "add", added)
    monkeypatch.setattr(workers, "ProcessPool", Pool)
    tree(tmp_path, 3)
    report = run_build_j2(tmp_path)
    assert [s.status.value for s in report.shaders] == ["compiled"] * 3
    assert events == ["miss", "miss", "miss", "tables 450", "fork"]
