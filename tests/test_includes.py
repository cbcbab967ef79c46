"""One include suite, run against both engines: the cases under
tests/data/includes/ (a shader tree in tree/ and what compiling it must
give in case.toml), then the trees that are generated or need a path or
a symlink made at run time."""
from __future__ import annotations

import os
import re
import shutil
import time
import tomllib
from pathlib import Path
from typing import Any

import pytest

from support import DATA, wheel_glslang_validator, write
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


CASES = sorted(p.name for p in (DATA / "includes").iterdir())
# what case.toml may say, so that a misspelt expectation fails instead of checking nothing
CASE_KEYS = {"project", "roots", "allowed", "defines", "compile"}
STEP_KEYS = {"source", "ok", "includes", "include_set", "probed", "seconds_under", "messages_contain", "messages_match",
             "diagnostic"}
DIAGNOSTIC_KEYS = {"first", "contains", "file", "line", "source_line", "chain"}


def check_diagnostic(root: Path, r: Any, want: dict[str, Any]) -> None:
    """The diagnostic ``want`` selects (the first one, or the one whose
    message contains ``contains``) has the file, line, source line and
    include chain it names (paths relative to ``root``)."""
    if want.get("first"):
        d = r.diagnostics[0]
        assert want["contains"] in d.message, d.message
    else:
        d = next((d for d in r.diagnostics if want["contains"] in d.message), None)
        assert d is not None, [x.message for x in r.diagnostics]
    if "file" in want:
        assert Path(d.file) == root / want["file"], d.file
    if "line" in want:
        assert d.line == want["line"], d.line
    if "source_line" in want:
        assert d.source_line.strip() == want["source_line"]
    if "chain" in want:
        assert d.chain == [str(root / link) for link in want["chain"]], d.chain


@pytest.mark.parametrize("case", CASES)
def test_include_case(tmp_path: Path, compiler_for: Any, case: str) -> None:
    spec = tomllib.loads((DATA / "includes" / case / "case.toml").read_text())
    assert set(spec) <= CASE_KEYS and all(set(step) <= STEP_KEYS for step in spec["compile"]), spec
    assert all(set(d) <= DIAGNOSTIC_KEYS for step in spec["compile"] for d in step.get("diagnostic", ())), spec
    root = tmp_path / "t"
    shutil.copytree(DATA / "includes" / case / "tree", root)
    project = root / spec.get("project", ".")
    c = compiler_for(project, roots=[root / r for r in spec["roots"]] if "roots" in spec else None,
                     defines=tuple((d, None) for d in spec.get("defines", ())))
    c.includer.allowed.extend(root / a for a in spec.get("allowed", ()))
    for step in spec["compile"]:
        t = time.perf_counter()
        r = c.compile_from_file(root / step["source"])
        if "seconds_under" in step:
            assert time.perf_counter() - t < step["seconds_under"]
        messages = [d.message for d in r.diagnostics]
        assert r.ok == step["ok"], [d.format() for d in r.diagnostics]
        if "includes" in step:
            assert r.includes == [root / i for i in step["includes"]], r.includes
        if "include_set" in step:
            assert set(r.includes) == {root / i for i in step["include_set"]}, r.includes
        for probe in step.get("probed", ()):
            assert root / probe in r.probes, r.probes
        for text in step.get("messages_contain", ()):
            assert text in " ".join(messages), messages
        for pattern in step.get("messages_match", ()):
            assert re.search(pattern, " ".join(messages)), (pattern, messages)
        for want in step.get("diagnostic", ()):
            check_diagnostic(root, r, want)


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
