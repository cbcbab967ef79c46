"""Defines combine as glslc's do: the last ``-D`` of a name wins, the
command line beats the config file, a permutation axis beats a file rule's
constant, and no diagnostic names glslang's preamble string ``-1``."""
from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest

from support import CORPUS, cli, write

FRAG = "#version 450\nlayout(location = 0) out vec4 o;\nvoid main() {{ o = vec4({expr}); }}\n"
GLSLC = shutil.which("glslc")
needs_glslc = pytest.mark.skipif(GLSLC is None, reason="glslc is not installed")


def body(spv: bytes) -> bytes:
    """A module without its generator word (glslc writes Shaderc's, glslang its own)."""
    return spv[:8] + spv[12:]


def glslc(src: Path, out: Path, *args: str) -> bytes:
    subprocess.run([str(GLSLC), "-O", "--target-env=vulkan1.3", *args, str(src), "-o", str(out)],
                   check=True, capture_output=True)
    return out.read_bytes()


@needs_glslc
@pytest.mark.parametrize("engine", ["glslang", "glslangValidator"])
def test_the_last_define_on_the_command_line_wins_as_in_glslc(tmp_path, engine):
    write(tmp_path, {"s/a.frag": FRAG.format(expr="A")})
    p = cli("build", "s", "-o", "out", "--engine", engine, "-D", "A=0", "-D", "A=1", cwd=tmp_path, check_rc=0)
    assert "-1:" not in p.stderr, p.stderr
    built = (tmp_path / "out/a.frag.spv").read_bytes()
    assert body(built) == body(glslc(tmp_path / "s/a.frag", tmp_path / "g1.spv", "-DA=1"))
    assert body(built) != body(glslc(tmp_path / "s/a.frag", tmp_path / "g0.spv", "-DA=0"))


@needs_glslc
def test_the_last_define_wins_on_a_corpus_shader(tmp_path):
    """pbrbasic/pbr.frag reads ``#ifdef ROUGHNESS_PATTERN``; its folder is read in place."""
    src = CORPUS / "pbrbasic"
    cli("build", str(src), "-o", "out", "-D", "ROUGHNESS_PATTERN", "-D", "ROUGHNESS_PATTERN=1",
        cwd=tmp_path, check_rc=0)
    built = (tmp_path / "out/pbr.frag.spv").read_bytes()
    assert body(built) == body(glslc(src / "pbr.frag", tmp_path / "g.spv", "-DROUGHNESS_PATTERN=1"))
    assert body(built) != body(glslc(src / "pbr.frag", tmp_path / "plain.spv"))


def test_the_command_line_beats_the_config_define_and_keeps_the_others(tmp_path):
    write(tmp_path, {"himalaya-shaderc.toml": 'src = "s"\ndefine = { A = 0, B = 2 }\n',
                     "s/a.frag": FRAG.format(expr="A + B")})
    cli("build", "-o", "cfg", "-D", "A=1", cwd=tmp_path, check_rc=0)
    (tmp_path / "himalaya-shaderc.toml").write_text('src = "s"\n')
    cli("build", "-o", "plain", "-D", "B=2", "-D", "A=1", cwd=tmp_path, check_rc=0)
    assert (tmp_path / "cfg/a.frag.spv").read_bytes() == (tmp_path / "plain/a.frag.spv").read_bytes()


FSR2 = """[tool.himalaya-shaderc]
src = "src/shaders"
permutations = {{ "ffx_fsr2_accumulate_pass.glsl" = {{ FFX_HALF = [0, 1] }} }}
[tool.himalaya-shaderc.files]
"src/shaders/*_pass.glsl" = {{ stage = "comp", defines = {{ FFX_GLSL = 1, FFX_HALF = {half} }} }}
"""
PASS = ("#version 450\nlayout(local_size_x = 8) in;\nlayout(set = 0, binding = 0) buffer B { float v[]; } b;\n"
        "#if !FFX_GLSL\n#error FFX_GLSL\n#endif\nvoid main() { b.v[0] = 2.0 + float(FFX_HALF); }\n")


def fsr2(root: Path, half: str = "false") -> Path:
    return write(root, {"pyproject.toml": FSR2.format(half=half),
                        "src/shaders/ffx_fsr2_accumulate_pass.glsl": PASS,
                        "src/shaders/ffx_fsr2_rcas_pass.glsl": PASS})


def test_a_permutation_axis_beats_a_file_rule_constant(tmp_path):
    """FSR2's shape: a glob rule sets FFX_HALF for every pass, one pass has
    FFX_HALF as an axis; each variant is compiled with its own value."""
    fsr2(tmp_path)
    doc = json.loads(cli("build", "--json", cwd=tmp_path, check_rc=0).stdout)
    assert sorted(s["output"].rsplit("/", 1)[1] for s in doc["shaders"]) == [
        "ffx_fsr2_accumulate_pass.glsl.FFX_HALF-0.spv", "ffx_fsr2_accumulate_pass.glsl.FFX_HALF-1.spv",
        "ffx_fsr2_rcas_pass.glsl.spv"]
    out = tmp_path / "build/shaders"
    half0 = (out / "ffx_fsr2_accumulate_pass.glsl.FFX_HALF-0.spv").read_bytes()
    half1 = (out / "ffx_fsr2_accumulate_pass.glsl.FFX_HALF-1.spv").read_bytes()
    assert half0 != half1
    # the same bytes as the pass compiled by itself with that value
    for value, want in (("0", half0), ("1", half1)):
        cli("build", "src/shaders/ffx_fsr2_accumulate_pass.glsl", "--stage", "comp", "-o", f"alone{value}",
            "--config", str(tmp_path / "empty.toml"), "-D", "FFX_GLSL=1", "-D", f"FFX_HALF={value}",
            cwd=write(tmp_path, {"empty.toml": ""}), check_rc=0)
        assert (tmp_path / f"alone{value}/ffx_fsr2_accumulate_pass.glsl.spv").read_bytes() == want
    # the pass without an axis keeps the rule's value
    assert (out / "ffx_fsr2_rcas_pass.glsl.spv").read_bytes() == half0


def test_the_command_line_beats_a_file_rule_constant(tmp_path):
    fsr2(tmp_path)
    cli("build", "-o", "cli", "-D", "FFX_HALF=1", cwd=tmp_path, check_rc=0)
    fsr2(tmp_path, half="true")
    cli("build", "-o", "rule", cwd=tmp_path, check_rc=0)
    assert (tmp_path / "cli/ffx_fsr2_rcas_pass.glsl.spv").read_bytes() == \
        (tmp_path / "rule/ffx_fsr2_rcas_pass.glsl.spv").read_bytes()


def test_a_define_the_axis_decides_is_a_warning_naming_both(tmp_path):
    fsr2(tmp_path)
    p = cli("build", "-D", "FFX_HALF=1", cwd=tmp_path, check_rc=0)
    assert ("warning: -D FFX_HALF=1 does not apply to ffx_fsr2_accumulate_pass.glsl: its permutation axis "
            "FFX_HALF in pyproject.toml decides it for each variant") in p.stderr, p.stderr
    out = tmp_path / "build/shaders"
    assert (out / "ffx_fsr2_accumulate_pass.glsl.FFX_HALF-0.spv").read_bytes() != \
        (out / "ffx_fsr2_accumulate_pass.glsl.FFX_HALF-1.spv").read_bytes()


@pytest.mark.parametrize("engine", ["glslang", "glslangValidator"])
def test_an_error_in_a_define_names_the_shader_and_the_define(tmp_path, engine):
    """glslang reports the preamble as string -1; the message names the
    shader compiled and the define, never a file ``-1``."""
    write(tmp_path, {"s/a.frag": FRAG.format(expr="A")})
    p = cli("build", "s", "-o", "out", "--engine", engine, "-D", "A=1 /*", cwd=tmp_path, check_rc=1)
    assert "-1" not in p.stderr, p.stderr
    assert "s/a.frag: error: in the define A=1 /*: 'comment' : End of input in comment" in p.stderr, p.stderr


def test_compile_options_keep_the_last_value_of_a_name():
    from himalaya_shaderc import CompileOptions

    opts = CompileOptions(defines=(("B", None), ("A", "0"), ("A", "1")), project_dir=Path("/"))
    assert opts.sorted_defines() == (("A", "1"), ("B", None))


@needs_glslc
def test_a_rule_constant_and_an_axis_on_a_corpus_shader(tmp_path):
    """An FSR2-shaped config over a corpus folder read in place: a files rule
    defines ROUGHNESS_PATTERN for every fragment shader, an axis varies it
    for pbr.frag; each variant is glslc's with that one value."""
    src = CORPUS / "pbrbasic"
    write(tmp_path, {"himalaya-shaderc.toml": f'src = "{src}"\n'
                     'permutations = { "pbr.frag" = { ROUGHNESS_PATTERN = [0, 1] } }\n'
                     '[files]\n"**/*.frag" = { defines = { ROUGHNESS_PATTERN = 1 } }\n'})
    doc = json.loads(cli("build", "--json", "-o", "out", cwd=tmp_path, check_rc=0).stdout)
    assert {s["output"].rsplit("/", 1)[1]: s["status"] for s in doc["shaders"]} == {
        "pbr.frag.ROUGHNESS_PATTERN-0.spv": "compiled", "pbr.frag.ROUGHNESS_PATTERN-1.spv": "compiled",
        "pbr.vert.spv": "compiled"}
    for value in ("0", "1"):
        want = glslc(src / "pbr.frag", tmp_path / f"g{value}.spv", f"-DROUGHNESS_PATTERN={value}")
        assert body((tmp_path / f"out/pbr.frag.ROUGHNESS_PATTERN-{value}.spv").read_bytes()) == body(want)


def test_pipelines_init_writes_the_last_define_of_a_name_once(tmp_path):
    import tomllib

    write(tmp_path, {"s/a.frag": FRAG.format(expr="A"),
                     "s/a.vert": "#version 450\nvoid main() { gl_Position = vec4(0); }\n"})
    p = cli("pipelines", "init", "--graphics", "g", "--vertex", "s/a.vert", "--fragment", "s/a.frag",
            "-D", "A=0", "-D", "A=1", cwd=tmp_path, check_rc=0)
    doc = tomllib.loads(p.stdout)
    assert doc["graphics"][0]["fragment"]["defines"] == {"A": "1"}, p.stdout


def test_a_scene_variant_beats_the_config_define_and_the_command_line(tmp_path):
    """The bundled tree's depth prepass, ALPHA_MASK = 1 in the scene, 0 in
    the config's define and on the command line: the scene's variant is the
    alpha-tested one (it discards), as without them."""
    from support import SHADERS

    shutil.copytree(SHADERS, tmp_path / "shaders")
    write(tmp_path, {"shaders/small.toml": '[[graphics]]\nname = "masked"\nvertex = "depth_prepass.vert"\n'
                     'fragment = { path = "depth_prepass.frag", defines = { ALPHA_MASK = 1 } }\n'
                     'color_formats = ["a2b10g10r10_unorm_pack32"]\n'})
    cli("build", "--scene", "shaders/small.toml", "-o", "plain", cwd=tmp_path, check_rc=0)
    write(tmp_path, {"himalaya-shaderc.toml": 'src = "shaders"\ndefine = { ALPHA_MASK = 0 }\n'})
    cli("build", "--scene", "shaders/small.toml", "-o", "cfg", cwd=tmp_path, check_rc=0)
    cli("build", "--scene", "shaders/small.toml", "-o", "both", "-D", "ALPHA_MASK=0", cwd=tmp_path, check_rc=0)
    want = (tmp_path / "plain/depth_prepass.frag.ALPHA_MASK-1.spv").read_bytes()
    assert (tmp_path / "cfg/depth_prepass.frag.ALPHA_MASK-1.spv").read_bytes() == want
    assert (tmp_path / "both/depth_prepass.frag.ALPHA_MASK-1.spv").read_bytes() == want
