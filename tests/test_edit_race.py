"""A header saved while a build runs never poisons the cache.

An entry is stored only from the bytes the compile read, and only if every
file it read still hashes the same after the compile (ccache's rule for a
file modified while compiling); otherwise the shader is compiled again, and
after a few tries it is reported with a warning and not stored.

The deterministic fault comes through the compiler a CachedShaderCompiler
is given: a ShaderCompiler that saves the other version of the header
right after its compile read it, before the cache stores the entry. The
end-to-end race swaps the header with ``cp`` + ``mv`` (an editor's save)
while a real build runs.
"""
from __future__ import annotations

import shutil
import subprocess
from pathlib import Path
from typing import Any

import pytest

from support import cli, wheel_glslang_validator, write

from himalaya_shaderc.cache.compiler import CachedShaderCompiler
from himalaya_shaderc.compile import CompileOptions, ShaderCompiler
from himalaya_shaderc.compile.types import CompileResult

HEADER_A = "#define V 1.0\n"
HEADER_B = "#define V 2.0\n"
SHADER = ('#version 450\n#include "h.glsl"\nlayout(location = 0) out vec4 o;\n'
          "void main() { o = vec4(V * 3.0); }\n")

ENGINES = ["glslang", pytest.param("glslangValidator", marks=pytest.mark.skipif(
    wheel_glslang_validator() is None, reason="no glslangValidator"))]


class SavesAfterRead(ShaderCompiler):
    """A compiler after whose compile the other version of ``h.glsl`` is
    saved: the save lands between the include callback and the store."""

    def __init__(self, header: Path, saves: int, **kw: Any) -> None:
        super().__init__(**kw)
        self.header, self.saves, self.compiles = header, saves, 0

    def compile_from_file(self, *args: Any, **kw: Any) -> CompileResult:
        result = super().compile_from_file(*args, **kw)
        self.compiles += 1
        if self.saves:
            self.saves -= 1
            now = self.header.read_text()
            self.header.write_text(HEADER_B if now == HEADER_A else HEADER_A)
        return result


def _compiler(tmp: Path, engine: str, saves: int) -> tuple[CachedShaderCompiler, SavesAfterRead]:
    opts = CompileOptions(include_roots=(tmp / "s",), project_dir=tmp)
    inner = SavesAfterRead(tmp / "s/h.glsl", saves, options=opts, engine=engine, fallback=False)
    return CachedShaderCompiler(inner, tmp / "cache", tmp, memory=False), inner


def _clean(tmp: Path, engine: str, header: str) -> bytes:
    """The module a build from an empty cache gives with ``header``."""
    clean = tmp / "clean"
    shutil.rmtree(clean, ignore_errors=True)
    write(clean, {"s/a.frag": SHADER, "s/h.glsl": header})
    cached, _ = _compiler(clean, engine, 0)
    res = cached.compile_from_file(clean / "s/a.frag", root=clean / "s")
    assert res.ok, res.diagnostics
    return res.spirv


@pytest.mark.parametrize("engine", ENGINES)
def test_a_header_saved_after_the_compile_read_it_is_not_cached_as_read(tmp_path: Path, engine: str) -> None:
    """One save after the compile read A: the entry must not pair A's module
    with B's digest. The shader is compiled again, from B, and what the
    cache holds for B is B's module."""
    write(tmp_path, {"s/a.frag": SHADER, "s/h.glsl": HEADER_A})
    cached, inner = _compiler(tmp_path, engine, saves=1)
    first = cached.compile_from_file(tmp_path / "s/a.frag", root=tmp_path / "s")
    assert first.ok and (tmp_path / "s/h.glsl").read_text() == HEADER_B
    assert inner.compiles == 2, "the save during the compile must make it compile again"
    assert first.spirv == _clean(tmp_path, engine, HEADER_B)
    assert not [d for d in first.diagnostics if "changed while" in d.message]
    # a fresh process with the same cache and header B on disk
    again, inner2 = _compiler(tmp_path, engine, saves=0)
    hit = again.compile_from_file(tmp_path / "s/a.frag", root=tmp_path / "s")
    assert hit.cached and inner2.compiles == 0
    assert hit.spirv == _clean(tmp_path, engine, HEADER_B)


@pytest.mark.parametrize("engine", ENGINES)
def test_a_header_saved_after_every_compile_is_reported_and_not_stored(tmp_path: Path, engine: str) -> None:
    """A header that changes after every compile: a bounded number of
    tries, then the result with a warning naming the header, and no entry."""
    write(tmp_path, {"s/a.frag": SHADER, "s/h.glsl": HEADER_A})
    cached, inner = _compiler(tmp_path, engine, saves=100)
    res = cached.compile_from_file(tmp_path / "s/a.frag", root=tmp_path / "s")
    assert res.ok
    assert 2 <= inner.compiles <= 4
    warned = [d for d in res.diagnostics if d.severity == "warning" and "changed while" in d.message]
    assert len(warned) == 1 and "h.glsl" in warned[0].message, res.diagnostics
    assert list((tmp_path / "cache").rglob("*.meta")) == []


SWAP = """
while [ ! -e stop ]; do
  cp B t && mv t s/h.glsl; sleep 0.003
  cp A t && mv t s/h.glsl; sleep 0.003
done
"""


def _outputs(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.glob("*.spv"))}


def test_headers_saved_during_a_real_build_leave_no_stale_entry(tmp_path: Path) -> None:
    """The issue's reproduction, smaller: 60 shaders including one header,
    which an editor saves as A and B in turn (``cp`` + ``mv``, every 3 ms)
    while a real build runs, for 2 rounds into one cache. Afterwards, with
    A and then B on disk, a build from that cache gives exactly what a
    build from an empty cache gives."""
    n = 60
    files = {f"s/f{i}.frag": '#version 450\n#include "h.glsl"\nlayout(location = 0) out vec4 o;\n'
             f"void main() {{ o = vec4(V * {i}.0); }}\n" for i in range(n)}
    write(tmp_path, {**files, "s/h.glsl": HEADER_A, "A": HEADER_A, "B": HEADER_B, "swap.sh": SWAP})
    for r in range(2):
        swapper = subprocess.Popen(["bash", "swap.sh"], cwd=tmp_path)
        try:
            cli("build", "s", "-o", f"race{r}", "--cache-dir", "cache", "-q", cwd=tmp_path, real=True)
        finally:
            (tmp_path / "stop").touch()
            swapper.wait(30)
            (tmp_path / "stop").unlink()
    bad: list[str] = []
    for name, text in (("A", HEADER_A), ("B", HEADER_B)):
        (tmp_path / "s/h.glsl").write_text(text)
        cli("build", "s", "-o", f"from-cache-{name}", "--cache-dir", "cache", "-q", cwd=tmp_path, check_rc=0)
        cli("build", "s", "-o", f"clean-{name}", "--cache-dir", f"empty-{name}", "-q", cwd=tmp_path, check_rc=0)
        got, want = _outputs(tmp_path / f"from-cache-{name}"), _outputs(tmp_path / f"clean-{name}")
        assert len(want) == n and got.keys() == want.keys()
        bad += [f"{k} with header {name}" for k in want if got[k] != want[k]]
    assert bad == [], f"{len(bad)} outputs served from entries the race poisoned: {bad[:5]}"


class SavesOnceArmed(SavesAfterRead):
    """SavesAfterRead across processes (watch's compile workers): the
    compile that removes ``arm`` saves the other header; every compile
    appends a line to ``log``."""

    def __init__(self, header: Path, arm: Path, log: Path, **kw: Any) -> None:
        super().__init__(header, 0, **kw)
        self.arm, self.log = arm, log

    def compile_from_file(self, *args: Any, **kw: Any) -> CompileResult:
        result = ShaderCompiler.compile_from_file(self, *args, **kw)
        with self.log.open("a") as f:
            f.write("compiled\n")
        try:
            self.arm.unlink()
        except FileNotFoundError:
            return result
        now = self.header.read_text()
        self.header.write_text(HEADER_B if now == HEADER_A else HEADER_A)
        return result


def test_watch_compiles_again_when_a_header_is_saved_during_its_batch(tmp_path: Path) -> None:
    """watch goes through the same rule: its batch for an edit to B, with A
    saved again right after the first compile read B, leaves every output
    as a clean build of A gives, and its memory tier serves A's modules."""
    from himalaya_shaderc.builder.runner import BuildSettings
    from himalaya_shaderc.watch import Watcher

    files = {f"src/f{i}.frag": '#version 450\n#include "h.glsl"\nlayout(location = 0) out vec4 o;\n'
             f"void main() {{ o = vec4(V * {i}.0); }}\n" for i in range(6)}
    write(tmp_path, {**files, "src/h.glsl": HEADER_A})
    src = (tmp_path / "src").resolve()
    opts = CompileOptions(include_roots=(src,), project_dir=tmp_path.resolve())
    w = Watcher(BuildSettings(sources=[src], out_dir=tmp_path / "out", cache_dir=tmp_path / "cache",
                              options=opts, jobs=2))
    header, arm, log = src / "h.glsl", tmp_path / "arm", tmp_path / "compiles.log"
    w.cached.compiler = SavesOnceArmed(header, arm, log, options=opts, fallback=False)   # the workers inherit it
    w.start()
    started = len(log.read_text().splitlines())
    arm.touch()
    header.write_text(HEADER_B)
    w.apply({header})
    assert header.read_text() == HEADER_A
    write(tmp_path / "clean", {**files, "src/h.glsl": HEADER_A})
    cli("build", "src", "-o", "out", "--cache-dir", "cache", "-q", cwd=tmp_path / "clean", check_rc=0)
    assert _outputs(tmp_path / "out") == _outputs(tmp_path / "clean/out")
    assert len(log.read_text().splitlines()) - started > 6      # the shaders that read B compiled again
    w.apply({header})           # served by the memory tier: still A's modules
    assert _outputs(tmp_path / "out") == _outputs(tmp_path / "clean/out")
    w.close()


def test_a_source_saved_during_its_compile_is_reported_and_not_stored(tmp_path: Path) -> None:
    """The key is the source as read: compiling again would give the same,
    so one compile, a warning naming the source, and no entry."""
    write(tmp_path, {"s/a.frag": SHADER, "s/h.glsl": HEADER_A})
    cached, inner = _compiler(tmp_path, "glslang", saves=0)
    source = tmp_path / "s/a.frag"
    real = inner.compile_from_file

    def then_save(*args: Any, **kw: Any) -> CompileResult:
        result = real(*args, **kw)
        source.write_text(SHADER.replace("3.0", "4.0"))
        return result

    inner.compile_from_file = then_save  # type: ignore[method-assign]
    res = cached.compile_from_file(source, root=tmp_path / "s")
    assert res.ok and inner.compiles == 1
    warned = [d for d in res.diagnostics if "changed while" in d.message]
    assert len(warned) == 1 and "a.frag" in warned[0].message
    assert list((tmp_path / "cache").rglob("*.meta")) == []
