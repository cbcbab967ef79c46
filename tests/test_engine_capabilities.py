"""What a build relies on of an engine is declared on the engine class
(compile/engine.py), not read from its name or its diagnostics' text."""
from __future__ import annotations

from pathlib import Path

import pytest

from himalaya_shaderc.cache.compiler import CachedShaderCompiler
from himalaya_shaderc.compile import ShaderCompiler
from himalaya_shaderc.compile.engine import Engine
from himalaya_shaderc.compile.includer import FileIncluder
from himalaya_shaderc.compile.types import CompileOptions, Diagnostic, FrontEndResult
from himalaya_shaderc.stages import ShaderStage


def test_the_engines_declare_their_capabilities() -> None:
    from himalaya_shaderc.compile.glslang_lib import GlslangLibEngine
    from himalaya_shaderc.compile.glslang_validator import GlslangValidatorEngine

    assert GlslangLibEngine.in_process and GlslangLibEngine.sees_every_read
    assert not GlslangValidatorEngine.in_process and not GlslangValidatorEngine.sees_every_read


def fake(in_process: bool, sees_every_read: bool) -> Engine:
    """An engine named like neither real one, whose every compile fails."""
    class Fake(Engine):
        name = "fake"

        @property
        def version(self) -> str:
            return "1"

        def compile(self, source: Path, text: bytes, stage: ShaderStage, options: CompileOptions,
                    includer: FileIncluder) -> FrontEndResult:
            return FrontEndResult(None, [Diagnostic(str(source), 1, "error", "boom")], [], [])

    Fake.in_process, Fake.sees_every_read = in_process, sees_every_read
    return Fake()


def cached_with(tmp_path: Path, engine: Engine) -> tuple[CachedShaderCompiler, Path]:
    compiler = ShaderCompiler(CompileOptions(project_dir=tmp_path))
    compiler.engine = engine
    (tmp_path / "a.frag").write_text("#version 450\nvoid main() {}\n")
    return CachedShaderCompiler(compiler, tmp_path / "cache", tmp_path, memory=False), tmp_path / "a.frag"


@pytest.mark.parametrize("sees_every_read", [True, False])
def test_a_failure_is_cached_when_the_engine_sees_every_read(tmp_path: Path, sees_every_read: bool) -> None:
    cached, src = cached_with(tmp_path, fake(False, sees_every_read))
    first = cached.compile_from_file(src)
    assert not first.ok and not first.cached
    assert cached.compile_from_file(src).cached is sees_every_read


def test_a_failure_of_the_optimizer_is_not_cached(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from himalaya_shaderc.compile.glslang_lib import GlslangLibEngine

    cached, src = cached_with(tmp_path, GlslangLibEngine())
    # the tools object is shared by every compiler of the process: patched for this test only
    monkeypatch.setattr(cached.compiler.tools, "optimize", lambda *a, **k: (None, "boom"))
    first = cached.compile_from_file(src)
    assert not first.ok and first.diagnostics[-1].message == "SPIR-V optimizer failed: boom"
    assert not cached.compile_from_file(src).cached


@pytest.mark.parametrize("in_process", [True, False])
def test_workers_fork_for_an_in_process_engine(tmp_path: Path, in_process: bool) -> None:
    from himalaya_shaderc.builder.workers import MissCompiler

    cached, _ = cached_with(tmp_path, fake(in_process, False))
    misses = MissCompiler(cached, lambda i, r: r, lambda i: cached.prepare(tmp_path / "a.frag"), 4,
                          stop=lambda: False, total=1)
    assert misses.forkable is in_process


def test_glslang_names_the_symbol_tables_a_source_needs_and_builds_them_ahead() -> None:
    from himalaya_shaderc.compile.glslang_lib import GlslangLibEngine

    e = GlslangLibEngine()
    assert e.table_set(b"// a comment\n#version 450\nvoid main() {}\n") == "450"
    assert e.table_set(b"#version 450 core\n") == "450"        # core is the default profile
    assert e.table_set(b"  #  version 310 es\n") == "310 es"
    assert e.table_set(b"void main() {}\n") == "100"            # glslang's default version
    e.prewarm("460")                                            # an empty shader of that version
    e.prewarm("310 es")
    assert fake(True, True).table_set(b"#version 450\n") is None   # an engine without such tables


def test_tables_built_ahead_give_the_same_bytes(tmp_path: Path) -> None:
    src = tmp_path / "a.frag"
    src.write_text("#version 450\nlayout(location = 0) out vec4 o;\nvoid main() { o = vec4(1.0); }\n")
    c = ShaderCompiler(CompileOptions(include_roots=(tmp_path,), project_dir=tmp_path))
    before = c.compile_from_file(src)
    c.engine.prewarm("450")
    after = c.compile_from_file(src)
    assert before.ok and after.spirv == before.spirv
