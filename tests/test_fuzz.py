"""Fuzzing with hypothesis: the pipelines TOML loader, the include resolver
(through the real compiler) and the config loader never raise anything but
their typed error, and the resolver never leaves its roots.

CI runs 300 cases each; bench/reliability.py runs 10,000 each
(HIMALAYA_SHADERC_FUZZ_EXAMPLES) and reads the counts from
HIMALAYA_SHADERC_FUZZ_REPORT.
"""
from __future__ import annotations

import json
import math
import os
import shutil
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from support import SHADERS

EXAMPLES = int(os.environ.get("HIMALAYA_SHADERC_FUZZ_EXAMPLES", "300"))
REPORT = os.environ.get("HIMALAYA_SHADERC_FUZZ_REPORT")
COUNTS: dict[str, dict[str, int]] = {}
FUZZ = settings(max_examples=EXAMPLES, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture,
                                       HealthCheck.data_too_large, HealthCheck.filter_too_much])


def count(target: str, outcome: str) -> None:
    c = COUNTS.setdefault(target, {"cases": 0, "ok": 0, "clear_error": 0})
    c["cases"] += 1
    c[outcome] += 1
    if REPORT:
        Path(REPORT).write_text(json.dumps(COUNTS))


# ------------------------------------------------------------ TOML text

def toml_value(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{json.dumps(str(k))} = {toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(v)


KEYS = ["name", "vertex", "fragment", "shader", "raygen", "miss", "hit_groups", "layouts", "push_constants",
        "vertex_bindings", "vertex_attributes", "topology", "samples", "color_formats", "depth_format",
        "stencil_format", "blend", "dynamic_states", "cull_mode", "front_face", "polygon_mode", "depth_test",
        "depth_write", "depth_compare_op", "specialization", "max_recursion_depth", "callable", "binding", "type",
        "count", "stages", "flags", "offset", "size", "stride", "location", "format", "input_rate", "path",
        "defines", "closest_hit", "any_hit", "intersection", "enable", "write_mask", "push_descriptor", "bindings"]
WORDS = ["forward.vert", "forward.frag", "gtao.comp", "rt/raygen.rgen", "rt/miss.rmiss", "../x.frag", "/etc/passwd",
         "global", "bindless", "all", "vertex", "fragment", "compute", "raygen", "r32g32b32_sfloat",
         "b8g8r8a8_srgb", "d32_sfloat", "triangle_list", "uniform_buffer", "storage_image", "back", "none", "",
         "ünïcode", "a b", "viewport", "depth_bias", "rgba", "partially_bound"]
scalars = st.one_of(st.booleans(), st.integers(-2**40, 2**40), st.floats(allow_nan=True, allow_infinity=True),
                    st.sampled_from(WORDS), st.text(max_size=12))
values = st.recursive(scalars, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                       st.dictionaries(st.sampled_from(KEYS), inner, max_size=4)),
                      max_leaves=12)
tables = st.dictionaries(st.sampled_from(KEYS), values, max_size=8)


@st.composite
def pipeline_docs(draw: st.DrawFn) -> str:
    parts = []
    for _ in range(draw(st.integers(0, 3))):
        name = draw(st.sampled_from(["global", "bindless", "x", "ünï"]))
        parts.append(f"[layouts.{json.dumps(name)}]\n" + "".join(
            f"{k} = {toml_value(v)}\n" for k, v in draw(tables).items()))
    for _ in range(draw(st.integers(0, 4))):
        kind = draw(st.sampled_from(["graphics", "compute", "ray_tracing", "bogus"]))
        parts.append(f"[[{kind}]]\n" + "".join(f"{k} = {toml_value(v)}\n" for k, v in draw(tables).items()))
    text = "\n".join(parts)
    if draw(st.booleans()):   # and sometimes a mutation of the real file
        real = (SHADERS / "pipelines.toml").read_text()
        pos = draw(st.integers(0, len(real)))
        cut = draw(st.integers(0, 40))
        text = real[:pos] + draw(st.text(max_size=8)) + real[pos + cut:]
    return text


@pytest.fixture(scope="module")
def scene_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("fuzz-scene")
    shutil.copytree(SHADERS, d / "shaders")
    return d / "shaders"


@pytest.mark.slow
@FUZZ
@given(doc=pipeline_docs())
def test_pipelines_loader_never_crashes(scene_dir: Path, doc: str) -> None:
    from himalaya_shaderc.errors import ConfigError
    from himalaya_shaderc.pipelines.model import PipelineFile
    from himalaya_shaderc.pipelines.schema import load_pipeline_file

    path = scene_dir / "fuzz.toml"
    path.write_bytes(doc.encode("utf-8", "surrogatepass"))
    try:
        got = load_pipeline_file(path)
        assert isinstance(got, PipelineFile)
        for p in got.pipelines:
            for s in p.shaders():
                assert scene_dir.resolve() in s.path.parents      # never outside its folder
        count("pipelines TOML loader", "ok")
    except ConfigError as e:
        assert str(path) in str(e) and e.exit_code == 2
        count("pipelines TOML loader", "clear_error")


# ------------------------------------------------------------ include resolver

NAMES = ["a.glsl", "b.glsl", "sub/c.glsl", "sub/../a.glsl", "../outside.glsl", "/etc/hostname", "sub",
         "missing.glsl", "ü n i.glsl", "sub/deep/d.glsl", "a.glsl\\x", "", "loop/x.glsl", "sub//c.glsl",
         "./a.glsl", "self.frag"]


@st.composite
def include_trees(draw: st.DrawFn) -> dict[str, str]:
    files: dict[str, str] = {}
    for name in ("a.glsl", "b.glsl", "sub/c.glsl", "sub/deep/d.glsl", "ü n i.glsl"):
        if draw(st.booleans()):
            lines = []
            for _ in range(draw(st.integers(0, 3))):
                q = draw(st.sampled_from(['"', "<"]))
                lines.append(f'#include {q}{draw(st.sampled_from(NAMES))}{">" if q == "<" else chr(34)}')
            if draw(st.booleans()):
                guard = "G_" + name.replace("/", "_").replace(".", "_").replace(" ", "_").replace("ü", "u")
                lines = [f"#ifndef {guard}", f"#define {guard}", *lines, "#endif"]
            files[name] = "\n".join(lines) + "\n" + draw(st.sampled_from(["", "float x;\n", "oops\n", "\r\n"]))
    body = []
    for _ in range(draw(st.integers(0, 4))):
        q = draw(st.sampled_from(['"', "<"]))
        body.append(f'#include {q}{draw(st.sampled_from(NAMES))}{">" if q == "<" else chr(34)}')
    files["self.frag"] = "#version 450\n" + "\n".join(body) + "\nvoid main() {}\n"
    return files


@pytest.fixture(scope="module")
def compiler():  # type: ignore[no-untyped-def]
    from himalaya_shaderc.compile import ShaderCompiler

    return ShaderCompiler


@pytest.mark.slow
@FUZZ
@given(files=include_trees(), symlink=st.booleans())
def test_include_resolver_never_crashes_or_escapes(tmp_path_factory: pytest.TempPathFactory, compiler,  # type: ignore[no-untyped-def]
                                                   files: dict[str, str], symlink: bool) -> None:
    from himalaya_shaderc.compile.types import CompileOptions

    root = tmp_path_factory.mktemp("inc") / "src"
    for rel, text in files.items():
        p = root / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    (root.parent / "outside.glsl").write_text("float leaked;\n")
    if symlink:
        (root / "loop").mkdir(exist_ok=True)
        os.symlink("..", root / "loop" / "up")                     # a symlink loop
        os.symlink(root.parent / "outside.glsl", root / "leak.glsl")   # a way out
    c = compiler(CompileOptions(include_roots=(root,), project_dir=root.parent))
    res = c.compile_from_file(root / "self.frag")
    for inc in res.includes:
        assert root.resolve() in Path(inc).resolve().parents, inc   # never read outside the root
    assert all(d.message for d in res.diagnostics)
    count("include resolver", "ok" if res.ok else "clear_error")


# ------------------------------------------------------------ config loader

CONFIG_KEYS = ["src", "out", "cache_dir", "include", "define", "profile", "target_env", "engine", "jobs",
               "keep_going", "depfile", "optimize", "strip", "scene", "permutations", "max_size", "remote",
               "remote_read_only", "remote_timeout", "remote_namespace", "srcs", "jobz"]


@pytest.mark.slow
@FUZZ
@given(table=st.dictionaries(st.sampled_from(CONFIG_KEYS), values, max_size=6), raw=st.booleans(),
       junk=st.text(max_size=30))
def test_config_loader_never_crashes(tmp_path_factory: pytest.TempPathFactory, table: dict, raw: bool,
                                     junk: str) -> None:
    from himalaya_shaderc.config import find_config, merged
    from himalaya_shaderc.errors import HimalayaError

    d = tmp_path_factory.mktemp("cfg")
    text = "".join(f"{k} = {toml_value(v)}\n" for k, v in table.items())
    if raw:
        text += junk
    (d / "himalaya-shaderc.toml").write_bytes(text.encode("utf-8", "surrogatepass"))
    try:
        find_config(d)
        merged({}, d)
        count("config loader", "ok")
    except HimalayaError as e:
        assert e.exit_code == 2 and str(e)
        count("config loader", "clear_error")
