"""docs/glslc.md, statement by statement, against glslc and the tool."""
from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

from support import REPO, cli, write

GLSLC = shutil.which("glslc")
pytestmark = pytest.mark.skipif(GLSLC is None, reason="glslc is not installed")

FRAG = "#version 450\n{inc}layout(location = 0) out vec4 o;\nvoid main() {{ o = vec4({expr}); }}\n"
PASS = ("#version 450\nlayout(local_size_x = 1) in;\nlayout(std430, binding = 0) buffer B { float v[]; };\n"
        "void main() { v[0] = 1.0; }\n")


def glslc(cwd: Path, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(GLSLC), *args], cwd=cwd, capture_output=True, text=True)


def same_but_generator(a: bytes, b: bytes) -> bool:
    return a[:8] == b[:8] and a[12:] == b[12:] and a[8:12] != b[8:12]


def tree(root: Path) -> Path:
    return write(root, {"shaders/common/h.glsl": "float f() { return 2.0; }\n",
                        "shaders/fx/blur.frag": FRAG.format(inc='#include "../common/h.glsl"\n', expr="f()"),
                        "shaders/fx/pass.glsl": PASS})


def test_the_doc_exists_and_names_its_test():
    assert "tests/test_glslc_doc.py" in (REPO / "docs/glslc.md").read_text()


def test_the_module_is_glslc_O_but_for_the_generator_word(tmp_path):
    write(tmp_path, {"d/a.frag": FRAG.format(inc="", expr="A")})
    assert glslc(tmp_path, "-O", "-DA=1", "d/a.frag").returncode == 0     # no -o: a.spv
    cli("build", "d/a.frag", "-D", "A=1", "--target-env", "vulkan1.0", "-o", "out", cwd=tmp_path, check_rc=0)
    assert same_but_generator((tmp_path / "a.spv").read_bytes(), (tmp_path / "out/a.frag.spv").read_bytes())
    cli("build", "d/a.frag", "-D", "A=1", "-o", "v13", cwd=tmp_path, check_rc=0)     # the tool's default: vulkan1.3
    assert (tmp_path / "v13/a.frag.spv").read_bytes()[4:8] == b"\x00\x06\x01\x00"     # SPIR-V 1.6
    assert (tmp_path / "a.spv").read_bytes()[4:8] == b"\x00\x00\x01\x00"              # glslc's vulkan1.0: 1.0
    # glslc's default is -O0
    assert glslc(tmp_path, "-DA=1", "d/a.frag", "-o", "plain.spv").returncode == 0
    assert glslc(tmp_path, "-O0", "-DA=1", "d/a.frag", "-o", "o0.spv").returncode == 0
    plain, o0, o = ((tmp_path / n).read_bytes() for n in ("plain.spv", "o0.spv", "a.spv"))
    assert plain == o0 != o


def test_compute_at_vulkan13_differs_in_the_workgroup_size(tmp_path):
    tree(tmp_path)
    assert glslc(tmp_path, "-O", "-fshader-stage=comp", "--target-env=vulkan1.3", "shaders/fx/pass.glsl",
                 "-o", "g.spv").returncode == 0
    cli("build", "shaders/fx/pass.glsl", "--stage", "comp", "-o", "out", cwd=tmp_path, check_rc=0)
    dis = [subprocess.run(["spirv-dis", str(p)], capture_output=True, text=True, check=True).stdout
           for p in (tmp_path / "g.spv", tmp_path / "out/pass.glsl.spv")]
    assert "LocalSizeId" in dis[0] and "LocalSizeId" not in dis[1] and "LocalSize 1 1 1" in dis[1]


def test_fshader_stage_is_stage(tmp_path):
    tree(tmp_path)
    assert glslc(tmp_path, "-O", "-fshader-stage=comp", "shaders/fx/pass.glsl", "-o", "pass.spv").returncode == 0
    p = cli("build", "shaders/fx/pass.glsl", "-fshader-stage=comp", "-o", "out", cwd=tmp_path, check_rc=2)
    assert "No such option" in p.stderr
    p = cli("build", "shaders/fx/pass.glsl", "-o", "out", cwd=tmp_path, check_rc=2)
    assert "--stage" in p.stderr
    cli("build", "shaders/fx/pass.glsl", "--stage", "comp", "--target-env", "vulkan1.0", "-o", "out",
        cwd=tmp_path, check_rc=0)
    assert same_but_generator((tmp_path / "pass.spv").read_bytes(), (tmp_path / "out/pass.glsl.spv").read_bytes())


def test_a_rule_gives_a_tree_s_glsl_files_a_stage(tmp_path):
    tree(tmp_path)
    write(tmp_path, {"himalaya-shaderc.toml": 'files = { "shaders/fx/*.glsl" = { stage = "comp" } }\n'})
    cli("build", "shaders", "-o", "out", cwd=tmp_path, check_rc=0)
    assert (tmp_path / "out/fx/pass.glsl.spv").is_file()


def test_dotdot_includes_need_I(tmp_path):
    tree(tmp_path)
    assert glslc(tmp_path, "-O", "--target-env=vulkan1.3", "shaders/fx/blur.frag", "-o", "blur.spv").returncode == 0
    p = cli("build", "shaders/fx/blur.frag", "-o", "out", cwd=tmp_path, check_rc=1)
    assert ('include "../common/h.glsl" resolves to shaders/common/h.glsl, outside the include roots (shaders/fx)'
            in p.stderr and "-I" in p.stderr), p.stderr
    cli("build", "shaders/fx/blur.frag", "-I", "shaders", "-o", "out", cwd=tmp_path, check_rc=0)
    assert same_but_generator((tmp_path / "blur.spv").read_bytes(), (tmp_path / "out/blur.frag.spv").read_bytes())
    assert not (tmp_path / "out/fx").exists()       # rooted at its own folder
    cli("build", "shaders/fx/blur.frag", "-I", "shaders/common", "-o", "out2", cwd=tmp_path, check_rc=0)
    cli("build", "shaders", "-o", "whole", cwd=tmp_path, check_rc=0)       # the tree: no -I
    assert (tmp_path / "whole/fx/blur.frag.spv").read_bytes() == (tmp_path / "out/blur.frag.spv").read_bytes()


def test_angle_includes_need_I_with_glslc_not_in_a_tree(tmp_path):
    tree(tmp_path)
    write(tmp_path, {"shaders/fx/angle.frag": FRAG.format(inc="#include <common/h.glsl>\n", expr="f()")})
    assert glslc(tmp_path, "shaders/fx/angle.frag", "-o", "x.spv").returncode != 0
    assert glslc(tmp_path, "-Ishaders", "shaders/fx/angle.frag", "-o", "x.spv").returncode == 0
    cli("build", "shaders", "-o", "out", cwd=tmp_path, check_rc=0)


def test_a_single_file_searches_its_folder_then_I_as_glslc_the_tree_its_root_first(tmp_path):
    write(tmp_path, {"shaders/h.glsl": "float f() { return 1.0; }\n", "lib/h.glsl": "float f() { return 3.0; }\n",
                     "shaders/fx/s.frag": FRAG.format(inc='#include "h.glsl"\n', expr="f()")})
    assert glslc(tmp_path, "-O", "--target-env=vulkan1.3", "-Ilib", "shaders/fx/s.frag", "-o", "g.spv").returncode == 0
    cli("build", "shaders/fx/s.frag", "-I", "lib", "-o", "one", cwd=tmp_path, check_rc=0)
    cli("build", "shaders", "-I", "lib", "-o", "tree", cwd=tmp_path, check_rc=0)
    one, whole = (tmp_path / "one/s.frag.spv").read_bytes(), (tmp_path / "tree/fx/s.frag.spv").read_bytes()
    assert same_but_generator((tmp_path / "g.spv").read_bytes(), one)       # lib/h.glsl, as glslc
    assert one != whole                                                     # the tree's shaders/h.glsl


def test_a_file_of_a_configured_tree_is_built_as_its_part(tmp_path):
    write(tmp_path, {"himalaya-shaderc.toml": 'src = ["shaders"]\n',
                     "shaders/common/h.glsl": "float f() { return 2.0; }\n",
                     "shaders/fx/blur.frag": FRAG.format(inc='#include "common/h.glsl"\n', expr="f()")})
    cli("build", "shaders/fx/blur.frag", cwd=tmp_path, check_rc=0)
    assert [p.relative_to(tmp_path).as_posix() for p in (tmp_path / "build").rglob("*.spv")] == [
        "build/shaders/fx/blur.frag.spv"]


@pytest.mark.parametrize("spelling", [["-D", "X"], ["-DX"]])
def test_a_define_without_value_is_empty_as_in_glslc(tmp_path, spelling):
    write(tmp_path, {"d/e.frag": FRAG.format(inc="", expr="1.0 X")})
    assert glslc(tmp_path, "-DX", "d/e.frag", "-o", "e.spv").returncode == 0
    cli("build", "d/e.frag", *spelling, "-o", "out", cwd=tmp_path, check_rc=0)


def test_the_last_define_wins_as_in_glslc(tmp_path):
    write(tmp_path, {"d/a.frag": FRAG.format(inc="", expr="A")})
    assert glslc(tmp_path, "-O", "-DA=0", "-DA=1", "d/a.frag", "-o", "g.spv").returncode == 0
    cli("build", "d/a.frag", "-DA=0", "-DA=1", "--target-env", "vulkan1.0", "-o", "out", cwd=tmp_path, check_rc=0)
    assert same_but_generator((tmp_path / "g.spv").read_bytes(), (tmp_path / "out/a.frag.spv").read_bytes())


CONFIG = """src = "s"
define = {{ A = 1, B = 1, C = 1, D = 1 }}
permutations = {{ "x.frag" = {{ D = [5] }} }}
[files]
"s/*.frag" = {{ defines = {{ B = 2, C = 2, D = 2 }} }}
{later}"""


def test_the_order_of_define_sources(tmp_path):
    """config define < files rule (the later of two) < -D < a permutation axis."""
    write(tmp_path, {"himalaya-shaderc.toml": CONFIG.format(later='"s/x.*" = { defines = { B = 3 } }\n'),
                     "s/x.frag": FRAG.format(inc="", expr="A * 1000 + B * 100 + C * 10 + D"),
                     "ref/x.frag": FRAG.format(inc="", expr="A * 1000 + B * 100 + C * 10 + D")})
    p = cli("build", "-D", "C=4", "-D", "D=4", "-o", "out", cwd=tmp_path, check_rc=0)
    assert ("-D D=4 does not apply to x.frag: its permutation axis D in himalaya-shaderc.toml decides it for "
            "each variant") in p.stderr, p.stderr
    cli("build", "ref/x.frag", "--config", "empty.toml", "-DA=1", "-DB=3", "-DC=4", "-DD=5", "-o", "ref",
        cwd=write(tmp_path, {"empty.toml": ""}), check_rc=0)
    assert (tmp_path / "out/x.frag.D-5.spv").read_bytes() == (tmp_path / "ref/x.frag.spv").read_bytes()


def test_an_error_in_a_define_names_the_shader_and_the_define(tmp_path):
    write(tmp_path, {"s/a.frag": FRAG.format(inc="", expr="A")})
    p = cli("build", "s/a.frag", "-D", "A=1 /*", "-o", "out", cwd=tmp_path, check_rc=1)
    assert "s/a.frag: error: in the define A=1 /*: 'comment' : End of input in comment" in p.stderr, p.stderr
