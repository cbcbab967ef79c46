"""`reflect`: the JSON document against spirv-cross's own reflection of the
corpus, and its fields on a small tree whose answers are known."""
from __future__ import annotations

import json
import math
import shutil
import subprocess
import time
from pathlib import Path
from typing import Any

import pytest

from support import CORPUS, cli, write

# spirv-cross resource list -> descriptor type, as Vulkan (and our TOML) names them
CROSS_TYPES = {"ubos": "uniform_buffer", "ssbos": "storage_buffer", "textures": "combined_image_sampler",
               "separate_images": "sampled_image", "separate_samplers": "sampler", "images": "storage_image",
               "acceleration_structures": "acceleration_structure", "subpass_inputs": "input_attachment"}


def cross_bindings(spv: Path) -> set[tuple[int, int, str, int]]:
    """(set, binding, descriptor type, count) of every resource spirv-cross reports."""
    data = json.loads(subprocess.run(["spirv-cross", str(spv), "--reflect"], check=True, capture_output=True).stdout)
    out = set()
    for key, vk in CROSS_TYPES.items():
        for r in data.get(key, []):
            if r.get("type", "").endswith("Buffer") and key in ("textures", "separate_images"):
                vk = "uniform_texel_buffer"
            elif r.get("type", "").endswith("Buffer") and key == "images":
                vk = "storage_texel_buffer"
            arr = r.get("array") or [1]
            out.add((r["set"], r["binding"], vk, math.prod(arr)))
    return out


@pytest.mark.xdist_group("corpus")
def test_corpus_matches_spirv_cross(corpus_release: tuple[Path, dict[str, Any]]) -> None:
    # the module an engine loads (release, the shared corpus build) and the
    # binding-preserving one (debug), built by `build`
    tmp_path = corpus_release[0]
    cli("build", str(CORPUS), "-o", "dbg", "--profile", "debug", "--cache-dir", "c", "-q",
        cwd=tmp_path, check_rc=1)
    p = cli("reflect", str(CORPUS), "--json", "--cache-dir", "c", "-o", "rel", real=True, cwd=tmp_path, check_rc=1)
    doc = json.loads(p.stdout)
    assert doc["format"] == 1
    assert len(doc["shaders"]) == 345
    assert {e["source"].split("saschawillems-vulkan-glsl/", 1)[1] for e in doc["errors"]} == {
        "descriptorheapuntyped/cube.frag", "descriptorheapuntyped/cube.vert"}
    declared_only = 0
    for s in doc["shaders"]:
        rel = Path(s["output"]).relative_to("rel")
        mine = {(b["set"], b["binding"], b["type"], b["count"]) for b in s["bindings"]}
        assert mine == cross_bindings(tmp_path / "dbg" / rel), s["source"]
        used = {(b["set"], b["binding"], b["type"], b["count"]) for b in s["bindings"] if b["used"]}
        assert used == cross_bindings(tmp_path / "rel" / rel), s["source"]
        declared_only += len(mine - used)
    assert declared_only == 20
    bloom = next(s for s in doc["shaders"] if s["source"].endswith("bloom/colorpass.frag"))
    assert [(b["set"], b["binding"], b["name"], b["used"]) for b in bloom["bindings"]] == [
        (0, 1, "colorMap", False)]


FRAG = """#version 460
#extension GL_EXT_nonuniform_qualifier : require
layout(set = 0, binding = 0) uniform Globals { vec4 tint; } globals;
layout(set = 0, binding = 1) uniform sampler2D unused_tex;
layout(set = 1, binding = 3) buffer Items { float x[]; } items;
layout(set = 2, binding = 0) uniform sampler2D bindless[];
layout(push_constant) uniform Push { mat4 model; uint index; } pc;
layout(constant_id = 7) const int MODE = 3;
layout(location = 0) in vec2 uv;
layout(location = 0) out vec4 color;
layout(location = 1) out uvec2 ids;
void main() {
  color = globals.tint * float(MODE) + texture(bindless[nonuniformEXT(pc.index)], uv);
  ids = uvec2(items.x.length());
}
"""
VERT = """#version 460
layout(location = 0) in vec3 position;
layout(location = 1) in ivec2 bone;
layout(location = 0) out vec2 uv;
void main() { uv = vec2(bone); gl_Position = vec4(position, 1.0); }
"""
COMP = """#version 460
layout(local_size_x = 8, local_size_y_id = 2) in;
layout(set = 0, binding = 0, r8) uniform image2D img;  // r8: an extended format
void main() { imageStore(img, ivec2(gl_GlobalInvocationID.xy), vec4(1.0)); }
"""


def small_tree(root: Path) -> Path:
    return write(root, {"src/a.frag": FRAG, "src/a.vert": VERT, "src/c.comp": COMP})


def test_fields_of_a_small_tree(tmp_path: Path) -> None:
    small_tree(tmp_path)
    doc = json.loads(cli("reflect", "src", "--json", cwd=tmp_path, check_rc=0).stdout)
    shaders = {s["source"]: s for s in doc["shaders"]}
    assert list(shaders) == ["src/a.frag", "src/a.vert", "src/c.comp"]
    frag = shaders["src/a.frag"]
    assert frag["stage"] == "fragment" and frag["entry_point"] == "main" and frag["output"] == "build/shaders/a.frag.spv"
    assert [(b["set"], b["binding"], b["type"], b["count"], b["runtime_array"], b["name"], b["used"])
            for b in frag["bindings"]] == [
        (0, 0, "uniform_buffer", 1, False, "Globals", True),
        (0, 1, "combined_image_sampler", 1, False, "unused_tex", False),
        (1, 3, "storage_buffer", 1, False, "Items", True),
        (2, 0, "combined_image_sampler", 0, True, "bindless", True)]
    assert frag["push_constants"] == {"name": "pc", "size": 68, "used_ranges": [[64, 68]], "members": [   # the fragment stage reads only pc.index
        {"name": "model", "type": "mat4", "array": [], "offset": 0, "size": 64},
        {"name": "index", "type": "uint", "array": [], "offset": 64, "size": 4}]}
    assert frag["specialization"] == [{"id": 7, "name": "MODE", "type": "int", "default": 3}]
    assert frag["outputs"] == [{"location": 0, "name": "color", "type": "vec4", "array": [], "format_class": "float"},
                               {"location": 1, "name": "ids", "type": "uvec2", "array": [], "format_class": "uint"}]
    assert "v12.runtimeDescriptorArray" in frag["features"]["features"]
    vert = shaders["src/a.vert"]
    assert vert["inputs"] == [{"location": 0, "name": "position", "type": "vec3", "array": [], "format": "r32g32b32_sfloat"},
                              {"location": 1, "name": "bone", "type": "ivec2", "array": [], "format": "r32g32_sint"}]
    comp = shaders["src/c.comp"]
    assert comp["workgroup"] == {"size": [8, None, 1], "spec_ids": [None, 2, None]}
    # local_size_y_id at SPIR-V 1.6 is OpExecutionModeId LocalSizeId, which needs maintenance4
    assert comp["features"]["features"] == ["core.shaderStorageImageExtendedFormats", "v13.maintenance4"]


def test_stable_under_reordering_and_output_file(tmp_path: Path) -> None:
    small_tree(tmp_path)
    a = cli("reflect", "src/c.comp", "src/a.frag", "src/a.vert", "--json", cwd=tmp_path, check_rc=0).stdout
    b = cli("reflect", "src/a.vert", "src/a.frag", "src/c.comp", "--json", cwd=tmp_path, check_rc=0).stdout
    assert a == b
    p = cli("reflect", "src", "--output-file", "out/refl.json", "-o", "spv", cwd=tmp_path, check_rc=0)
    # the document goes to the file only; stdout stays empty, the count line is on stderr
    assert p.stdout == ""
    assert p.stderr.splitlines()[-1] == "3 reflected, 0 failed -> out/refl.json"
    doc = json.loads((tmp_path / "out" / "refl.json").read_text())
    assert [s["output"] for s in doc["shaders"]] == ["spv/a.frag.spv", "spv/a.vert.spv", "spv/c.comp.spv"]
    assert not (tmp_path / "spv").exists()    # reflect writes no SPIR-V


def test_failed_shader_named_with_its_line(tmp_path: Path) -> None:
    small_tree(tmp_path)
    (tmp_path / "src" / "bad.frag").write_text("#version 460\nvoid main() {\n  nope();\n}\n")
    p = cli("reflect", "src", "--json", cwd=tmp_path, check_rc=1)
    doc = json.loads(p.stdout)
    assert len(doc["shaders"]) == 3
    assert [(e["source"], e["diagnostics"][0]["file"], e["diagnostics"][0]["line"]) for e in doc["errors"]] == [
        ("src/bad.frag", "src/bad.frag", 3)]
    assert "src/bad.frag:3: error:" in p.stderr


def test_ray_interfaces_of_the_bundled_closest_hit(project: Path) -> None:
    doc = json.loads(cli("reflect", "shaders/rt", "-I", "shaders", "--json", cwd=project, check_rc=0).stdout)
    shaders = {s["source"]: s for s in doc["shaders"]}
    # PathPayload: four vec3 and two uint; the shadow ray's payload: one uint; barycentrics: vec2
    assert shaders["shaders/rt/closesthit.rchit"]["ray_interfaces"] == [
        {"kind": "hit_attribute", "size": 8}, {"kind": "incoming_ray_payload", "size": 56},
        {"kind": "ray_payload", "size": 4}]
    assert shaders["shaders/rt/raygen.rgen"]["ray_interfaces"] == [{"kind": "ray_payload", "size": 56}]
    assert "rtp.rayTracingPipeline" in shaders["shaders/rt/raygen.rgen"]["features"]["features"]
    assert shaders["shaders/rt/raygen.rgen"]["bindings"][3] == {
        "set": 0, "binding": 3, "type": "acceleration_structure", "count": 1, "runtime_array": False,
        "name": "tlas", "stages": ["raygen"], "used": True}


def test_warm_run_is_served_by_the_index_and_never_stale(tmp_path: Path) -> None:
    write(tmp_path, {"src/common.glsl": "layout(set = 0, binding = 0) uniform U { vec4 c; } u;\n",
                     "src/a.frag": '#version 460\n#include "common.glsl"\nlayout(location = 0) out vec4 o;\n'
                                   "void main() { o = u.c; }\n"})
    time.sleep(2.1)     # older than the build index's racy window, so their stats can be trusted
    first = cli("reflect", "src", "--json", "--cache-dir", "c", cwd=tmp_path, check_rc=0).stdout
    for d in (tmp_path / "c").iterdir():          # the compile cache's entries
        if len(d.name) == 2:
            shutil.rmtree(d)
    again = cli("reflect", "src", "--json", "--cache-dir", "c", cwd=tmp_path, check_rc=0).stdout
    assert again == first
    assert not [d for d in (tmp_path / "c").iterdir() if len(d.name) == 2]   # nothing compiled or looked up
    # a header edit is seen at once, whatever its timestamps
    (tmp_path / "src" / "common.glsl").write_text(
        "layout(set = 0, binding = 0) uniform U { vec4 c; } u;\nlayout(set = 3, binding = 1) uniform sampler2D t;\n")
    doc = json.loads(cli("reflect", "src", "--json", "--cache-dir", "c", cwd=tmp_path, check_rc=0).stdout)
    assert [(b["set"], b["binding"], b["used"]) for b in doc["shaders"][0]["bindings"]] == [(0, 0, True), (3, 1, False)]


def test_scene_output_is_the_file_build_writes(tmp_path: Path) -> None:
    """A variant that `build --scene` maps to an identical one (manifest
    `same_as`) is reported with the output build writes for it."""
    write(tmp_path, {"src/c.comp": "#version 450\nlayout(local_size_x = 1) in;\n"
                                   "layout(set = 0, binding = 0) buffer B { float x[]; } b;\n"
                                   "void main() { b.x[0] = float(REAL); }\n",
                     "src/scene.toml":
                     '[layouts.l]\nbindings = [{ binding = 0, type = "storage_buffer", stages = ["compute"] }]\n'
                     + "".join(f'[[compute]]\nname = "p{i}"\nshader = {{ path = "c.comp", defines = {{ '
                               f'DEAD = {d}, REAL = {r} }} }}\nlayouts = ["l"]\n'
                               for i, (d, r) in enumerate([(0, 1), (1, 1), (0, 2)]))})
    args = ("--scene", "src/scene.toml", "-o", "out", "--cache-dir", "c")
    cold = cli("reflect", *args, "--json", cwd=tmp_path, check_rc=0).stdout
    warm = cli("reflect", *args, "--json", cwd=tmp_path, check_rc=0).stdout   # served by the index
    assert warm == cold
    outputs = {tuple(sorted(s["defines"].items())): s["output"] for s in json.loads(cold)["shaders"]}
    assert outputs == {(("DEAD", "0"), ("REAL", "1")): "out/c.comp.DEAD-0.REAL-1.spv",
                       (("DEAD", "1"), ("REAL", "1")): "out/c.comp.DEAD-0.REAL-1.spv",
                       (("DEAD", "0"), ("REAL", "2")): "out/c.comp.DEAD-0.REAL-2.spv"}
    cli("build", *args, cwd=tmp_path, check_rc=0)
    assert sorted(str(p.relative_to(tmp_path)) for p in (tmp_path / "out").glob("*.spv")) == sorted(
        set(outputs.values()))


MESH = """#version 460
#extension GL_EXT_mesh_shader : require
layout(local_size_x = 32) in;
layout(triangles, max_vertices = 3, max_primitives = 1) out;
void main() {
  SetMeshOutputsEXT(3, 1);
  gl_MeshVerticesEXT[gl_LocalInvocationIndex % 3].gl_Position = vec4(0.0);
  gl_PrimitiveTriangleIndicesEXT[0] = uvec3(0, 1, 2);
}
"""
TASK = """#version 460
#extension GL_EXT_mesh_shader : require
layout(local_size_x_id = 3, local_size_y = 2) in;
void main() { EmitMeshTasksEXT(1, 1, 1); }
"""


def test_workgroup_of_mesh_and_task_shaders(tmp_path: Path) -> None:
    write(tmp_path, {"src/m.mesh": MESH, "src/t.task": TASK})
    # vulkan1.3: OpExecutionModeId LocalSizeId; vulkan1.2: OpExecutionMode LocalSize with literals
    for env in ("vulkan1.3", "vulkan1.2"):
        doc = json.loads(cli("reflect", "src", "--json", "--target-env", env, cwd=tmp_path, check_rc=0).stdout)
        wg = {s["stage"]: s["workgroup"] for s in doc["shaders"]}
        assert wg == {"mesh": {"size": [32, 1, 1], "spec_ids": [None, None, None]},
                      "task": {"size": [None, 2, 1], "spec_ids": [3, None, None]}}, env


ARRAYS_VERT = """#version 460
#extension GL_EXT_buffer_reference : require
layout(buffer_reference, std430) buffer Verts { vec4 p[]; };
struct Light { vec4 pos; vec4 color; };
layout(push_constant) uniform Push { vec4 frustum[6]; Light light; Verts verts; float w[2][3]; } pc;
layout(location = 0) in vec4 pos;
layout(location = 1) in vec2 uvs[2];
layout(location = 0) out VS_OUT { vec3 n; vec2 uv; } vs_out;
void main() {
  vs_out.n = pc.frustum[2].xyz + pc.light.pos.xyz + pc.verts.p[0].xyz;
  vs_out.uv = uvs[1] * pc.w[1][2];
  gl_Position = pos;
}
"""
ARRAYS_GEOM = """#version 460
layout(triangles) in;
layout(triangle_strip, max_vertices = 3) out;
layout(location = 0) in VS_OUT { vec3 n; vec2 uv; } gs_in[];
layout(location = 0) out vec3 n;
void main() { for (int i = 0; i < 3; i++) { n = gs_in[i].n; gl_Position = gl_in[i].gl_Position; EmitVertex(); } }
"""


def test_block_types_and_array_sizes(tmp_path: Path) -> None:
    """Blocks and structs are named by their GLSL names, not spirv-cross's
    ids; arrays keep their sizes (GLSL order) and sizes count every element."""
    write(tmp_path, {"src/a.vert": ARRAYS_VERT, "src/a.geom": ARRAYS_GEOM})
    doc = json.loads(cli("reflect", "src", "--json", cwd=tmp_path, check_rc=0).stdout)
    shaders = {s["stage"]: s for s in doc["shaders"]}
    vert, geom = shaders["vertex"], shaders["geometry"]
    assert vert["push_constants"]["members"] == [
        {"name": "frustum", "type": "vec4", "array": [6], "offset": 0, "size": 96},
        {"name": "light", "type": "Light", "array": [], "offset": 96, "size": 32},
        {"name": "verts", "type": "Verts", "array": [], "offset": 128, "size": 8},    # a buffer_reference pointer
        {"name": "w", "type": "float", "array": [2, 3], "offset": 136, "size": 24}]
    assert vert["push_constants"]["size"] == 160
    assert vert["inputs"] == [
        {"location": 0, "name": "pos", "type": "vec4", "array": [], "format": "r32g32b32a32_sfloat"},
        {"location": 1, "name": "uvs", "type": "vec2", "array": [2], "format": "r32g32_sfloat"}]
    assert vert["outputs"] == [{"location": 0, "name": "VS_OUT", "type": "VS_OUT", "array": []}]
    assert geom["inputs"] == [{"location": 0, "name": "VS_OUT", "type": "VS_OUT", "array": [3]}]


def test_usage_errors_with_json_give_an_error_document(tmp_path: Path) -> None:
    """docs/reflect.md: exit 2 for usage errors, with --json an {"error"} on stdout."""
    for args, words in ((("--bogus",), "--bogus"), (("--target-env", "vulkan9"), "vulkan9")):
        p = cli("reflect", "--json", *args, cwd=tmp_path, check_rc=2)
        assert words in json.loads(p.stdout)["error"]
        assert "Error: " in p.stderr and words in p.stderr      # click's usage message stays on stderr
    p = cli("reflect", "--bogus", cwd=tmp_path, check_rc=2)
    assert p.stdout == ""                                       # no JSON unless asked for


def test_output_file_under_a_file(tmp_path: Path) -> None:
    small_tree(tmp_path)
    (tmp_path / "f").write_text("a file\n")
    p = cli("reflect", "src", "--output-file", "f/sub/refl.json", cwd=tmp_path, check_rc=2)
    assert "--output-file f/sub/refl.json: f is a file, not a folder" in p.stderr
    p = cli("reflect", "src", "--json", "--output-file", "f/refl.json", cwd=tmp_path, check_rc=2)
    assert json.loads(p.stdout) == {"error": "--output-file f/refl.json: f is a file, not a folder"}
    assert (tmp_path / "f").read_text() == "a file\n"
    long = "x" * 300 + ".json"     # a write that fails: its error is the document too
    p = cli("reflect", "src", "--json", "--output-file", long, cwd=tmp_path, check_rc=2)
    assert json.loads(p.stdout) == {"error": f"cannot write {long}: File name too long"}
    assert f"error: cannot write {long}: File name too long" in p.stderr
