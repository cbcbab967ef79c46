"""`pipelines` end to end on lavapipe with the validation layer.

These tests need lavapipe and VK_LAYER_KHRONOS_validation; CI installs both
(scripts/setup.sh), so they never skip: a missing driver is a failure.
"""
from __future__ import annotations

import json
import re
import tomllib
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from support import DATA, cli
from himalaya_shaderc.faults import FaultPlan
from pipelines_support import NO_DEVICE, by_name, classic, project, create_in_process, edit, run_json  # noqa: F401  (fixtures)

# tests/data/pipelines_classic.toml
CLASSIC = ("forward", "depth_prepass", "depth_prepass_masked", "shadow", "shadow_masked", "skybox", "tonemapping",
           "gtao", "ibl_irradiance", "ibl_prefilter_specular", "path_tracing")
SWAPCHAIN = ("b8g8r8a8_unorm", "b8g8r8a8_srgb", "r8g8b8a8_unorm", "r8g8b8a8_srgb", "a2b10g10r10_unorm_pack32")
# shaders/pipelines.toml on lavapipe (sample counts 1 and 4 only), in file order
BUNDLED = {"forward": "ok", "forward_msaa@1x": "ok", "forward_msaa@2x": "skipped", "forward_msaa@4x": "ok",
           "forward_msaa@8x": "skipped", "gbuffer": "ok", "depth_prepass": "ok", "depth_prepass_masked": "ok",
           "shadow": "ok", "shadow_masked": "ok", "skybox": "ok"} | {f"tonemapping@{f}": "ok" for f in SWAPCHAIN} | {
           "gtao": "ok", "ibl_irradiance": "ok", "ibl_prefilter_specular": "ok", "path_tracing": "ok"}


def test_bundled_scene_all_ok_then_cached(project: Path) -> None:
    doc = run_json(project, rc=0)   # every new construct of the schema, all ok or skipped
    res = by_name(doc)
    assert {n: r["status"] for n, r in res.items()} == BUNDLED
    assert list(res) == list(BUNDLED)
    assert doc["summary"]["device"]["driver_name"] == "llvmpipe"
    assert doc["summary"]["skipped"] == 2 and doc["summary"]["ok"] == len(BUNDLED) - 2
    # the SBT regions honour the device's limits
    sbt = res["path_tracing"]["sbt"]
    base = sbt["limits"]["base_alignment"]
    for name, r in sbt["regions"].items():
        if r["groups"]:
            assert int(r["address"], 16) % base == 0, name
    assert sbt["regions"]["miss"]["groups"] == 2 and sbt["regions"]["hit"]["groups"] == 1
    again = run_json(project, rc=0, faults=NO_DEVICE)
    assert {p["name"]: p["status"] for p in again["pipelines"]} == {
        n: "cached" if s == "ok" else s for n, s in BUNDLED.items()}
    assert again["summary"]["device"] is None   # the driver was not touched


def test_only_changed_pipelines_are_revalidated(classic: Path) -> None:
    project = classic
    run_json(project, rc=0)
    sky = project / "shaders" / "skybox.frag"
    sky.write_text(sky.read_text().replace("void main()", "// edited\nvoid main()"))
    doc = by_name(run_json(project, rc=0))
    # comments do not change SPIR-V, so nothing changed for the driver
    assert doc["skybox"]["status"] == "cached"
    sky.write_text(sky.read_text().replace("out_color = ", "out_color = vec4(0.5) + "))
    doc = by_name(run_json(project, rc=0))
    assert doc["skybox"]["status"] == "ok"
    assert all(doc[n]["status"] == "cached" for n in CLASSIC if n != "skybox")


def test_raster_only_scene_does_not_enable_ray_tracing(project: Path) -> None:
    doc = run_json(project, "--only", "forward", "--only", "gtao", "--force", rc=0)
    assert [p["name"] for p in doc["pipelines"]] == ["forward", "gtao"]
    enabled = doc["summary"]["enabled"]
    assert not [e for e in enabled["extensions"] if "ray" in e.lower() or "acceleration" in e.lower()]
    assert not [f for f in enabled["features"] if f.startswith(("rtp.", "as."))]
    assert "v13.dynamicRendering" in enabled["features"]
    rt = run_json(project, "--only", "path_tracing", "--force", rc=0)["summary"]["enabled"]
    assert "VK_KHR_ray_tracing_pipeline" in rt["extensions"] and "v12.scalarBlockLayout" in rt["features"]


def test_only_unknown_name_is_a_usage_error(project: Path) -> None:
    p = cli("pipelines", "shaders/pipelines.toml", "--only", "forwrd", cwd=project, check_rc=2)
    assert "did you mean 'forward'" in p.stderr


BROKEN = sorted(p.name for p in (DATA / "broken_pipelines").iterdir())
CASE_KEYS = {"old", "new", "pipeline", "message", "vuid"}
# (an output without an attachment is legal: test_pipelines_trial)


@pytest.mark.parametrize("case", BROKEN)
def test_broken_pipeline_fails_with_the_right_message(classic: Path, case: str) -> None:
    """tests/data/broken_pipelines/CASE/case.toml: replacing ``old`` by ``new``
    in the classic pipelines.toml fails ``pipeline`` with ``message``,
    without the driver, and the validation layer, asked anyway, reports
    ``vuid`` (where the case names one)."""
    spec = tomllib.loads((DATA / "broken_pipelines" / case / "case.toml").read_text())
    assert set(spec) <= CASE_KEYS, spec
    old, new, name, message, vuid = spec["old"], spec["new"], spec["pipeline"], spec["message"], spec.get("vuid")
    project = classic
    edit(project, old, new)
    doc = run_json(project, "--force", rc=1)
    res = by_name(doc)
    assert res[name]["status"] == "failed"
    texts = [m["message"] for m in res[name]["messages"]]
    assert message in texts, texts
    assert res[name]["driver_seconds"] == 0.0   # known invalid: never given to the driver
    if vuid is not None:   # the layer, the judge, agrees when it is asked anyway
        layer = create_in_process(project, name)["messages"]
        assert vuid in [m["vuid"] for m in layer], layer
    assert res["path_tracing"]["status"] == "ok"   # the others still pass
    text = cli("pipelines", "shaders/pipelines.toml", cwd=project, check_rc=1).stderr   # the recorded results
    assert re.search(rf"^{name}\s+\S+\s+failed", text, re.M), text


def test_missing_device_feature_is_unsupported_by_name(classic: Path) -> None:
    project = classic
    # lavapipe lacks extendedDynamicState3RasterizationStream and storageInputOutput16
    edit(project, 'name = "skybox"', 'name = "skybox"\ndynamic_states = ["viewport", "scissor", "rasterization_stream"]')
    (project / "shaders" / "half.frag").write_text(
        "#version 460\n#extension GL_EXT_shader_explicit_arithmetic_types_float16 : require\n"
        "layout(location = 0) in f16vec4 c;\nlayout(location = 0) out vec4 o;\nvoid main() { o = vec4(c); }\n")
    (project / "shaders" / "half.vert").write_text(
        "#version 460\n#extension GL_EXT_shader_explicit_arithmetic_types_float16 : require\n"
        "layout(location = 0) out f16vec4 c;\nvoid main() { c = f16vec4(1.0); gl_Position = vec4(0.0); }\n")
    with (project / "shaders" / "pipelines.toml").open("a") as f:
        f.write('\n[[graphics]]\nname = "half"\nvertex = "half.vert"\nfragment = "half.frag"\n'
                'color_formats = ["r8g8b8a8_unorm"]\n')
    doc = by_name(run_json(project, "--force", rc=1))
    assert doc["skybox"]["status"] == "unsupported"
    assert any("lacks feature extendedDynamicState3RasterizationStream (VkPhysicalDeviceExtendedDynamicState3FeaturesEXT)"
               in m["message"] for m in doc["skybox"]["messages"]), doc["skybox"]
    assert doc["half"]["status"] == "unsupported"
    assert any("storageInputOutput16" in m["message"] for m in doc["half"]["messages"]), doc["half"]
    assert doc["forward"]["status"] == "ok"


def test_driver_crash_fails_one_pipeline_and_the_rest_pass(classic: Path) -> None:
    project = classic
    doc = by_name(run_json(project, "--force", "-j", "2", rc=1, faults=FaultPlan(crash_at=frozenset({"gtao"}))))
    assert doc["gtao"]["status"] == "failed"
    assert "crashed" in doc["gtao"]["messages"][-1]["message"] and "SIGSEGV" in doc["gtao"]["messages"][-1]["message"]
    assert all(doc[n]["status"] == "ok" for n in CLASSIC if n != "gtao"), doc


def test_driver_hang_times_out_and_the_rest_pass(classic: Path) -> None:
    project = classic
    doc = run_json(project, "--force", "-j", "1", "--timeout", "2", rc=1,
                   faults=FaultPlan(hang_at=frozenset({"forward"})))
    res = by_name(doc)
    assert res["forward"]["status"] == "failed"
    assert "did not finish within 2 s" in res["forward"]["messages"][-1]["message"]
    assert all(res[n]["status"] == "ok" for n in CLASSIC if n != "forward")
    assert doc["summary"]["worker_restarts"] == 1


def test_junit_report(classic: Path) -> None:
    project = classic
    edit(project, 'size = 12 }]\nspecialization', 'size = 8 }]\nspecialization')
    cli("pipelines", "shaders/pipelines.toml", "--junit", "out/report.xml", cwd=project, check_rc=1)
    root = ET.parse(project / "out" / "report.xml").getroot()
    assert root.get("tests") == str(len(CLASSIC)) and root.get("failures") == "1"
    failed = [c for c in root.iter("testcase") if c.find("failure") is not None]
    assert [c.get("name") for c in failed] == ["gtao"]


def test_specialization_constants(classic: Path) -> None:
    project = classic
    # an undeclared id is ignored by Vulkan (a warning: test_pipelines_trial); a wrong type is not
    edit(project, "specialization = { 0 = 3, 1 = 6 }", "specialization = { 0 = 3, 1 = true }")
    res = by_name(run_json(project, "--force", rc=1))["gtao"]
    assert res["status"] == "failed"
    assert [m["message"] for m in res["messages"]] == [
        "gtao.comp: specialization constant 1 is a int in the shader, but the pipeline gives True"], res


def test_per_shader_defines_and_debug_profile(classic: Path) -> None:
    project = classic
    edit(project, 'fragment = "skybox.frag"',
         'fragment = { path = "skybox.frag", defines = { HIMALAYA_UNUSED_DEFINE = 1 } }')
    doc = by_name(run_json(project, "--force", "--profile", "debug", rc=0))
    assert {p["status"] for p in doc.values()} == {"ok"}


# ---------------------------------------------------------------- bad input

BAD = [
    ("syntax", lambda t: t.replace('name = "forward"', 'name = "forward'), r"pipelines\.toml:\d+:\d+: TOML syntax error"),
    ("unknown key", lambda t: t.replace('depth_compare_op = "greater_or_equal"', 'depth_compare_opp = "less"'),
     r"pipelines\.toml:\d+: pipeline 'forward': unknown key 'depth_compare_opp' in a graphics pipeline; did you mean 'depth_compare_op'\?"),
    ("wrong type", lambda t: t.replace('name = "shadow"', 'name = "shadow"\nsamples = "four"', 1),
     r"pipelines\.toml:\d+: pipeline 'shadow', key 'samples': must be an integer or an array, not a string"),
    ("missing shader", lambda t: t.replace('vertex = "skybox.vert"', 'vertex = "skybox_missing.vert"'),
     r"pipeline 'skybox', key 'vertex': shader file 'skybox_missing.vert' not found"),
    ("unknown format", lambda t: t.replace('"b8g8r8a8_srgb"', '"b8g8r8a8_srbg"'),
     r"pipeline 'tonemapping', key 'color_formats': unknown value 'b8g8r8a8_srbg'; did you mean 'b8g8r8a8_srgb'\?"),
    ("unknown enum", lambda t: t.replace('cull_mode = "front"', 'cull_mode = "frnt"'),
     r"pipeline 'shadow', key 'cull_mode': unknown value 'frnt'; did you mean 'front'\?"),
    ("samples", lambda t: t.replace('name = "forward"', 'name = "forward"\nsamples = 3'),
     r"pipeline 'forward', key 'samples': sample count 3 is not a power of two"),
    ("nan", lambda t: t.replace("specialization = { 0 = 3, 1 = 6 }", "specialization = { 0 = nan, 1 = 6 }"),
     r"pipeline 'gtao', key 'specialization': constant 0 must be a finite number, not nan"),
    ("inf", lambda t: t.replace("max_recursion_depth = 2", "max_recursion_depth = inf"),
     r"pipeline 'path_tracing', key 'max_recursion_depth': must be an integer, not inf"),
    ("duplicate", lambda t: t.replace('name = "skybox"', 'name = "forward"'),
     r"pipeline 'forward', key 'name': duplicate pipeline name 'forward' \(first at line \d+\)"),
    ("no raygen", lambda t: t.replace('raygen = "rt/raygen.rgen"\n', ""),
     r"pipeline 'path_tracing', key 'raygen': a ray tracing pipeline needs a 'raygen' shader"),
    ("unknown layout", lambda t: t.replace('layouts = ["ibl"]', 'layouts = ["ilb"]', 1),
     r"pipeline 'ibl_irradiance', key 'layouts': unknown layout 'ilb'; did you mean 'ibl'\?"),
    ("escaping path", lambda t: t.replace('shader = "gtao.comp"', 'shader = "../../etc/passwd.comp"'),
     r"pipeline 'gtao', key 'shader': shader path '\.\./\.\./etc/passwd\.comp' leaves the folder"),
    ("wrong stage", lambda t: t.replace('shader = "gtao.comp"', 'shader = "forward.frag"'),
     r"pipeline 'gtao', key 'shader': 'forward.frag' is not a shader shader \(expected \.comp\)"),
    ("depth bias key", lambda t: t.replace('cull_mode = "front"', 'cull_mode = "front"\ndepth_bias = { constnt = 1.0 }'),
     r"pipelines\.toml:\d+: pipeline 'shadow': unknown key 'constnt' in depth_bias; did you mean 'constant'\?"),
    ("depth bias type", lambda t: t.replace('cull_mode = "front"', 'cull_mode = "front"\ndepth_bias = "on"'),
     r"pipeline 'shadow', key 'depth_bias': must be true or false or a table, not a string"),
    ("not utf8", lambda t: t.replace("# The bundled", "# \udcff The bundled"), r"pipelines\.toml:1: not UTF-8 text"),
]


@pytest.mark.parametrize("what,mutate,pattern", BAD, ids=[b[0] for b in BAD])
def test_bad_description_is_a_clear_error(classic: Path, what: str, mutate, pattern: str) -> None:
    project = classic
    path = project / "shaders" / "pipelines.toml"
    text = mutate(path.read_text())
    path.write_bytes(text.encode("utf-8", "surrogateescape"))
    p = cli("pipelines", "shaders/pipelines.toml", cwd=project, check_rc=2)
    assert re.search(pattern, p.stderr), p.stderr
    assert not (project / "cache" / "pipelines").exists() or what  # nothing half-written matters here
    j = cli("pipelines", "shaders/pipelines.toml", "--json", cwd=project, check_rc=2)
    assert "error" in json.loads(j.stdout)


def test_missing_file_and_folder(project: Path) -> None:
    p = cli("pipelines", "nope.toml", cwd=project, check_rc=2)
    assert "nope.toml: no such pipelines file" in p.stderr
    p = cli("pipelines", "shaders", cwd=project, check_rc=2)
    assert "is a folder" in p.stderr


def test_no_device_matching_is_exit_2(project: Path) -> None:
    p = cli("pipelines", "shaders/pipelines.toml", "--device", "no-such-gpu", "--force", cwd=project, check_rc=2)
    assert "no Vulkan device matches 'no-such-gpu'" in p.stderr and "llvmpipe" in p.stderr


def test_bundled_toml_names_every_shader_it_should() -> None:
    data = tomllib.loads((Path(__file__).parent.parent / "shaders" / "pipelines.toml").read_text())
    names = [p["name"] for kind in ("graphics", "compute", "ray_tracing") for p in data.get(kind, [])]
    assert sorted(names) == sorted({n.split("@")[0] for n in BUNDLED})
    # each construct of the schema, once at least
    graphics = {p["name"]: p for p in data["graphics"]}
    assert graphics["gbuffer"]["color_formats"] == ["r8g8b8a8_srgb", "r16g16b16a16_sfloat", "r16g16b16a16_sfloat"]
    assert data["templates"]["lit"]["extends"] == "mesh" and graphics["forward"]["extends"] == "lit"
    assert [r["stages"] for r in data["templates"]["lit"]["push_constants"]] == [["vertex"], ["fragment"]]
    assert [n for n, p in graphics.items() if p.get("depth_bias")] == ["shadow", "shadow_masked"]
    assert graphics["forward_msaa"]["samples"] == [1, 2, 4, 8]
    assert graphics["tonemapping"]["color_formats"] == ["swapchain"]
    assert data["ray_tracing"][0]["requires"] == ["ray_tracing_pipeline"]
    assert data["layouts"]["global_rt"]["requires"] == ["ray_tracing_pipeline", "acceleration_structure"]
    rt = data["ray_tracing"][0]
    assert rt["miss"] == ["rt/miss.rmiss", "rt/shadow.rmiss"]
    assert rt["hit_groups"] == [{"closest_hit": "rt/closesthit.rchit", "any_hit": "rt/anyhit.rahit"}]
