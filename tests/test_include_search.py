"""glslc's include search on trees shaped like Vulkan-Samples: a shader
folder plus a shared ``-I`` folder, headers next to the shaders too."""
from __future__ import annotations

import json

from support import cli, write

FRAG = "#version 450\n{inc}layout(location = 0) out vec4 o;\nvoid main() {{ o = vec4({expr}); }}\n"


def test_search_goes_past_a_missing_candidate(tmp_path):
    write(tmp_path, {"a/s.frag": FRAG.format(inc='#include "h.glsl"\n', expr="f()"),
                     "inc/h.glsl": "float f() { return 1.0; }\n"})
    p = cli("build", "--json", "a", "-I", "inc", real=True, cwd=tmp_path, check_rc=0)
    shader = json.loads(p.stdout)["shaders"][0]
    assert shader["status"] == "compiled", shader
    index = json.loads((tmp_path / "build/shaders/manifest.json").read_text())
    assert list(index["outputs"]) == ["s.frag.spv"]


def test_header_next_to_the_shader_with_an_include_folder(tmp_path):
    """Vulkan-Samples' flags: ``-I shaders/includes/glsl``, and some shaders
    include a header of their own folder."""
    write(tmp_path, {"shaders/pbr/s.frag": FRAG.format(inc='#include "local.glsl"\n#include <lighting.glsl>\n',
                                                       expr="f() + g()"),
                     "shaders/pbr/local.glsl": "float f() { return 1.0; }\n",
                     "shaders/includes/glsl/lighting.glsl": "float g() { return 2.0; }\n"})
    p = cli("build", "--json", "shaders", "-I", "shaders/includes/glsl", cwd=tmp_path, check_rc=0)
    assert [s["status"] for s in json.loads(p.stdout)["shaders"]] == ["compiled"]


def test_quoted_order_is_includer_then_source_root_then_each_I(tmp_path):
    write(tmp_path, {"src/sub/s.frag": FRAG.format(inc='#include "h.glsl"\n', expr="f()"),
                     "src/h.glsl": "float f() { return 1.0; }\n",
                     "i1/h.glsl": "syntax error here\n",
                     "i2/h.glsl": "syntax error here\n"})
    p = cli("build", "--json", "src", "-I", "i1", "-I", "i2", cwd=tmp_path, check_rc=0)
    assert json.loads(p.stdout)["shaders"][0]["status"] == "compiled"
    (tmp_path / "src/h.glsl").unlink()
    (tmp_path / "i1/h.glsl").write_text("float f() { return 3.0; }\n")
    p = cli("build", "--json", "src", "-I", "i1", "-I", "i2", cwd=tmp_path, check_rc=0)
    assert json.loads(p.stdout)["shaders"][0]["status"] == "compiled"


def test_missing_include_names_each_folder_once_and_no_resolution(tmp_path):
    write(tmp_path, {"a/s.frag": FRAG.format(inc='#include "nothere.glsl"\n', expr="1.0")})
    (tmp_path / "inc").mkdir()
    p = cli("build", "a", "-I", "inc", "-I", "a", cwd=tmp_path, check_rc=1)
    line = next(x for x in p.stderr.splitlines() if "error:" in x)
    assert "resolves to" not in line, line
    looked = line.split("looked in ", 1)[1].split(")", 1)[0].split(", ")
    assert looked == ["a", "inc"], line


def test_header_outside_src_names_the_I_that_makes_it_work(tmp_path):
    """A header shared with C++ (``../config.h``) beside the shader folder."""
    write(tmp_path, {"engine/config.h": "#define SCALE 2.0\n",
                     "engine/shaders/s.frag": FRAG.format(inc='#include "../config.h"\n', expr="SCALE")})
    p = cli("build", "engine/shaders", cwd=tmp_path, check_rc=1)
    assert "add its folder with -I engine\n" in p.stderr, p.stderr
    cli("build", "engine/shaders", "-I", "engine", cwd=tmp_path, check_rc=0)
