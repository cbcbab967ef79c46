"""End-to-end tests of the real CLI on the bundled tree."""
from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest

from support import N_BUNDLED, cli, cli_json, write

INCLUDE = re.compile(r'^\s*#\s*include\s*([<"])([^>"]+)[>"]', re.M)


def reference_dependents(root: Path, header: Path) -> set[str]:
    """Shaders that include ``header`` directly or not, by our own reading
    of the include rules (independent of the library)."""
    def deps(path: Path, seen: set[Path]) -> set[Path]:
        out: set[Path] = set()
        for kind, name in INCLUDE.findall(path.read_text()):
            cands = ([path.parent / name] if kind == '"' else []) + [root / name]
            target = next((c.resolve() for c in cands if c.is_file()), None)
            if target and target not in seen:
                seen.add(target)
                out |= {target} | deps(target, seen)
        return out
    result = set()
    for f in root.rglob("*"):
        if f.is_file() and f.suffix != ".glsl" and header.resolve() in deps(f, set()):
            result.add(f.relative_to(root.parent).as_posix())
    return result


def outputs(project: Path) -> dict[str, bytes]:
    return {p.relative_to(project).as_posix(): p.read_bytes() for p in (project / "build").rglob("*.spv")}


def mtimes(project: Path) -> dict[str, int]:
    return {p.relative_to(project).as_posix(): p.stat().st_mtime_ns for p in (project / "build").rglob("*")}


def test_first_build_then_all_cached_and_untouched(project):
    first = cli_json(real=True, cwd=project, check_rc=0)
    assert first["summary"]["compiled"] == N_BUNDLED and first["summary"]["failed"] == 0
    assert all(s["status"] == "compiled" for s in first["shaders"])
    s = next(s for s in first["shaders"] if s["source"] == "shaders/rt/miss.rmiss")
    assert s["output"] == "build/shaders/rt/miss.rmiss.spv" and s["stage"] == "rmiss"
    before = mtimes(project)
    second = cli_json(cwd=project, check_rc=0)
    assert second["summary"] == {**second["summary"], "compiled": 0, "cached": N_BUNDLED, "failed": 0}
    assert mtimes(project) == before
    manifest = json.loads((project / "build/shaders/manifest.json").read_text())
    assert manifest["outputs"]["rt/miss.rmiss.spv"]["source"] == "shaders/rt/miss.rmiss"


def test_header_edit_rebuilds_exactly_dependents(project):
    cli_json(cwd=project, check_rc=0)
    header = project / "shaders/common/noise.glsl"
    header.write_text(header.read_text().replace("52.9829189", "52.9829190"))
    report = cli_json(cwd=project, check_rc=0)
    rebuilt = {s["source"] for s in report["shaders"] if s["status"] == "compiled"}
    expected = reference_dependents(project / "shaders", header)
    assert expected and rebuilt == expected
    header = project / "shaders/common/constants.glsl"
    header.write_text(header.read_text().replace("0.5;", "0.25;"))
    report = cli_json(cwd=project, check_rc=0)
    rebuilt = {s["source"] for s in report["shaders"] if s["status"] == "compiled"}
    assert rebuilt == reference_dependents(project / "shaders", header)


@pytest.mark.slow
def test_restored_header_with_old_mtime_is_not_stale(project, tmp_path):
    cli_json(cwd=project, check_rc=0)
    header = project / "shaders/common/constants.glsl"
    saved = tmp_path / "constants.glsl.orig"
    shutil.copy2(header, saved)
    header.write_text(header.read_text().replace("const float ALPHA_CUTOFF = 0.5;", "const float ALPHA_CUTOFF = 0.7;"))
    cli_json(cwd=project, check_rc=0)
    subprocess.run(["cp", "-p", str(saved), str(header)], check=True)
    cli_json(cwd=project, check_rc=0)
    got = outputs(project)
    clean = tmp_path / "clean"
    shutil.copytree(project / "shaders", clean / "shaders")
    cli_json(cwd=clean, check_rc=0)
    assert got == outputs(clean)


def test_new_shadowing_header_invalidates(project):
    """rt/closesthit.rchit and rt/common.glsl include "common/bindings.glsl",
    found at the root; a new rt/common/bindings.glsl now wins the lookup for
    every rt shader that goes through them, and must be used."""
    cli_json(cwd=project, check_rc=0)
    shadow = project / "shaders/rt/common/bindings.glsl"
    shadow.parent.mkdir()
    shadow.write_text("#error shadowing header was used\n")
    report = cli_json(cwd=project, check_rc=1)
    failed = [s for s in report["shaders"] if s["status"] == "failed"]
    assert sorted(s["source"] for s in failed) == ["shaders/rt/anyhit.rahit", "shaders/rt/closesthit.rchit",
                                                   "shaders/rt/miss.rmiss", "shaders/rt/raygen.rgen"]
    assert all(s["status"] != "failed" for s in report["shaders"] if s["source"] == "shaders/rt/shadow.rmiss")
    assert "shadowing header was used" in json.dumps(failed[0]["diagnostics"])


def test_deleted_shader_output_removed(project):
    cli_json(cwd=project, check_rc=0)
    (project / "shaders/skybox.frag").unlink()
    report = cli_json(cwd=project, check_rc=0)
    assert not (project / "build/shaders/skybox.frag.spv").exists()
    assert report["summary"]["removed"] == ["skybox.frag.spv"]
    assert "skybox.frag.spv" not in json.loads((project / "build/shaders/manifest.json").read_text())["outputs"]


def test_check_mode(project):
    p = cli("build", "--check", real=True, cwd=project)
    assert p.returncode == 1 and not (project / "build").exists()
    cli_json(cwd=project, check_rc=0)
    cli("build", "--check", cwd=project, check_rc=0)
    f = project / "shaders/fullscreen.vert"
    f.write_text(f.read_text().replace("0.0, 1.0);", "0.5, 1.0);"))
    before = outputs(project)
    p = cli("build", "--check", cwd=project, check_rc=1)
    assert "would change: build/shaders/fullscreen.vert.spv" in p.stderr
    assert outputs(project) == before


def test_depfile_escaping(project):
    write(project, {"shaders/odd dir/a$b#c:d.glsl": "float odd() { return 1.0; }\n",
                    "shaders/odd.comp": '#version 460\n#include "odd dir/a$b#c:d.glsl"\nlayout(local_size_x=1) in;\n'
                                        "layout(set=0,binding=0) buffer B { float v[]; } b;\nvoid main(){ b.v[0] = odd(); }\n"})
    cli_json("--depfile", cwd=project, check_rc=0)
    text = (project / "build/shaders/odd.comp.spv.d").read_text()
    assert text.startswith("build/shaders/odd.comp.spv: shaders/odd.comp")
    assert r"shaders/odd\ dir/a$$b\#c\:d.glsl" in text
    # make agrees: the depfile parses and names the real files (make checks that they exist)
    mk = project / "Makefile"
    mk.write_text("include build/shaders/odd.comp.spv.d\nbuild/shaders/odd.comp.spv:\n\t@echo '$^'\n")
    p = subprocess.run(["make", "-s", "-B", "-f", str(mk), "build/shaders/odd.comp.spv"], cwd=project,
                       capture_output=True, text=True)
    assert (p.returncode, p.stdout) == (0, "shaders/odd.comp shaders/odd dir/a$b#c:d.glsl\n"), p.stderr


def test_json_output_is_only_json(project):
    p = cli("build", "--json", cwd=project, check_rc=0)
    doc = json.loads(p.stdout)
    assert set(doc) == {"shaders", "summary"}
    assert {"compiled", "cached", "failed", "seconds"} <= set(doc["summary"])
    for s in doc["shaders"]:
        assert set(s) == {"source", "stage", "status", "output", "seconds", "bytes", "key", "diagnostics"}


def test_profiles_and_defines(project):
    rel = cli_json(cwd=project, check_rc=0)
    dbg = cli_json("--profile", "debug", "-o", "build/debug", cwd=project, check_rc=0)
    assert dbg["summary"]["compiled"] == N_BUNDLED  # distinct cache entries
    a = (project / "build/shaders/forward.frag.spv").read_bytes()
    b = (project / "build/debug/forward.frag.spv").read_bytes()
    assert a != b and b"brdf_cook_torrance" in b and b"brdf_cook_torrance" not in a
    d = cli_json("-D", "ALPHA_MASK=1", "-o", "build/masked", "shaders/depth_prepass.frag", cwd=project, check_rc=0)
    assert d["summary"]["compiled"] == 1
    del rel


def test_config_file_and_cli_precedence(project):
    (project / "himalaya-shaderc.toml").write_text('out = "build/from-config"\nprofile = "debug"\n')
    cli_json(cwd=project, check_rc=0)
    assert (project / "build/from-config/forward.frag.spv").exists()
    cli_json("-o", "build/from-cli", cwd=project, check_rc=0)
    assert (project / "build/from-cli/forward.frag.spv").exists()


def test_pyproject_table(project):
    (project / "pyproject.toml").write_text('[project]\nname = "x"\n[tool.himalaya-shaderc]\nout = "build/pp"\n')
    cli_json(cwd=project, check_rc=0)
    assert (project / "build/pp/forward.frag.spv").exists()


# ---- bad input: clear error, documented exit code, no traceback, nothing lost ----

def _break_after_good_build(project: Path, rel: str, content: bytes | str) -> tuple[dict, subprocess.CompletedProcess]:
    cli_json(cwd=project, check_rc=0)
    good = outputs(project)
    cache_before = sorted(p.name for p in (project / "cache").rglob("*.meta"))
    write(project, {rel: content})
    p = cli("build", cwd=project)
    assert "Traceback" not in p.stderr
    # every earlier output kept, nothing removed from the cache
    now = outputs(project)
    assert all(k in now for k in good)
    assert set(cache_before) <= {p.name for p in (project / "cache").rglob("*.meta")}
    return good, p


@pytest.mark.parametrize("rel,content,expect,line", [
    ("shaders/forward.frag", "#version 460\n#include \"common/missing.glsl\"\nvoid main() {}\n",
     'cannot find include "common/missing.glsl"', 2),
    ("shaders/common/brdf.glsl", '#include "cycle_b.glsl"\n', "include cycle without an include guard", 1),
    ("shaders/skybox.frag", "#version 460\n#include \"../outside.glsl\"\nvoid main() {}\n",
     "outside the include roots", 2),
    ("shaders/skybox.frag", b"#version 460\n// caf\xe9\nvoid main() {}\n", "not UTF-8", 2),
    ("shaders/skybox.frag", "", "empty file", 1),
    ("shaders/skybox.frag", "#version 460\nvoid main() { int x = ; }\n", "syntax error", 2),
])
def test_bad_shader_input(project, rel, content, expect, line):
    if "cycle" in expect:
        write(project, {"shaders/common/cycle_b.glsl": '#include "brdf.glsl"\n'})
    if "outside" in expect:
        (project / "outside.glsl").write_text("float x() { return 1.0; }\n")
    good, p = _break_after_good_build(project, rel, content)
    assert p.returncode == 1, p.stderr
    assert expect in p.stderr, p.stderr
    assert re.search(rf"shaders/[\w/]+\.\w+:{line}: error", p.stderr), p.stderr
    assert (project / "build/shaders" / (rel.split("shaders/", 1)[1] + ".spv")).exists() or rel.endswith(".glsl")


def test_broken_shader_keeps_last_good_output(project):
    cli_json(cwd=project, check_rc=0)
    out = project / "build/shaders/skybox.frag.spv"
    good = out.read_bytes()
    (project / "shaders/skybox.frag").write_text("#version 460\nvoid main() { nope; }\n")
    cli("build", cwd=project, check_rc=1)
    assert out.read_bytes() == good
    manifest = json.loads((project / "build/shaders/manifest.json").read_text())
    assert "skybox.frag.spv" in manifest["outputs"]


def test_unknown_extension_explicit_file(project):
    write(project, {"shaders/notes.txt": "hello"})
    p = cli("build", "shaders/notes.txt", cwd=project, check_rc=2)
    assert "unknown shader extension" in p.stderr and "shaders/notes.txt" in p.stderr


def test_unwritable_output_folder(project):
    cli_json(cwd=project, check_rc=0)
    (project / "blocker").write_text("a file, not a folder")
    p = cli("build", "-o", "blocker/out", cwd=project, check_rc=2)
    assert "cannot create output folder" in p.stderr
    assert outputs(project)


def test_unknown_config_key(project):
    (project / "himalaya-shaderc.toml").write_text('profile = "release"\noutt = "x"\n')
    p = cli("build", real=True, cwd=project, check_rc=2)
    assert "himalaya-shaderc.toml:2" in p.stderr and "did you mean 'out'" in p.stderr


def test_config_include_and_remote_errors_name_the_config_line(project, tmp_path):
    """A value from the config file is named by its file and line; the same
    value from the command line keeps the option's text."""
    (project / "himalaya-shaderc.toml").write_text('profile = "release"\ninclude = ["nonexistent"]\n')
    for cmd in ("build", "reflect"):
        p = cli(cmd, cwd=project, check_rc=2)
        assert "error: himalaya-shaderc.toml:2: 'include': nonexistent: not a folder\n" in p.stderr, p.stderr
    p = cli("build", "-I", "nonexistent", cwd=project, check_rc=2)
    assert "error: -I nonexistent: not a folder\n" in p.stderr, p.stderr
    (project / "himalaya-shaderc.toml").write_text('profile = "release"\n\nremote = "http://u:pw@x"\n')
    p = cli("build", cwd=project, check_rc=2)
    assert "error: himalaya-shaderc.toml:3: 'remote': http://***@x: unknown scheme 'http'\n" in p.stderr, p.stderr
    assert "pw" not in p.stderr
    (project / "himalaya-shaderc.toml").write_text('profile = "release"\n')
    p = cli("build", "--remote", "http://x", cwd=project, check_rc=2)
    assert "error: remote http://x: unknown scheme 'http'\n" in p.stderr, p.stderr


def test_config_syntax_error(project):
    (project / "himalaya-shaderc.toml").write_text('profile = "release\n')
    p = cli("build", cwd=project, check_rc=2)
    assert "himalaya-shaderc.toml:1" in p.stderr and "TOML syntax error" in p.stderr


def test_config_wrong_type(project):
    (project / "himalaya-shaderc.toml").write_text("jobs = \"two\"\n")
    p = cli("build", cwd=project, check_rc=2)
    assert "'jobs' must be int" in p.stderr


def test_bad_define(project):
    p = cli("build", "-D", "1BAD=2", cwd=project, check_rc=2)
    assert "bad define" in p.stderr


def test_missing_source_folder(project):
    p = cli("build", "nope/", cwd=project, check_rc=2)
    assert "no such file or folder" in p.stderr


def test_fail_fast(project):
    (project / "shaders/aaa.frag").write_text("#version 460\nvoid main() { nope; }\n")
    p = cli("build", "--fail-fast", "-j", "1", "--json", cwd=project, check_rc=1)
    doc = json.loads(p.stdout)
    assert [s["source"] for s in doc["shaders"] if s["status"] == "failed"] == ["shaders/aaa.frag"]
    assert doc["summary"]["skipped"] == N_BUNDLED == sum(s["status"] == "skipped" for s in doc["shaders"])


@pytest.mark.slow
def test_missing_engine_falls_back_with_warning(project, monkeypatch):
    """Where the in-process engine cannot load, one warning says why and glslangValidator builds."""
    from himalaya_shaderc import CompileOptions, ShaderCompiler
    from himalaya_shaderc.compile import glslang_lib
    from himalaya_shaderc.errors import EnvironmentError_

    def broken():
        raise EnvironmentError_("libglslang.so.13 not found (simulated)")

    # whether the engine can load is decided from files (the library itself loads on first compile)
    monkeypatch.setattr(glslang_lib, "_identity", broken)
    c = ShaderCompiler(CompileOptions(include_roots=(project / "shaders",), project_dir=project))
    assert c.engine.name == "glslangValidator"
    assert len(c.warnings) == 1 and "simulated" in c.warnings[0] and "using glslangValidator" in c.warnings[0]
    assert c.compile_from_file(project / "shaders/forward.frag").ok
    with pytest.raises(EnvironmentError_):
        ShaderCompiler(CompileOptions(include_roots=(project / "shaders",)), fallback=False)


def test_help_lists_exit_codes(project):
    p = cli("build", "--help", real=True, cwd=project, check_rc=0)
    assert "Exit codes" in p.stdout and "2  usage" in p.stdout


def test_python_api(project):
    from himalaya_shaderc import CachedShaderCompiler, CompileOptions, ShaderCompiler

    opts = CompileOptions(include_roots=(project / "shaders",), project_dir=project)
    c = ShaderCompiler(opts)
    r = c.compile_from_file(project / "shaders/forward.frag", "frag")
    assert r.ok and r.words[0] == 0x07230203
    bad = project / "shaders/bad.frag"
    bad.write_text("#version 460\nvoid main() { nope; }\n")
    r = c.compile_from_file(bad)
    assert r.spirv == b"" and r.words == [] and r.diagnostics[0].line == 2
    cc = CachedShaderCompiler(c, project / "cache")
    assert cc.compile_from_file(project / "shaders/forward.frag").cached is False
    assert cc.compile_from_file(project / "shaders/forward.frag").cached is True
