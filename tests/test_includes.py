"""One include suite, run against both engines."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

from support import wheel_glslang_validator, write
from himalaya_shaderc import CompileOptions, ShaderCompiler

ENGINES = ["glslang", "glslangValidator"]
MAIN = "layout(local_size_x = 1) in;\nlayout(set = 0, binding = 0) buffer B { float v[]; } b;\n"


@pytest.fixture(params=ENGINES)
def compiler_for(request, monkeypatch):
    engine = request.param
    if engine == "glslangValidator":
        wheel = wheel_glslang_validator()
        if wheel:
            monkeypatch.setenv("HIMALAYA_SHADERC_GLSLANG_VALIDATOR", wheel)

    def make(root: Path, roots: list[Path] | None = None, **kw) -> ShaderCompiler:
        opts = CompileOptions(include_roots=tuple(roots or [root]), project_dir=root, **kw)
        return ShaderCompiler(opts, engine=engine, fallback=False)

    return make


def comp(body: str, includes: str) -> str:
    return f"#version 460\n{includes}{MAIN}void main() {{ b.v[0] = {body}; }}\n"


def test_quoted_relative_then_root(tmp_path, compiler_for):
    write(tmp_path, {
        "lib/a.glsl": "float fa() { return 1.0; }\n",
        "rt/x.comp": comp("fa()", '#include "lib/a.glsl"\n'),   # not rt/lib/a.glsl: falls back to the root
        "rt/local.glsl": "float fl() { return 2.0; }\n",
        "rt/y.comp": comp("fl()", '#include "local.glsl"\n'),
    })
    c = compiler_for(tmp_path)
    r = c.compile_from_file(tmp_path / "rt/x.comp")
    assert r.ok, [d.format() for d in r.diagnostics]
    assert r.includes == [tmp_path / "lib/a.glsl"]
    assert tmp_path / "rt/lib/a.glsl" in r.probes
    r = c.compile_from_file(tmp_path / "rt/y.comp")
    assert r.ok and r.includes == [tmp_path / "rt/local.glsl"]


def test_quoted_prefers_local_folder(tmp_path, compiler_for):
    write(tmp_path, {
        "h.glsl": "float f() { return 1.0; }\n",
        "sub/h.glsl": "float f() { return 2.0; }\n",
        "sub/s.comp": comp("f()", '#include "h.glsl"\n'),
    })
    r = compiler_for(tmp_path).compile_from_file(tmp_path / "sub/s.comp")
    assert r.ok and r.includes == [tmp_path / "sub/h.glsl"]


def test_angle_from_roots_only(tmp_path, compiler_for):
    write(tmp_path, {
        "inc/h.glsl": "float f() { return 1.0; }\n",
        "src/h.glsl": "float f() { return 2.0; }\n",
        "src/s.comp": comp("f()", "#include <h.glsl>\n"),
    })
    c = compiler_for(tmp_path, roots=[tmp_path / "inc"])
    c.includer.allowed.append(tmp_path / "src")
    r = c.compile_from_file(tmp_path / "src/s.comp")
    assert r.ok, [d.format() for d in r.diagnostics]
    assert r.includes == [tmp_path / "inc/h.glsl"]


def test_inactive_include_is_not_a_dependency(tmp_path, compiler_for):
    write(tmp_path, {
        "a.glsl": "float fa() { return 1.0; }\n",
        "b.glsl": "float fb() { return 1.0; }\n",
        "s.comp": comp("fa()", '#include "a.glsl"\n#if 0\n#include "b.glsl"\n#include "missing.glsl"\n#endif\n'),
    })
    r = compiler_for(tmp_path).compile_from_file(tmp_path / "s.comp")
    assert r.ok, [d.format() for d in r.diagnostics]
    assert r.includes == [tmp_path / "a.glsl"]


def test_define_selects_include(tmp_path, compiler_for):
    write(tmp_path, {
        "a.glsl": "float f() { return 1.0; }\n",
        "b.glsl": "float f() { return 2.0; }\n",
        "s.comp": comp("f()", '#ifdef USE_B\n#include "b.glsl"\n#else\n#include "a.glsl"\n#endif\n'),
    })
    r = compiler_for(tmp_path, defines=(("USE_B", None),)).compile_from_file(tmp_path / "s.comp")
    assert r.ok and r.includes == [tmp_path / "b.glsl"]


def test_guarded_cycle_is_fine(tmp_path, compiler_for):
    write(tmp_path, {
        "a.glsl": '#ifndef A_GLSL\n#define A_GLSL\n#include "b.glsl"\nfloat fa() { return fb(); }\n#endif\n',
        "b.glsl": '#ifndef B_GLSL\n#define B_GLSL\n#include "a.glsl"\nfloat fb() { return 1.0; }\n#endif\n',
        "s.comp": comp("fa()", '#include "a.glsl"\n'),
    })
    r = compiler_for(tmp_path).compile_from_file(tmp_path / "s.comp")
    assert r.ok, [d.format() for d in r.diagnostics]
    assert set(r.includes) == {tmp_path / "a.glsl", tmp_path / "b.glsl"}


def test_unguarded_self_include_twice_does_not_expand_exponentially(tmp_path, compiler_for):
    """Found by fuzzing: a header that includes itself twice without a guard
    used to expand 2^64 times before the depth limit; it is cut at once."""
    import time

    write(tmp_path, {
        "a.glsl": '#include "a.glsl"\n#include "./a.glsl"\n#include "sub/../a.glsl"\nfloat x;\n',
        "sub/keep.glsl": "\n",
        "s.comp": comp("1.0", '#include "a.glsl"\n'),
    })
    t = time.perf_counter()
    r = compiler_for(tmp_path).compile_from_file(tmp_path / "s.comp")
    assert time.perf_counter() - t < 10
    assert not r.ok and "include cycle without an include guard" in " ".join(d.message for d in r.diagnostics)


def test_unguarded_cycle_prints_chain(tmp_path, compiler_for):
    write(tmp_path, {
        "a.glsl": '#include "b.glsl"\n',
        "b.glsl": '#include "a.glsl"\n',
        "s.comp": comp("1.0", '#include "a.glsl"\n'),
    })
    r = compiler_for(tmp_path).compile_from_file(tmp_path / "s.comp")
    assert not r.ok
    msgs = " ".join(d.message for d in r.diagnostics)
    assert "include cycle without an include guard" in msgs
    assert "a.glsl -> " in msgs and "b.glsl" in msgs


def test_depth_over_64(tmp_path, compiler_for):
    files = {f"h{i}.glsl": f'#include "h{i + 1}.glsl"\n' for i in range(80)}
    files["h80.glsl"] = "float deep() { return 1.0; }\n"
    files["s.comp"] = comp("deep()", '#include "h0.glsl"\n')
    write(tmp_path, files)
    r = compiler_for(tmp_path).compile_from_file(tmp_path / "s.comp")
    assert not r.ok
    assert any("include depth over 64" in d.message for d in r.diagnostics), [d.message for d in r.diagnostics]


def test_depth_64_is_allowed(tmp_path, compiler_for):
    files = {f"h{i}.glsl": f'#include "h{i + 1}.glsl"\n' for i in range(63)}
    files["h63.glsl"] = "float deep() { return 1.0; }\n"
    files["s.comp"] = comp("deep()", '#include "h0.glsl"\n')
    write(tmp_path, files)
    r = compiler_for(tmp_path).compile_from_file(tmp_path / "s.comp")
    assert r.ok, [d.message for d in r.diagnostics]


def test_escaping_the_roots_is_refused(tmp_path, compiler_for):
    write(tmp_path, {"secret.glsl": "float f() { return 1.0; }\n",
                     "root/s.comp": comp("f()", '#include "../secret.glsl"\n')})
    r = compiler_for(tmp_path / "root").compile_from_file(tmp_path / "root/s.comp")
    assert not r.ok
    d = next(d for d in r.diagnostics if "outside" in d.message)
    assert d.line == 2 and Path(d.file) == tmp_path / "root/s.comp"


def test_symlink_escaping_the_roots_is_refused(tmp_path, compiler_for):
    write(tmp_path, {"secret.glsl": "float f() { return 1.0; }\n",
                     "root/s.comp": comp("f()", '#include "link.glsl"\n')})
    os.symlink(tmp_path / "secret.glsl", tmp_path / "root/link.glsl")
    r = compiler_for(tmp_path / "root").compile_from_file(tmp_path / "root/s.comp")
    assert not r.ok and any("outside" in d.message for d in r.diagnostics)


def test_absolute_include_refused(tmp_path, compiler_for):
    write(tmp_path, {"s.comp": comp("1.0", f'#include "{tmp_path}/x.glsl"\n')})
    r = compiler_for(tmp_path).compile_from_file(tmp_path / "s.comp")
    assert not r.ok and any("absolute include path" in d.message for d in r.diagnostics)


def test_missing_include_names_file_and_line(tmp_path, compiler_for):
    write(tmp_path, {"s.comp": comp("1.0", '#include "common/nothere.glsl"\n')})
    r = compiler_for(tmp_path).compile_from_file(tmp_path / "s.comp")
    assert not r.ok
    d = r.diagnostics[0]
    assert Path(d.file) == tmp_path / "s.comp" and d.line == 2
    assert 'cannot find include "common/nothere.glsl"' in d.message


def test_error_inside_header_reports_header_and_chain(tmp_path, compiler_for):
    write(tmp_path, {
        "lib/outer.glsl": '#include "inner.glsl"\n',
        "lib/inner.glsl": "float f() {\n  return undefined_name;\n}\n",
        "s.comp": comp("f()", '#include "lib/outer.glsl"\n'),
    })
    r = compiler_for(tmp_path).compile_from_file(tmp_path / "s.comp")
    assert not r.ok
    d = next(d for d in r.diagnostics if "undefined_name" in d.message)
    assert Path(d.file) == tmp_path / "lib/inner.glsl" and d.line == 2
    assert d.source_line.strip() == "return undefined_name;"
    assert d.chain == [f"{tmp_path / 'lib/outer.glsl'}:1", f"{tmp_path / 's.comp'}:2"]


def test_error_line_in_top_level_is_exact(tmp_path, compiler_for):
    write(tmp_path, {"a.glsl": "float f() { return 1.0; }\n",
                     "s.comp": "#version 460\n#include \"a.glsl\"\n" + MAIN + "void main() {\n  b.v[0] = nope;\n}\n"})
    r = compiler_for(tmp_path).compile_from_file(tmp_path / "s.comp")
    d = next(d for d in r.diagnostics if "nope" in d.message)
    assert d.line == 6 and Path(d.file) == tmp_path / "s.comp"


def test_non_utf8_header(tmp_path, compiler_for):
    write(tmp_path, {"bad.glsl": b"float f() { return 1.0; } // \xff\xfe\n",
                     "s.comp": comp("f()", '#include "bad.glsl"\n')})
    r = compiler_for(tmp_path).compile_from_file(tmp_path / "s.comp")
    assert not r.ok and any("not UTF-8" in d.message for d in r.diagnostics)
