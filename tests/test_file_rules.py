"""Per-file rules and output names, on trees shaped like FSR2 (stage-less
compute .glsl files), Vulkan-Samples (a few shaders at a newer SPIR-V) and
niagara (``bloom.comp.glsl`` -> ``bloom.comp.spv``)."""
from __future__ import annotations

import json
import struct

from support import cli, write

PASS = ("#version 450\n#include \"ffx_common.h\"\nlayout(local_size_x = 8) in;\n"
        "layout(set = 0, binding = 0) buffer B {{ float v[]; }} b;\nvoid main() {{ b.v[0] = FFX_SCALE * {k}.0; }}\n")
FSR2_CONFIG = """[tool.himalaya-shaderc]
src = "src/shaders"
[tool.himalaya-shaderc.files]
"src/shaders/*_pass.glsl" = { stage = "comp", defines = { FFX_GLSL = 1, FFX_HALF = false } }
"src/shaders/ffx_fsr2_rcas_pass.glsl" = { target_env = "vulkan1.1" }
"""


def fsr2(root):
    return write(root, {"src/shaders/ffx_common.h": "#if !FFX_GLSL\n#error FFX_GLSL\n#endif\n#define FFX_SCALE 2.0\n",
                        "src/shaders/ffx_fsr2_accumulate_pass.glsl": PASS.format(k=1),
                        "src/shaders/ffx_fsr2_rcas_pass.glsl": PASS.format(k=2),
                        "src/shaders/ffx_fsr2_callbacks.glsl": "float cb() { return 1.0; }\n"})


def spirv_version(path):
    return struct.unpack("<I", path.read_bytes()[4:8])[0]


def test_rules_compile_stageless_glsl_as_compute_with_their_own_flags(tmp_path):
    fsr2(tmp_path)
    (tmp_path / "pyproject.toml").write_text(FSR2_CONFIG)
    p = cli("build", "--json", real=True, cwd=tmp_path, check_rc=0)
    doc = json.loads(p.stdout)
    assert sorted((s["output"], s["stage"], s["status"]) for s in doc["shaders"]) == [
        ("build/shaders/ffx_fsr2_accumulate_pass.glsl.spv", "comp", "compiled"),
        ("build/shaders/ffx_fsr2_rcas_pass.glsl.spv", "comp", "compiled")]
    out = tmp_path / "build/shaders"
    assert spirv_version(out / "ffx_fsr2_rcas_pass.glsl.spv") == 0x10300          # vulkan1.1: SPIR-V 1.3
    assert spirv_version(out / "ffx_fsr2_accumulate_pass.glsl.spv") == 0x10600    # the build's vulkan1.3
    manifest = json.loads((out / "manifest.json").read_text())["outputs"]
    assert manifest["ffx_fsr2_rcas_pass.glsl.spv"]["target_env"] == "vulkan1.1"
    assert "target_env" not in manifest["ffx_fsr2_accumulate_pass.glsl.spv"]
    # a rule's flags are in the key: changing one rebuilds exactly its files
    (tmp_path / "pyproject.toml").write_text(FSR2_CONFIG.replace('"vulkan1.1"', '"vulkan1.2"'))
    doc = json.loads(cli("build", "--json", cwd=tmp_path, check_rc=0).stdout)
    assert {s["output"].rsplit("/", 1)[1]: s["status"] for s in doc["shaders"]} == {
        "ffx_fsr2_accumulate_pass.glsl.spv": "cached", "ffx_fsr2_rcas_pass.glsl.spv": "compiled"}
    assert spirv_version(out / "ffx_fsr2_rcas_pass.glsl.spv") == 0x10500


def test_a_bad_rule_names_the_file_line_and_glob(tmp_path):
    fsr2(tmp_path)
    (tmp_path / "pyproject.toml").write_text(FSR2_CONFIG.replace('stage = "comp"', 'stage = "compute"'))
    p = cli("build", cwd=tmp_path, check_rc=2)
    assert "pyproject.toml:4" in p.stderr and "files.'src/shaders/*_pass.glsl'" in p.stderr, p.stderr
    assert "stage must be one of" in p.stderr


def test_stage_option_for_files_named_on_the_command_line(tmp_path):
    fsr2(tmp_path)
    p = cli("build", "src/shaders/ffx_fsr2_accumulate_pass.glsl", "-D", "FFX_GLSL=1", cwd=tmp_path, check_rc=2)
    assert "--stage" in p.stderr
    cli("build", "src/shaders/ffx_fsr2_accumulate_pass.glsl", "-D", "FFX_GLSL=1", "--stage", "comp",
        cwd=tmp_path, check_rc=0)
    assert (tmp_path / "build/shaders/ffx_fsr2_accumulate_pass.glsl.spv").is_file()


def test_a_folder_where_nothing_has_a_stage_says_how_to_give_one(tmp_path):
    fsr2(tmp_path)
    p = cli("build", "src/shaders", cwd=tmp_path)
    assert "0 compiled" in p.stderr
    assert "none of its 3 .glsl files has a shader stage" in p.stderr, p.stderr
    assert '"src/shaders/*.glsl" = { stage = "comp" }' in p.stderr, p.stderr


def test_output_names_strip_glsl(tmp_path):
    write(tmp_path, {"src/shaders/bloom.comp.glsl": "#version 450\nlayout(local_size_x = 1) in;\nvoid main() {}\n",
                     "src/shaders/mesh.vert.glsl": "#version 450\nvoid main() { gl_Position = vec4(0.0); }\n"})
    cli("build", "src/shaders", "--output-names", "strip-glsl", cwd=tmp_path, check_rc=0)
    assert sorted(p.name for p in (tmp_path / "build/shaders").glob("*.spv")) == ["bloom.comp.spv", "mesh.vert.spv"]
    (tmp_path / "himalaya-shaderc.toml").write_text('output_names = "strip-glsl"\nout = "o2"\n')
    cli("build", "src/shaders", cwd=tmp_path, check_rc=0)
    assert sorted(p.name for p in (tmp_path / "o2").glob("*.spv")) == ["bloom.comp.spv", "mesh.vert.spv"]


def test_manifest_lookup_of_variants_as_documented(tmp_path):
    """The README's lookup: (source, sorted defines) -> output, also for a
    hashed tag."""
    long = "X" * 100
    write(tmp_path, {"himalaya-shaderc.toml": f'permutations = {{ "depth_prepass.frag" = {{ ALPHA_MASK = [0, 1], '
                                              f'TAG = ["a", "{long}"] }} }}\n',
                     "shaders/depth_prepass.frag": "#version 450\nlayout(location = 0) out vec4 o;\n"
                                                   "void main() { o = vec4(ALPHA_MASK); }\n"})
    cli("build", cwd=tmp_path, check_rc=0)
    doc = json.loads((tmp_path / "build/shaders/manifest.json").read_text())
    assert doc["format"] == 1
    outputs = doc["outputs"]
    lookup = {(e["source"], tuple(map(tuple, e.get("defines", [])))): rel for rel, e in outputs.items()}
    assert lookup[("shaders/depth_prepass.frag", (("ALPHA_MASK", "1"), ("TAG", "a")))] == \
        "depth_prepass.frag.ALPHA_MASK-1.TAG-a.spv"
    hashed = lookup[("shaders/depth_prepass.frag", (("ALPHA_MASK", "0"), ("TAG", long)))]
    assert hashed.startswith("depth_prepass.frag.v-") and (tmp_path / "build/shaders" / hashed).is_file()
    assert set(outputs[hashed]) == {"source", "stage", "xxh3", "size", "defines"}


def test_reflect_takes_the_same_file_options(tmp_path):
    """reflect shares build's options: --stage and the config's rules."""
    fsr2(tmp_path)
    p = cli("reflect", "--json", "src/shaders/ffx_fsr2_accumulate_pass.glsl", "-D", "FFX_GLSL=1", "--stage", "comp",
            cwd=tmp_path, check_rc=0)
    assert "comp" in p.stdout
    (tmp_path / "pyproject.toml").write_text(FSR2_CONFIG)
    p = cli("reflect", "--json", cwd=tmp_path, check_rc=0)
    assert p.stdout.count("ffx_fsr2_") >= 2, p.stdout


def test_a_scene_build_names_and_flags_outputs_as_the_full_build(tmp_path):
    """--scene takes the same output names and file rules as a build of the tree."""
    write(tmp_path, {"himalaya-shaderc.toml": 'src = "shaders"\noutput_names = "strip-glsl"\n'
                                              '[files]\n"shaders/bloom.comp.glsl" = { target_env = "vulkan1.1", '
                                              'defines = { SCALE = 2 } }\n',
                     "shaders/bloom.comp.glsl": "#version 450\nlayout(local_size_x = 1) in;\n"
                                                "layout(set = 0, binding = 0) buffer B { float v[]; } b;\n"
                                                "void main() { b.v[0] = SCALE; }\n",
                     "shaders/scene.toml": '[[compute]]\nname = "bloom"\nshader = "bloom.comp.glsl"\n'})
    cli("build", cwd=tmp_path, check_rc=0)
    full = (tmp_path / "build/shaders/bloom.comp.spv").read_bytes()
    assert spirv_version(tmp_path / "build/shaders/bloom.comp.spv") == 0x10300
    cli("build", "--scene", "shaders/scene.toml", "-o", "scene-out", cwd=tmp_path, check_rc=0)
    assert [p.name for p in (tmp_path / "scene-out").glob("*.spv")] == ["bloom.comp.spv"]
    assert (tmp_path / "scene-out/bloom.comp.spv").read_bytes() == full


def test_pipelines_compile_with_the_file_rules(tmp_path):
    write(tmp_path, {"himalaya-shaderc.toml": '[files]\n"shaders/bloom.comp.glsl" = { defines = { SCALE = 2 } }\n',
                     "shaders/bloom.comp.glsl": "#version 450\nlayout(local_size_x = 1) in;\n"
                                                "layout(set = 0, binding = 0) buffer B { float v[]; } b;\n"
                                                "void main() { b.v[0] = SCALE; }\n",
                     "shaders/scene.toml": '[layouts.l]\nbindings = [{ binding = 0, type = "storage_buffer", '
                                           'stages = ["compute"] }]\n'
                                           '[[compute]]\nname = "bloom"\nshader = "bloom.comp.glsl"\nlayouts = ["l"]\n'})
    p = cli("pipelines", "shaders/scene.toml", "--json", cwd=tmp_path)
    doc = json.loads(p.stdout)
    assert [r["status"] for r in doc["pipelines"]] == ["ok"], p.stdout + p.stderr


BOOL_SHADER = ("#version 450\nlayout(local_size_x = 1) in;\nlayout(set = 0, binding = 0) buffer B { int v[]; } b;\n"
               "#if USE_A != 1 || USE_B != 0 || USE_C != 1 || USE_D != 0 || USE_E > 1\n#error booleans\n#endif\n"
               "void main() { b.v[0] = USE_A + USE_B * 2 + USE_C * 4 + USE_D * 8 + USE_E * 16; }\n")


def test_booleans_are_1_and_0_wherever_a_define_comes_from_toml(tmp_path):
    """The config's define table, a file rule's defines, permutations and a
    scene's defines: true is 1 and false is 0 in each (an empty define or
    the text False would fail the #if or the expression)."""
    write(tmp_path, {"himalaya-shaderc.toml": 'src = "shaders"\ndefine = { USE_A = true, USE_B = false }\n'
                                              'permutations = { "c.comp" = { USE_E = [true, false] } }\n'
                                              '[files]\n"shaders/c.comp" = { defines = { USE_C = true, USE_D = false } }\n',
                     "shaders/c.comp": BOOL_SHADER,
                     "shaders/s.toml": '[[compute]]\nname = "c"\nshader = { path = "c.comp", defines = { USE_E = true } }\n'})
    doc = json.loads(cli("build", "--json", cwd=tmp_path, check_rc=0).stdout)
    assert sorted(s["output"] for s in doc["shaders"]) == ["build/shaders/c.comp.USE_E-0.spv",
                                                           "build/shaders/c.comp.USE_E-1.spv"], doc
    manifest = json.loads((tmp_path / "build/shaders/manifest.json").read_text())["outputs"]
    assert manifest["c.comp.USE_E-1.spv"]["defines"] == [["USE_E", "1"]]
    # the scene's true names the same variant as the permutation's true
    doc = json.loads(cli("build", "--json", "--scene", "shaders/s.toml", "-o", "scene", cwd=tmp_path, check_rc=0).stdout)
    assert [s["output"] for s in doc["shaders"]] == ["scene/c.comp.USE_E-1.spv"], doc
    assert ((tmp_path / "scene/c.comp.USE_E-1.spv").read_bytes()
            == (tmp_path / "build/shaders/c.comp.USE_E-1.spv").read_bytes())


def suggested_rule(stderr):
    """The table line and rule the "no stage" warning suggests."""
    line = next(x for x in stderr.splitlines() if "has a shader stage" in x)
    return line.split("e.g. ", 1)[1]


def test_the_no_stage_warning_suggests_a_rule_that_works_in_the_config_in_use(tmp_path):
    """The suggested table is the one of the config file in use, its glob
    relative to that file's folder (as rules match), wherever the build runs
    from: pasting it into the config makes the folder build."""
    fsr2(tmp_path / "game")
    (tmp_path / "game/himalaya-shaderc.toml").write_text('out = "o"\ndefine = { FFX_GLSL = 1 }\n')
    p = cli("build", "shaders", cwd=tmp_path / "game/src", check_rc=0)
    where, rule = suggested_rule(p.stderr).split(", ", 1)
    assert where.startswith("in ") and (tmp_path / "game/src" / where[3:]).resolve() == (
        tmp_path / "game/himalaya-shaderc.toml"), p.stderr
    assert rule == '[files] "src/shaders/*.glsl" = { stage = "comp" }', p.stderr
    table, glob_rule = rule.split(" ", 1)
    with open(tmp_path / "game/himalaya-shaderc.toml", "a") as f:
        f.write(f"{table}\n{glob_rule}\n")
    (tmp_path / "game/src/shaders/ffx_fsr2_callbacks.glsl").unlink()     # a header: not for a "*.glsl" rule
    doc = json.loads(cli("build", "shaders", "--json", cwd=tmp_path / "game/src", check_rc=0).stdout)
    assert doc["summary"]["compiled"] == 2, doc
    # a pyproject.toml with our table: its own table name
    fsr2(tmp_path / "py")
    (tmp_path / "py/pyproject.toml").write_text('[tool.himalaya-shaderc]\nout = "o"\n')
    p = cli("build", "src/shaders", cwd=tmp_path / "py", check_rc=0)
    assert suggested_rule(p.stderr) == ('in pyproject.toml, [tool.himalaya-shaderc.files] '
                                        '"src/shaders/*.glsl" = { stage = "comp" }'), p.stderr


def test_stage_on_a_folder_is_a_warning(tmp_path):
    """--stage gives the stage of files named on the command line; given a
    folder, it says so instead of being ignored in silence."""
    fsr2(tmp_path)
    p = cli("build", "src/shaders", "--stage", "comp", "-D", "FFX_GLSL=1", cwd=tmp_path, check_rc=0)
    assert ("warning: --stage comp applies only to shader files named on the command line, not to the folder "
            "src/shaders; give a folder's files a stage with a [files] rule") in p.stderr, p.stderr
    p = cli("build", "src/shaders/ffx_fsr2_rcas_pass.glsl", "--stage", "comp", "-D", "FFX_GLSL=1", cwd=tmp_path,
            check_rc=0)
    assert "--stage" not in p.stderr, p.stderr


# ---- a permutations key or [files] glob that matches no shader is warned about ----

TREE = {"shaders/a.frag": "#version 450\nlayout(location = 0) out vec4 c;\nvoid main() { c = vec4(A); }\n",
        "shaders/fx/blur.frag": "#version 450\nlayout(location = 0) out vec4 c;\nvoid main() { c = vec4(1.0); }\n"}


def test_a_permutations_key_that_matches_no_shader_is_a_warning(tmp_path):
    write(tmp_path, TREE)
    (tmp_path / ".git").mkdir()
    (tmp_path / "himalaya-shaderc.toml").write_text('define = ["A=1"]\npermutations = { "a.frg" = { A = [0, 1] } }\n')
    p = cli("build", "-v", cwd=tmp_path, check_rc=0)
    assert p.stderr.count("'a.frg'") == 1, p.stderr
    assert ("himalaya-shaderc.toml:2: permutations key 'a.frg' matches no shader under shaders/, so it makes "
            "no variants") in p.stderr, p.stderr
    # the key fixed: variants, no warning
    (tmp_path / "himalaya-shaderc.toml").write_text('define = ["A=1"]\npermutations = { "a.frag" = { A = [0, 1] } }\n')
    p = cli("build", "-v", cwd=tmp_path, check_rc=0)
    assert "matches no shader" not in p.stderr, p.stderr
    assert (tmp_path / "build/shaders/a.frag.A-1.spv").exists()
    # a build of a subfolder does not scan a.frag, but the key matches a shader of the configured tree
    p = cli("build", "shaders/fx", "-v", cwd=tmp_path, check_rc=0)
    assert "matches no shader" not in p.stderr, p.stderr


def test_a_files_glob_that_matches_no_shader_is_a_warning(tmp_path):
    write(tmp_path, TREE)
    (tmp_path / ".git").mkdir()
    (tmp_path / "himalaya-shaderc.toml").write_text(
        'define = ["A=1"]\n[files]\n"shaders/*.frag" = { target_env = "vulkan1.1" }\n'
        '"shaders/*.frg" = { target_env = "vulkan1.2" }\n"shaders/fx/*.frag" = { target_env = "vulkan1.2" }\n')
    p = cli("build", "-v", cwd=tmp_path, check_rc=0)
    assert p.stderr.count("matches no shader") == 1, p.stderr
    assert ("himalaya-shaderc.toml:4: [files] glob 'shaders/*.frg' matches no shader under shaders/, so its rule "
            "applies to nothing; a glob is a path relative to the config file's folder") in p.stderr, p.stderr
    # a build of the subfolder: shaders/*.frag matches a.frag of the tree, so only the typo is warned about
    p = cli("build", "shaders/fx", "-v", cwd=tmp_path, check_rc=0)
    assert p.stderr.count("matches no shader") == 1 and "'shaders/*.frg'" in p.stderr, p.stderr
