"""`pipelines init`: TOML written from the bundled shaders passes `pipelines`
on lavapipe with the validation layer (never skipped: CI installs both)."""
from __future__ import annotations

import json
import re
import tomllib
from pathlib import Path

from support import cli

S = "shaders"
FORWARD = ("--graphics", "forward", "--vertex", f"{S}/forward.vert", "--fragment", f"{S}/forward.frag")
GTAO = ("--compute", "gtao", "--shader", f"{S}/gtao.comp")
PATH_TRACING = ("--ray-tracing", "path_tracing", "--raygen", f"{S}/rt/raygen.rgen", "--miss", f"{S}/rt/miss.rmiss",
                "--miss", f"{S}/rt/shadow.rmiss", "--closest-hit", f"{S}/rt/closesthit.rchit",
                "--any-hit", f"{S}/rt/anyhit.rahit")


def init(project: Path, *args: str, rc: int = 0) -> str:
    return cli("pipelines", "init", *args, cwd=project, check_rc=rc).stderr


def check(project: Path, toml: str, *args: str) -> dict[str, str]:
    p = cli("pipelines", toml, "--json", "--force", *args, cwd=project, check_rc=0)
    return {r["name"]: r["status"] for r in json.loads(p.stdout)["pipelines"]}


def test_init_graphics_compute_ray_tracing_pass_on_lavapipe(project: Path) -> None:
    for args in (FORWARD, GTAO, PATH_TRACING):
        init(project, *args, "--output-file", f"{S}/init.toml")
    assert check(project, f"{S}/init.toml") == {"forward": "ok", "gtao": "ok", "path_tracing": "ok"}
    text = (project / S / "init.toml").read_text()
    doc = tomllib.loads(text)
    fwd = doc["graphics"][0]
    # the same packing as the hand-written bundled description
    assert fwd["vertex_bindings"] == [{"binding": 0, "stride": 48}]
    assert [(a["location"], a["format"], a["offset"]) for a in fwd["vertex_attributes"]] == [
        (0, "r32g32b32_sfloat", 0), (1, "r32g32b32_sfloat", 12), (2, "r32g32b32a32_sfloat", 24),
        (3, "r32g32_sfloat", 40)]
    # one range for the stages that share the block (the model matrix, the material index), as the
    # renderer pushes it: one vkCmdPushConstants for both stages
    assert fwd["push_constants"] == [{"stages": ["vertex", "fragment"], "offset": 0, "size": 68}]
    assert fwd["color_formats"] == ["r8g8b8a8_unorm"] and "# guess: from out_color (vec4)" in text
    # every guess carries the literal marker `# guess: ` (docs/pipelines.md), and nothing else does
    runtime = [line for line in text.splitlines() if "runtime-sized" in line]   # one per pipeline's layout
    assert len(runtime) == 4 and all(
        re.search(r"# guess: bindless_\w+: runtime-sized in the shader, count 1 written", line) for line in runtime)
    assert "# check" not in text
    attrs = [line for line in text.splitlines() if line.lstrip().startswith("{ location = ")]
    assert len(attrs) == 4 and all("# guess: " in line for line in attrs), attrs
    assert "  { location = 0, format = \"r32g32b32_sfloat\", offset = 0 },   # guess: in_position (vec3)" in attrs
    rt_push = tomllib.loads(text)["ray_tracing"][0]["push_constants"]
    assert len(rt_push) == 1 and rt_push[0]["offset"] == 0, rt_push    # raygen, miss and closest-hit share one
    assert fwd["layouts"] == ["forward_set0", "forward_set1"]
    set0 = {b["binding"]: b for b in doc["layouts"]["forward_set0"]["bindings"]}
    assert set0[0]["stages"] == ["vertex", "fragment"] and set0[1]["stages"] == ["fragment"]
    rt = doc["ray_tracing"][0]
    assert rt["max_recursion_depth"] == 2      # closest-hit traces the shadow ray
    assert rt["requires"] == ["ray_tracing_pipeline"]   # skipped, not unsupported, on a device without it
    assert "requires" not in fwd and "requires" not in doc["compute"][0]
    assert rt["miss"] == ["rt/miss.rmiss", "rt/shadow.rmiss"]
    assert rt["hit_groups"] == [{"closest_hit": "rt/closesthit.rchit", "any_hit": "rt/anyhit.rahit"}]
    # an earlier pipeline's layouts are reused only where their stages fit: compute sees none of them
    assert doc["compute"][0]["layouts"] == ["gtao_set0", "gtao_set1", "gtao_set2"]


def test_append_reuses_the_files_layouts(project: Path) -> None:
    toml = project / S / "pipelines.toml"
    before = toml.read_text()
    out = init(project, "--graphics", "forward2", *FORWARD[2:], "--output-file", f"{S}/pipelines.toml")
    assert "added graphics pipeline 'forward2'" in out
    assert toml.read_text().startswith(before)
    doc = tomllib.loads(toml.read_text())
    new = next(p for p in doc["graphics"] if p["name"] == "forward2")
    assert new["layouts"] == ["global", "bindless"]
    assert set(doc["layouts"]) == set(tomllib.loads(before)["layouts"])   # no layout added
    init(project, "--ray-tracing", "pt2", *PATH_TRACING[2:], "--output-file", f"{S}/pipelines.toml")
    doc = tomllib.loads(toml.read_text())
    assert next(p for p in doc["ray_tracing"] if p["name"] == "pt2")["layouts"] == [
        "global_rt", "bindless", "render_targets"]
    assert check(project, f"{S}/pipelines.toml", "--only", "forward2", "--only", "pt2") == {
        "forward2": "ok", "pt2": "ok"}


def test_defines_are_written_and_used(project: Path) -> None:
    for flag, name in (("0", "prepass"), ("1", "prepass_masked")):
        init(project, "--graphics", name, "--vertex", f"{S}/depth_prepass.vert", "--fragment",
             f"{S}/depth_prepass.frag", "-D", f"ALPHA_MASK={flag}", "--output-file", f"{S}/init.toml")
    doc = tomllib.loads((project / S / "init.toml").read_text())
    assert [p["fragment"] for p in doc["graphics"]] == [
        {"path": "depth_prepass.frag", "defines": {"ALPHA_MASK": "0"}},
        {"path": "depth_prepass.frag", "defines": {"ALPHA_MASK": "1"}}]
    # only the masked variant's fragment shader reads the push constants (the material index)
    assert [p["push_constants"] for p in doc["graphics"]] == [
        [{"stages": ["vertex"], "offset": 0, "size": 64}],
        [{"stages": ["vertex", "fragment"], "offset": 0, "size": 68}]]
    # and the second pipeline reuses the first one's layouts, which already fit it
    assert [p["layouts"] for p in doc["graphics"]] == [["prepass_set0", "prepass_set1"]] * 2
    assert set(doc["layouts"]) == {"prepass_set0", "prepass_set1"}
    assert check(project, f"{S}/init.toml") == {"prepass": "ok", "prepass_masked": "ok"}


def test_usage_errors_leave_the_file_alone(project: Path) -> None:
    toml = project / S / "pipelines.toml"
    before = toml.read_text()
    err = init(project, *FORWARD, "--output-file", f"{S}/pipelines.toml", rc=2)
    assert "already has a pipeline named 'forward'" in err
    err = init(project, *FORWARD, *GTAO[:2], rc=2)
    assert "name exactly one pipeline" in err
    err = init(project, "--compute", "c", "--shader", f"{S}/gtao.comp", "--vertex", f"{S}/forward.vert", rc=2)
    assert "a compute pipeline takes no --vertex" in err
    err = init(project, "--graphics", "g", "--vertex", f"{S}/gtao.comp", rc=2)
    assert "expected a .vert file for --vertex" in err
    err = init(project, *FORWARD, "--output-file", f"{S}/rt/x.toml", rc=2)
    assert "is outside" in err and not (project / S / "rt" / "x.toml").exists()
    assert toml.read_text() == before


def test_every_bundled_pipeline_rewritten_by_init_passes(project: Path) -> None:
    """The init command of each pipeline of the bundled file, derived from
    that file (its shaders and defines), into a new file: all pass."""
    from himalaya_shaderc.pipelines import load_pipeline_file

    bundled = load_pipeline_file(project / S / "pipelines.toml")
    flags = {"vertex": "--vertex", "fragment": "--fragment", "shader": "--shader", "raygen": "--raygen"}
    # a template's expansions (NAME@4x, NAME@<format>) share their shaders: one init each
    firsts = {p.name.split("@")[0]: p for p in reversed(bundled.pipelines)}
    for name, p in sorted(firsts.items()):
        args = [f"--{p.kind.replace('_', '-')}", name]
        for role, flag in flags.items():
            ref = getattr(p, role, None)
            if ref is not None:
                args += [flag, f"{S}/{ref.rel}"]
        for m in getattr(p, "miss", ()):
            args += ["--miss", f"{S}/{m.rel}"]
        for g in getattr(p, "hit_groups", ()):
            for role in ("closest_hit", "any_hit", "intersection"):
                if getattr(g, role) is not None:
                    args += [f"--{role.replace('_', '-')}", f"{S}/{getattr(g, role).rel}"]
        for n, v in sorted({d for s in p.shaders() for d in s.defines}):
            args += ["-D", n if v is None else f"{n}={v}"]
        init(project, *args, "--output-file", f"{S}/all.toml")
    assert check(project, f"{S}/all.toml") == {name: "ok" for name in firsts}
    assert {p.kind for p in firsts.values()} == {"graphics", "compute", "ray_tracing"}


def test_callables_of_the_corpus_and_their_recursion_depth(tmp_path: Path) -> None:
    """A ray tracing pipeline this repository did not write: the corpus's
    callable-shader sample (closest-hit calls executeCallableEXT)."""
    import shutil

    import pytest

    from support import CORPUS

    if not CORPUS.is_dir():
        pytest.skip(f"{CORPUS} is absent (the shared corpus is not checked out beside the repo)")
    shutil.copytree(CORPUS / "raytracingcallable", tmp_path / "rc")
    init(tmp_path, "--ray-tracing", "callable", "--raygen", "rc/raygen.rgen", "--miss", "rc/miss.rmiss",
         "--closest-hit", "rc/closesthit.rchit", *[a for i in (1, 2, 3) for a in ("--callable", f"rc/callable{i}.rcall")],
         "--output-file", "rc/p.toml")
    text = (tmp_path / "rc" / "p.toml").read_text()
    doc = tomllib.loads(text)
    rt = doc["ray_tracing"][0]
    assert rt["callable"] == ["callable1.rcall", "callable2.rcall", "callable3.rcall"]
    assert rt["max_recursion_depth"] == 2
    assert "# raygen.rgen (traceRayEXT) -> closesthit.rchit (executeCallableEXT)" in text
    assert check(tmp_path, "rc/p.toml") == {"callable": "ok"}


LOCAL_SIZE_ID = """#version 460
layout(local_size_x_id = 0, local_size_y = 4, local_size_z_id = 2) in;
layout(set = 0, binding = 0) buffer B { uint v[]; } b;
void main() { b.v[gl_GlobalInvocationID.x] = gl_WorkGroupSize.x; }
"""


def test_local_size_id_compute_passes_unchanged(tmp_path: Path) -> None:
    """Spec-constant workgroup sizes at vulkan1.3 compile to OpExecutionModeId
    LocalSizeId (SPIR-V 1.6), which needs maintenance4
    (VUID-RuntimeSpirv-LocalSizeId-06434)."""
    from support import write

    write(tmp_path, {"s/ls.comp": LOCAL_SIZE_ID})
    init(tmp_path, "--compute", "ls", "--shader", "s/ls.comp", "--output-file", "s/p.toml")
    assert check(tmp_path, "s/p.toml") == {"ls": "ok"}
    doc = json.loads(cli("reflect", "s", "--json", real=True, cwd=tmp_path, check_rc=0).stdout)
    assert doc["shaders"][0]["features"] == {"features": ["v13.maintenance4"], "extensions": []}
    assert doc["shaders"][0]["workgroup"] == {"size": [None, 4, None], "spec_ids": [0, None, 2]}


def test_failing_shader_named_as_build_names_it(tmp_path: Path) -> None:
    from support import write

    write(tmp_path, {"s/inc.glsl": "void helper() { nope(); }\n",
                     "s/a.comp": '#version 460\n#include "inc.glsl"\nlayout(local_size_x = 1) in;\nvoid main() {}\n'})
    err = init(tmp_path, "--compute", "c", "--shader", "s/a.comp", "--output-file", "s/p.toml", rc=1)
    built = cli("build", "s", "-o", "out", cwd=tmp_path, check_rc=1).stderr
    for line in ("s/inc.glsl:1: error: 'nope' : no matching overloaded function found", "  included from s/a.comp:2"):
        assert line in built.splitlines() and line in err.splitlines(), (line, err)
    assert not (tmp_path / "s" / "p.toml").exists()


def test_output_file_under_a_file(tmp_path: Path) -> None:
    from support import write

    write(tmp_path, {"s/c.comp": LOCAL_SIZE_ID, "f": "a file\n"})
    err = init(tmp_path, "--compute", "c", "--shader", "s/c.comp", "--output-file", "f/p.toml", rc=2)
    assert "--output-file f/p.toml: f is a file, not a folder" in err
    assert (tmp_path / "f").read_text() == "a file\n"


def test_array_vertex_inputs_and_fragment_outputs(tmp_path: Path) -> None:
    """An array takes one location per element: one attribute (one colour
    attachment) each, or the validation layer finds inputs not provided."""
    from support import write

    write(tmp_path, {
        "s/a.vert": "#version 460\nlayout(location = 0) in vec4 pos;\nlayout(location = 1) in vec2 uvs[2];\n"
                    "layout(location = 3) in mat2 m[2];\nlayout(location = 0) out vec2 uv;\n"
                    "void main() { uv = uvs[1] + m[1][0]; gl_Position = pos; }\n",
        "s/a.frag": "#version 460\nlayout(location = 0) in vec2 uv;\nlayout(location = 0) out vec4 o[2];\n"
                    "void main() { o[0] = vec4(uv, 0, 1); o[1] = vec4(1); }\n"})
    init(tmp_path, "--graphics", "g", "--vertex", "s/a.vert", "--fragment", "s/a.frag", "--output-file", "s/p.toml")
    g = tomllib.loads((tmp_path / "s" / "p.toml").read_text())["graphics"][0]
    assert [(a["location"], a["format"], a["offset"]) for a in g["vertex_attributes"]] == [
        (0, "r32g32b32a32_sfloat", 0), (1, "r32g32_sfloat", 16), (2, "r32g32_sfloat", 24),
        (3, "r32g32_sfloat", 32), (4, "r32g32_sfloat", 40), (5, "r32g32_sfloat", 48), (6, "r32g32_sfloat", 56)]
    assert g["color_formats"] == ["r8g8b8a8_unorm"] * 2
    assert check(tmp_path, "s/p.toml") == {"g": "ok"}


ROLES_FILE = """
[layouts.global]
bindings = [
  { binding = 0, type = "uniform_buffer", stages = ["all"] },
  { binding = 1, type = "storage_buffer", stages = ["all"] },
  { binding = 2, type = "storage_buffer", stages = ["all"] },
]

[layouts.attachments]      # set 2: the render targets a pass samples
bindings = [
  { binding = 0, type = "combined_image_sampler", count = 16, stages = ["all"] },
  { binding = 1, type = "combined_image_sampler", count = 16, stages = ["all"] },
]

[layouts.bindless]         # set 1
bindings = [
  { binding = 0, type = "combined_image_sampler", count = 4096, stages = ["all"], flags = ["partially_bound"] },
  { binding = 1, type = "combined_image_sampler", count = 256, stages = ["all"], flags = ["partially_bound"] },
]

[[graphics]]
name = "post"
vertex = "fullscreen.vert"
fragment = "tonemapping.frag"
layouts = ["global", "bindless", "attachments"]
color_formats = ["b8g8r8a8_srgb"]
"""


def test_init_reuses_a_layout_only_at_the_set_number_the_file_gives_it(project: Path) -> None:
    """A layout of the file has a role, its set number across the file's
    pipelines: skybox's set 1 (bindless) is never given the set-2 layout of
    render targets, however well its shape fits."""
    (project / S / "roles.toml").write_text(ROLES_FILE)
    init(project, "--graphics", "sky", "--vertex", f"{S}/skybox.vert", "--fragment", f"{S}/skybox.frag",
         "--output-file", f"{S}/roles.toml")
    doc = tomllib.loads((project / S / "roles.toml").read_text())
    sky = next(p for p in doc["graphics"] if p["name"] == "sky")
    assert sky["layouts"] == ["global", "bindless"], sky
    assert check(project, f"{S}/roles.toml", "--only", "sky") == {"sky": "ok"}
