"""Mesh, task, geometry and tessellation pipelines on lavapipe with the
validation layer: corpus samples described from their sources
(tests/data/pipeline_kinds/) and a matrix of planted mistakes
(tests/data/pipeline_mistakes/)."""
from __future__ import annotations

import json
import re
import shutil
import tomllib
from pathlib import Path

import pytest

from support import CORPUS, DATA, cli

KINDS = DATA / "pipeline_kinds"
MISTAKES = DATA / "pipeline_mistakes"
# corpus sample -> its pipelines' verdicts on lavapipe (which offers VK_EXT_mesh_shader with task shaders)
SAMPLES = {"meshshader": {"meshshader": "ok"}, "geometryshader": {"normal_debug": "ok"},
           "viewportarray": {"scene": "ok"}, "tessellation": {"pntriangles": "ok", "passthrough": "ok"},
           "displacement": {"displacement": "ok"}}


def verdicts(folder: Path, toml: str = "pipelines.toml", rc: int | None = None, force: bool = True) -> dict[str, dict]:
    """``pipelines TOML --json``'s results by name; with ``force``, nothing recorded is used or recorded."""
    p = cli("pipelines", toml, "--json", *(["--force"] if force else []), cwd=folder, check_rc=rc)
    return {r["name"]: r for r in json.loads(p.stdout)["pipelines"]}


def corpus_sample(tmp_path: Path, sample: str) -> Path:
    """The sample's shaders (a temporary copy: a pipelines file names shaders
    inside its own folder) with its description from tests/data beside them."""
    if not CORPUS.is_dir():
        pytest.skip(f"{CORPUS} is absent (the shared corpus is not checked out beside the repo)")
    folder = tmp_path / sample
    shutil.copytree(CORPUS / sample, folder)
    shutil.copy(KINDS / sample / "pipelines.toml", folder / "pipelines.toml")
    return folder


@pytest.mark.parametrize("sample", sorted(SAMPLES))
def test_corpus_sample_described_from_its_sources_is_ok(tmp_path: Path, sample: str) -> None:
    res = verdicts(corpus_sample(tmp_path, sample), rc=0)
    assert {n: r["status"] for n, r in res.items()} == SAMPLES[sample], res
    assert all(not r["messages"] for r in res.values()), res


def test_mesh_pipeline_enables_mesh_and_task_shaders(tmp_path: Path) -> None:
    folder = corpus_sample(tmp_path, "meshshader")
    p = cli("pipelines", "pipelines.toml", "--json", "--force", cwd=folder, check_rc=0)
    enabled = json.loads(p.stdout)["summary"]["enabled"]
    assert {"mesh.meshShader", "mesh.taskShader"} <= set(enabled["features"])
    assert "VK_EXT_mesh_shader" in enabled["extensions"]


CASES = sorted(p.name for p in MISTAKES.iterdir() if p.is_dir() and not p.name.startswith("_"))


@pytest.mark.parametrize("case", CASES)
def test_planted_mistake(tmp_path: Path, case: str) -> None:
    """tests/data/pipeline_mistakes/CASE: the verdict and the message of expect.toml."""
    expect = tomllib.loads((MISTAKES / case / "expect.toml").read_text())
    assert set(expect) <= {"verdict", "pipeline", "message", "warning"}, expect
    shutil.copytree(MISTAKES / "_shaders", tmp_path, dirs_exist_ok=True)
    shutil.copytree(MISTAKES / case, tmp_path, dirs_exist_ok=True)   # pipelines.toml, a case's own shaders
    verdict, name = expect["verdict"], expect["pipeline"]
    if verdict == "refused":
        err = cli("pipelines", "pipelines.toml", cwd=tmp_path, check_rc=2).stderr
        assert re.search(rf"pipelines\.toml:\d+: pipeline '{name}', key '\w+': ", err), err
        assert expect["message"] in err, err
        return
    res = verdicts(tmp_path, rc=0 if verdict == "ok" else 1)
    assert res[name]["status"] == verdict, res
    texts = [m["message"] for m in res[name]["messages"] if m["severity"] == "error"]
    if verdict == "ok":
        assert texts == [], res
        warnings = [m["message"] for m in res[name]["messages"] if m["severity"] == "warning"]
        assert warnings == ([expect["warning"]] if "warning" in expect else []), res
    else:
        assert any(t.endswith(expect["message"]) for t in texts), texts
        if verdict == "failed":   # known invalid: never given to the driver
            assert res[name]["driver_seconds"] == 0.0


# corpus sample -> `pipelines init` arguments for each pipeline of its description in tests/data
INIT = {
    "meshshader": {"meshshader": ("--task", "meshshader.task", "--mesh", "meshshader.mesh",
                                  "--fragment", "meshshader.frag")},
    "geometryshader": {"normal_debug": ("--vertex", "base.vert", "--geometry", "normaldebug.geom",
                                        "--fragment", "base.frag")},
    "viewportarray": {"scene": ("--vertex", "scene.vert", "--geometry", "multiview.geom", "--fragment", "scene.frag")},
    "tessellation": {n: ("--vertex", "base.vert", "--tess-control", f"{n}.tesc", "--tess-evaluation", f"{n}.tese",
                         "--fragment", "base.frag") for n in ("pntriangles", "passthrough")},
    "displacement": {"displacement": ("--vertex", "base.vert", "--tess-control", "displacement.tesc",
                                      "--tess-evaluation", "displacement.tese", "--fragment", "base.frag")},
}
STAGE_KEYS = ("task", "mesh", "vertex", "tess_control", "tess_evaluation", "geometry", "fragment")


@pytest.mark.parametrize("sample", sorted(INIT))
def test_init_writes_the_corpus_sample_as_described(tmp_path: Path, sample: str) -> None:
    """`pipelines init` on the sample's shaders: the stages, vertex input and
    patch size of the description written by hand, and ok on lavapipe."""
    folder = corpus_sample(tmp_path, sample)
    for name, args in INIT[sample].items():
        cli("pipelines", "init", "--graphics", name, *args, "--output-file", "init.toml", cwd=folder, check_rc=0)
    assert {n: r["status"] for n, r in verdicts(folder, "init.toml", rc=0).items()} == SAMPLES[sample]
    written = {p["name"]: p for p in tomllib.loads((folder / "init.toml").read_text())["graphics"]}
    hand = tomllib.loads((folder / "pipelines.toml").read_text())
    for p in hand["graphics"]:
        full = {**hand.get("templates", {}).get(p.get("extends", ""), {}), **p}
        got = written[p["name"]]
        assert {k: got.get(k) for k in STAGE_KEYS} == {k: full.get(k) for k in STAGE_KEYS}
        # (displacement's hand description sets the patch size by the command buffer instead)
        for key in ("vertex_bindings", "vertex_attributes", "patch_control_points"):
            if key in full:
                assert got.get(key) == full[key], (p["name"], key)


NIAGARA_HEADER = """// shared between the task and mesh shaders (a header in another folder, as a renderer's common/)
#define TASK_WGSIZE 32
#define MESH_WGSIZE 64
#define MESH_MAXVTX 64
#define MESH_MAXTRI 96
struct Meshlet { vec4 cone; uint vertexOffset; uint triangleOffset; uint vertexCount; uint triangleCount; };
struct MeshDraw { vec4 position_scale; uint meshletOffset; uint meshletCount; uint vertexOffset; uint pad; };
struct Vertex { float vx, vy, vz; uint nxyz; };
struct TaskPayload { uint drawId; uint meshletIndices[TASK_WGSIZE]; };
"""
NIAGARA_TASK = """#version 460
#extension GL_EXT_mesh_shader : require
#extension GL_GOOGLE_include_directive : require
#include "../common/mesh.h"
layout(local_size_x = TASK_WGSIZE) in;
layout(push_constant) uniform Globals { mat4 projection; uint drawCount; } globals;
layout(binding = 0) readonly buffer Draws { MeshDraw draws[]; };
layout(binding = 1) readonly buffer Meshlets { Meshlet meshlets[]; };
taskPayloadSharedEXT TaskPayload payload;
shared uint count;
void main() {
    uint drawId = min(gl_WorkGroupID.y, globals.drawCount - 1);
    uint mi = gl_GlobalInvocationID.x;
    if (gl_LocalInvocationIndex == 0) count = 0;
    barrier();
    if (mi < draws[drawId].meshletCount && meshlets[draws[drawId].meshletOffset + mi].cone.w > -1.0) {
        uint slot = atomicAdd(count, 1);
        payload.meshletIndices[slot] = mi;
    }
    payload.drawId = drawId;
    barrier();
    EmitMeshTasksEXT(count, 1, 1);
}
"""
NIAGARA_MESH = """#version 460
#extension GL_EXT_mesh_shader : require
#extension GL_GOOGLE_include_directive : require
#include "../common/mesh.h"
layout(local_size_x = MESH_WGSIZE) in;
layout(triangles, max_vertices = MESH_MAXVTX, max_primitives = MESH_MAXTRI) out;
layout(push_constant) uniform Globals { mat4 projection; uint drawCount; } globals;
layout(binding = 0) readonly buffer Draws { MeshDraw draws[]; };
layout(binding = 1) readonly buffer Meshlets { Meshlet meshlets[]; };
layout(binding = 2) readonly buffer MeshletData { uint meshletData[]; };
layout(binding = 3) readonly buffer Vertices { Vertex vertices[]; };
taskPayloadSharedEXT TaskPayload payload;
layout(location = 0) out vec4 color[];
void main() {
    MeshDraw draw = draws[payload.drawId];
    Meshlet m = meshlets[draw.meshletOffset + payload.meshletIndices[gl_WorkGroupID.x]];
    SetMeshOutputsEXT(m.vertexCount, m.triangleCount);
    uint i = gl_LocalInvocationIndex;
    if (i < m.vertexCount) {
        Vertex v = vertices[draw.vertexOffset + meshletData[m.vertexOffset + i]];
        gl_MeshVerticesEXT[i].gl_Position = globals.projection * vec4(v.vx, v.vy, v.vz, 1.0);
        color[i] = unpackUnorm4x8(v.nxyz);
    }
    for (uint t = i; t < m.triangleCount; t += MESH_WGSIZE) {
        uint packed = meshletData[m.triangleOffset + t];
        gl_PrimitiveTriangleIndicesEXT[t] = uvec3(packed & 0xff, (packed >> 8) & 0xff, (packed >> 16) & 0xff);
    }
}
"""
NIAGARA_FRAG = """#version 460
layout(location = 0) in vec4 color;
layout(location = 0) out vec4 outputColor;
void main() { outputColor = color; }
"""


def test_init_mesh_pipeline_of_a_renderer_with_its_own_layout(tmp_path: Path) -> None:
    """A mesh pipeline shaped like niagara's main pass: *.mesh.glsl naming,
    a header shared by the task and mesh shaders in another folder, a
    payload, storage buffers and push constants read by both."""
    from support import write

    write(tmp_path, {"src/common/mesh.h": NIAGARA_HEADER, "src/shaders/meshlet.task.glsl": NIAGARA_TASK,
                     "src/shaders/meshlet.mesh.glsl": NIAGARA_MESH, "src/shaders/mesh.frag.glsl": NIAGARA_FRAG})
    cli("pipelines", "init", "--graphics", "main", "--task", "src/shaders/meshlet.task.glsl",
        "--mesh", "src/shaders/meshlet.mesh.glsl", "--fragment", "src/shaders/mesh.frag.glsl",
        "--output-file", "src/pipelines.toml", cwd=tmp_path, check_rc=0)
    doc = tomllib.loads((tmp_path / "src" / "pipelines.toml").read_text())
    main = doc["graphics"][0]
    assert (main["task"], main["mesh"]) == ("shaders/meshlet.task.glsl", "shaders/meshlet.mesh.glsl")
    assert "vertex" not in main and "vertex_attributes" not in main
    # one range for the block both stages read: the projection (mesh), the draw count (task)
    assert main["push_constants"] == [{"stages": ["task", "mesh"], "offset": 0, "size": 68}]
    set0 = {b["binding"]: b["stages"] for b in doc["layouts"][main["layouts"][0]]["bindings"]}
    assert set0 == {0: ["task", "mesh"], 1: ["task", "mesh"], 2: ["mesh"], 3: ["mesh"]}
    res = verdicts(tmp_path, "src/pipelines.toml", rc=0)
    assert res["main"]["status"] == "ok", res


def test_a_cached_run_of_the_new_kinds_opens_no_device(tmp_path: Path) -> None:
    from pipelines_support import NO_DEVICE, fault_driver

    folder = corpus_sample(tmp_path, "tessellation")
    shutil.copytree(CORPUS / "meshshader", folder, dirs_exist_ok=True)
    mesh = (KINDS / "meshshader" / "pipelines.toml").read_text().replace("ubo", "mesh_ubo")   # one file, two layouts
    (folder / "pipelines.toml").write_text((folder / "pipelines.toml").read_text() + "\n" + mesh)
    first = {n: r["status"] for n, r in verdicts(folder, rc=0, force=False).items()}
    assert first == {"pntriangles": "ok", "passthrough": "ok", "meshshader": "ok"}
    p = fault_driver.run(NO_DEVICE, "pipelines", "pipelines.toml", "--json", cwd=folder, check_rc=0)
    doc = json.loads(p.stdout)
    assert {r["name"]: r["status"] for r in doc["pipelines"]} == {n: "cached" for n in first}
    assert doc["summary"]["device"] is None


def test_mesh_and_task_limits_come_from_their_execution_modes(tmp_path: Path) -> None:
    """niagara's shaders ask for 64 vertices, 96 primitives, workgroups of 64
    (mesh) and 32 (task) and a payload of 132 bytes: the device limits the
    pipeline needs, each checked against the device."""
    from support import write

    from himalaya_shaderc import CompileOptions, ShaderCompiler
    from himalaya_shaderc.pipelines.features import stage_limit_needs
    from himalaya_shaderc.pipelines.spirv import stage_limits

    write(tmp_path, {"common/mesh.h": NIAGARA_HEADER, "shaders/meshlet.task.glsl": NIAGARA_TASK,
                     "shaders/meshlet.mesh.glsl": NIAGARA_MESH})
    compiler = ShaderCompiler(CompileOptions(include_roots=(tmp_path,)))
    mesh, task = (stage_limits(compiler.compile_from_file(tmp_path / f"shaders/meshlet.{s}.glsl").spirv)
                  for s in ("mesh", "task"))
    assert stage_limit_needs("mesh", mesh) == {
        ("maxMeshOutputVertices", 64), ("maxMeshOutputPrimitives", 96), ("maxMeshWorkGroupInvocations", 64),
        ("maxMeshWorkGroupSize[0]", 64), ("maxMeshWorkGroupSize[1]", 1), ("maxMeshWorkGroupSize[2]", 1)}
    assert stage_limit_needs("task", task) == {
        ("maxTaskPayloadSize", 132), ("maxTaskWorkGroupInvocations", 32), ("maxTaskWorkGroupSize[0]", 32),
        ("maxTaskWorkGroupSize[1]", 1), ("maxTaskWorkGroupSize[2]", 1)}


def test_init_gives_a_geometry_shader_taking_lines_a_line_topology(tmp_path: Path) -> None:
    shutil.copytree(MISTAKES / "_shaders", tmp_path, dirs_exist_ok=True)
    shutil.copy(MISTAKES / "ok_geometry_lines" / "lines.geom", tmp_path)
    cli("pipelines", "init", "--graphics", "lines", "--vertex", "tri.vert", "--geometry", "lines.geom",
        "--fragment", "tri.frag", "--output-file", "init.toml", cwd=tmp_path, check_rc=0)
    text = (tmp_path / "init.toml").read_text()
    assert 'topology = "line_list"   # guess: lines.geom takes lines; or "line_strip"' in text.splitlines()
    assert verdicts(tmp_path, "init.toml", rc=0)["lines"]["status"] == "ok"
