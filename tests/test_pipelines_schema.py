"""What pipelines.toml can say for a real renderer: requires / skipped,
sample-count sets, templates, swapchain formats. On lavapipe with the
validation layer (CI installs both; nothing skips)."""
from __future__ import annotations

import json
import re
from pathlib import Path

from support import cli
from pipelines_support import NO_DEVICE, by_name, classic, project, edit, run_json  # noqa: F401  (classic, project: fixtures)


def append(project: Path, text: str) -> None:
    with (project / "shaders" / "pipelines.toml").open("a") as f:
        f.write("\n" + text)


LACKS = r"device 'llvmpipe[^']*' lacks "


def test_a_pipeline_whose_required_feature_is_missing_is_skipped(classic: Path) -> None:
    project = classic
    # lavapipe lacks storageInputOutput16; skybox does not use it, but says it exists only where it does
    edit(project, 'name = "skybox"', 'name = "skybox"\nrequires = ["storage_input_output16"]')
    doc = run_json(project, rc=0)
    res = by_name(doc)
    assert res["skybox"]["status"] == "skipped"
    assert len(res["skybox"]["messages"]) == 1
    assert re.fullmatch(LACKS + r"feature storageInputOutput16 \(VkPhysicalDeviceVulkan11Features\)",
                        res["skybox"]["messages"][0]["message"]), res["skybox"]
    assert doc["summary"]["skipped"] == 1 and doc["summary"]["ok"] == len(res) - 1
    text = cli("pipelines", "shaders/pipelines.toml", "--force", cwd=project, check_rc=0).stderr
    assert re.search(r"^skybox\s+graphics\s+skipped\s+\S+\s+" + LACKS + "feature storageInputOutput16", text, re.M), text
    # recorded: the next run does not open the device
    again = by_name(run_json(project, rc=0, faults=NO_DEVICE))
    assert again["skybox"]["status"] == "skipped" and again["skybox"]["messages"] == res["skybox"]["messages"]


def test_a_layout_requirement_skips_every_pipeline_using_it(classic: Path) -> None:
    project = classic
    edit(project, "[layouts.ibl]              # the IBL bake binds its own set 0\n",
         "[layouts.ibl]\nrequires = [\"storage_input_output16\"]\n")
    res = by_name(run_json(project, rc=0))
    assert {n: r["status"] for n, r in res.items() if r["status"] != "ok"} == {
        "ibl_irradiance": "skipped", "ibl_prefilter_specular": "skipped"}


def test_a_missing_feature_without_requires_is_still_unsupported(classic: Path) -> None:
    project = classic
    edit(project, 'name = "skybox"', 'name = "skybox"\nrequires = ["shader_int64"]\n'
         'dynamic_states = ["viewport", "scissor", "rasterization_stream"]')
    res = by_name(run_json(project, rc=1))["skybox"]
    assert res["status"] == "unsupported", res   # it requires shader_int64, which lavapipe has


def test_unknown_requirement_is_a_clear_error(classic: Path) -> None:
    project = classic
    edit(project, 'name = "skybox"', 'name = "skybox"\nrequires = ["ray_tracing_pipline"]')
    p = cli("pipelines", "shaders/pipelines.toml", real=True, cwd=project, check_rc=2)
    assert re.search(r"pipelines\.toml:\d+: pipeline 'skybox', key 'requires': unknown device feature "
                     r"'ray_tracing_pipline'; did you mean 'ray_tracing_pipeline'\?", p.stderr), p.stderr


def test_sample_count_set_expands_and_skips_counts_the_device_lacks(classic: Path) -> None:
    project = classic
    edit(project, 'name = "forward"', 'name = "forward"\nsamples = [1, 2, 4, 8]')
    doc = run_json(project, "--only", "forward", rc=0)   # the written name selects every count
    res = by_name(doc)
    assert list(res) == ["forward@1x", "forward@2x", "forward@4x", "forward@8x"]
    assert res["forward@1x"]["status"] == "ok" and res["forward@4x"]["status"] == "ok"   # lavapipe: 1 and 4
    for n in ("2", "8"):
        r = res[f"forward@{n}x"]
        assert r["status"] == "skipped", r
        assert [m["message"].split(" lacks ")[1] for m in r["messages"]] == [
            f"{n}x multisampling of color attachments", f"{n}x multisampling of depth attachments"], r
    assert doc["summary"]["skipped"] == 2
    assert by_name(run_json(project, "--only", "forward@4x", rc=0)) .keys() == {"forward@4x"}


def test_a_single_sample_count_the_device_lacks_is_unsupported(classic: Path) -> None:
    project = classic
    edit(project, 'name = "forward"', 'name = "forward"\nsamples = 8')
    assert by_name(run_json(project, "--only", "forward", rc=1))["forward"]["status"] == "unsupported"


TEMPLATE = '''
[templates.opaque]
vertex = "depth_prepass.vert"
layouts = ["global", "bindless"]
push_constants = [{ stages = ["vertex", "fragment"], offset = 0, size = 68 }]
vertex_bindings = [{ binding = 0, stride = 48 }]
vertex_attributes = [
  { location = 0, format = "r32g32b32_sfloat", offset = 0 },
  { location = 1, format = "r32g32b32_sfloat", offset = 12 },
  { location = 2, format = "r32g32b32a32_sfloat", offset = 24 },
  { location = 3, format = "r32g32_sfloat", offset = 40 },
]
color_formats = ["a2b10g10r10_unorm_pack32"]
depth_format = "d32_sfloat"
cull_mode = "back"

[[graphics]]
name = "prepass_from_template"
extends = "opaque"
fragment = { path = "depth_prepass.frag", defines = { ALPHA_MASK = 0 } }

[[graphics]]
name = "prepass_masked_from_template"
extends = "opaque"
fragment = { path = "depth_prepass.frag", defines = { ALPHA_MASK = 1 } }
cull_mode = "none"
'''


def test_template_keys_are_shared_and_a_pipeline_overrides_them(classic: Path) -> None:
    project = classic
    from himalaya_shaderc.pipelines import load_pipeline_file

    append(project, TEMPLATE)
    desc = load_pipeline_file(project / "shaders" / "pipelines.toml")
    plain, masked = desc.pipeline("prepass_from_template"), desc.pipeline("prepass_masked_from_template")
    assert plain.cull_mode == "back" and masked.cull_mode == "none"
    assert plain.vertex_attributes == masked.vertex_attributes and len(plain.vertex_attributes) == 4
    # the same pipelines as the hand-written ones
    assert masked.vertex_attributes == desc.pipeline("depth_prepass_masked").vertex_attributes
    res = by_name(run_json(project, "--only", "prepass_from_template", "--only", "prepass_masked_from_template", rc=0))
    assert {r["status"] for r in res.values()} == {"ok"}, res


def test_an_error_in_a_template_names_the_pipeline_and_the_template_line(classic: Path) -> None:
    project = classic
    append(project, TEMPLATE.replace('cull_mode = "back"', 'cull_mode = "bak"'))
    text = (project / "shaders" / "pipelines.toml").read_text().splitlines()
    tline = text.index("[templates.opaque]") + 1
    kline = text.index('cull_mode = "bak"') + 1
    p = cli("pipelines", "shaders/pipelines.toml", cwd=project, check_rc=2)
    assert f"pipelines.toml:{kline}: pipeline 'prepass_from_template' (from template 'opaque' at line {tline}), " \
           f"key 'cull_mode': unknown value 'bak'; did you mean 'back'?" in p.stderr, p.stderr


def test_unknown_template_is_a_clear_error(classic: Path) -> None:
    project = classic
    append(project, TEMPLATE.replace('extends = "opaque"', 'extends = "opaqe"', 1))
    p = cli("pipelines", "shaders/pipelines.toml", cwd=project, check_rc=2)
    assert re.search(r"pipeline 'prepass_from_template', key 'extends': unknown template 'opaqe'; "
                     r"did you mean 'opaque'\?", p.stderr), p.stderr


def test_swapchain_colour_format_gives_one_result_per_format(classic: Path) -> None:
    project = classic
    edit(project, 'color_formats = ["b8g8r8a8_srgb"]\ncull_mode = "none"', 'color_formats = ["swapchain"]\ncull_mode = "none"')
    res = by_name(run_json(project, "--only", "tonemapping", rc=0))
    assert list(res) == ["tonemapping@b8g8r8a8_unorm", "tonemapping@b8g8r8a8_srgb", "tonemapping@r8g8b8a8_unorm",
                         "tonemapping@r8g8b8a8_srgb", "tonemapping@a2b10g10r10_unorm_pack32"]
    assert {r["status"] for r in res.values()} == {"ok"}, res


def test_a_template_may_extend_a_template_and_errors_name_the_chain(classic: Path) -> None:
    from himalaya_shaderc.pipelines import load_pipeline_file

    project = classic
    chained = TEMPLATE.replace("[templates.opaque]\n", '[templates.opaque]\nextends = "base"\n').replace(
        'cull_mode = "back"\n', "") + '\n[templates.base]\ncull_mode = "front"\ntopology = "triangle_strip"\n'
    append(project, chained)
    desc = load_pipeline_file(project / "shaders" / "pipelines.toml")
    plain, masked = desc.pipeline("prepass_from_template"), desc.pipeline("prepass_masked_from_template")
    assert (plain.cull_mode, plain.topology) == ("front", "triangle_strip")   # from base, through opaque
    assert (masked.cull_mode, masked.topology) == ("none", "triangle_strip")  # its own key wins
    assert len(plain.vertex_attributes) == 4                                 # from opaque
    text = (project / "shaders" / "pipelines.toml").read_text()
    (project / "shaders" / "pipelines.toml").write_text(text.replace('topology = "triangle_strip"',
                                                                     'topology = "triangle_strp"'))
    lines = (project / "shaders" / "pipelines.toml").read_text().splitlines()
    bline = lines.index("[templates.base]") + 1
    p = cli("pipelines", "shaders/pipelines.toml", cwd=project, check_rc=2)
    assert f"pipelines.toml:{bline + 2}: pipeline 'prepass_from_template' (from template 'base' at line {bline}), " \
           f"key 'topology': unknown value 'triangle_strp'; did you mean 'triangle_strip'?" in p.stderr, p.stderr


def test_templates_extending_each_other_in_a_loop_is_an_error(classic: Path) -> None:
    project = classic
    append(project, '[templates.a]\nextends = "b"\ncull_mode = "none"\n\n[templates.b]\nextends = "a"\n')
    p = cli("pipelines", "shaders/pipelines.toml", cwd=project, check_rc=2)
    assert re.search(r"pipelines\.toml:\d+: templates extend each other in a loop: a -> b -> a", p.stderr), p.stderr


def test_expansions_require_what_they_were_expanded_for(classic: Path) -> None:
    from himalaya_shaderc.pipelines import load_pipeline_file

    project = classic
    edit(project, 'color_formats = ["b8g8r8a8_srgb"]\ncull_mode = "none"',
         'color_formats = ["swapchain"]\ncull_mode = "none"\nsamples = [1, 4]')
    desc = load_pipeline_file(project / "shaders" / "pipelines.toml")
    got = {p.name: (p.samples, p.color_formats, p.requires) for p in desc.pipelines if p.group == "tonemapping"}
    assert len(got) == 10
    assert got["tonemapping@1x@b8g8r8a8_srgb"] == (1, ("b8g8r8a8_srgb",), ("format:color:b8g8r8a8_srgb",))
    assert got["tonemapping@4x@a2b10g10r10_unorm_pack32"] == (
        4, ("a2b10g10r10_unorm_pack32",), ("samples:color:4", "format:color:a2b10g10r10_unorm_pack32"))


def test_the_package_public_names_import_on_first_use() -> None:
    import importlib
    import subprocess
    import sys

    pipelines = importlib.import_module("himalaya_shaderc.pipelines")
    for name in pipelines.__all__:
        assert getattr(pipelines, name).__name__ == name
    assert set(pipelines.__all__) <= set(dir(pipelines))
    # importing the package alone loads none of its modules
    code = ("import sys, himalaya_shaderc.pipelines; "
            "print(sorted(m for m in sys.modules if m.startswith('himalaya_shaderc.pipelines.')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def many_pipelines(root: Path, n: int) -> Path:
    """A pipelines file of ``n`` compute pipelines on one shader, each from a template."""
    (root / "k.comp").write_text("#version 450\nlayout(local_size_x = 1) in;\nvoid main() {}\n")
    tables = "".join(f'[[compute]]\nname = "k{i}"\nextends = "t"\n\n' for i in range(n))
    path = root / "pipelines.toml"
    path.write_text('[layouts.s]\nbindings = []\n\n[templates.t]\nshader = "k.comp"\nlayouts = ["s"]\n\n' + tables)
    return path


def test_reading_pipelines_takes_time_linear_in_their_count(tmp_path: Path) -> None:
    """Finding each pipeline's line must not scan the file once per
    pipeline: 8 times the pipelines take well under 64 times as long."""
    import time

    from himalaya_shaderc.pipelines import load_pipeline_file

    took = {}
    for n in (250, 2000):
        (tmp_path / str(n)).mkdir()
        path = many_pipelines(tmp_path / str(n), n)
        best = float("inf")
        for _ in range(2):
            start = time.perf_counter()
            desc = load_pipeline_file(path)
            best = min(best, time.perf_counter() - start)
        assert len(desc.pipelines) == n
        assert desc.pipelines[-1].line == 8 + 4 * (n - 1)      # each one's own header line
        took[n] = best
    assert took[2000] < 20 * took[250], took


def test_a_requires_gated_pipeline_with_a_static_error_is_skipped_where_the_device_lacks_it(classic: Path) -> None:
    """A device without what a pipeline requires skips it, as the renderer
    would never build it there, even when the description has an error."""
    project = classic
    edit(project, 'name = "path_tracing"', 'name = "path_tracing"\nrequires = ["storage_input_output16"]')
    edit(project, "max_recursion_depth = 2", "max_recursion_depth = 1")    # closest-hit's shadow ray: depth 2
    res = by_name(run_json(project, rc=0))["path_tracing"]
    assert res["status"] == "skipped", res
    assert [m["message"] for m in res["messages"] if m["severity"] != "error"] and all(
        re.fullmatch(LACKS + r"feature storageInputOutput16 \(VkPhysicalDeviceVulkan11Features\)", m["message"])
        for m in res["messages"]), res
    assert by_name(run_json(project, rc=0, faults=NO_DEVICE))["path_tracing"]["status"] == "skipped"
    # where the device has it, the static error fails the pipeline, and what the device has is known: no device
    edit(project, 'requires = ["storage_input_output16"]', 'requires = ["shader_int64"]')
    for faults in (None, NO_DEVICE):
        res = by_name(run_json(project, rc=1, faults=faults))["path_tracing"]
        assert res["status"] == "failed" and res["messages"][0]["key"] == "max_recursion_depth", res


def test_swapchain_formats_are_the_files_preference_list(classic: Path) -> None:
    """``swapchain_formats``: the formats the renderer picks from, in its order
    (the first the surface offers); any colour format may be listed."""
    project = classic
    edit(project, 'color_formats = ["b8g8r8a8_srgb"]\ncull_mode = "none"', 'color_formats = ["swapchain"]\ncull_mode = "none"')
    path = project / "shaders" / "pipelines.toml"
    path.write_text('swapchain_formats = ["b8g8r8a8_srgb", "a2r10g10b10_unorm_pack32", "r16g16b16a16_sfloat"]\n'
                    + path.read_text())
    res = by_name(run_json(project, "--only", "tonemapping", rc=0))
    assert list(res) == ["tonemapping@b8g8r8a8_srgb", "tonemapping@a2r10g10b10_unorm_pack32",
                         "tonemapping@r16g16b16a16_sfloat"], res
    assert {r["status"] for r in res.values()} == {"ok"}, res
    # a depth format cannot be presented: refused, naming the key and its line
    path.write_text(path.read_text().replace('"r16g16b16a16_sfloat"]\n', '"d32_sfloat"]\n', 1))
    p = cli("pipelines", "shaders/pipelines.toml", cwd=project, check_rc=2)
    assert "pipelines.toml:1: key 'swapchain_formats': 'd32_sfloat' is a depth/stencil format, not a colour format" \
        in p.stderr, p.stderr


def test_a_negative_requirement_limits_a_fallback_to_devices_without_the_feature(classic: Path) -> None:
    """``requires = ["!ray_tracing_pipeline"]``: the fallback a renderer builds
    only where ray tracing is absent. lavapipe has ray tracing and lacks
    storageInputOutput16; a negated requirement is probed, never enabled."""
    project = classic
    edit(project, 'name = "skybox"', 'name = "skybox"\nrequires = ["!ray_tracing_pipeline"]')
    edit(project, 'name = "tonemapping"', 'name = "tonemapping"\nrequires = ["!storage_input_output16"]')
    doc = run_json(project, "--only", "skybox", "--only", "tonemapping", rc=0)
    res = by_name(doc)
    assert res["skybox"]["status"] == "skipped", res["skybox"]
    assert [m["message"] for m in res["skybox"]["messages"]] == [
        f"device '{doc['summary']['device']['device_name']}' has feature rayTracingPipeline "
        "(VkPhysicalDeviceRayTracingPipelineFeaturesKHR): the pipeline is for devices without it"], res["skybox"]
    assert res["tonemapping"]["status"] == "ok", res["tonemapping"]
    enabled = doc["summary"]["enabled"]
    assert not [f for f in enabled["features"] if f.startswith("rtp.")], enabled
    assert "VK_KHR_ray_tracing_pipeline" not in enabled["extensions"], enabled
    again = by_name(run_json(project, "--only", "skybox", "--only", "tonemapping", rc=0, faults=NO_DEVICE))
    assert (again["skybox"]["status"], again["tonemapping"]["status"]) == ("skipped", "cached")


def test_the_description_names_its_target_vulkan_version(classic: Path) -> None:
    """``target_env`` at the top of the file: the Vulkan version the renderer
    targets, for every shader it builds; the command line still wins."""
    project = classic
    path = project / "shaders" / "pipelines.toml"
    path.write_text('target_env = "vulkan1.2"\n' + path.read_text())
    doc = run_json(project, "--only", "gtao", rc=0)
    assert doc["summary"]["target_env"] == "vulkan1.2"
    assert run_json(project, "--only", "gtao", "--target-env", "vulkan1.3", rc=0)["summary"]["target_env"] == "vulkan1.3"
    path.write_text(path.read_text().replace('target_env = "vulkan1.2"', 'target_env = "vulkan12"'))
    p = cli("pipelines", "shaders/pipelines.toml", cwd=project, check_rc=2)
    assert "pipelines.toml:1: key 'target_env': unknown value 'vulkan12'; did you mean 'vulkan1.2'?" in p.stderr, p.stderr


RENDERER_ENABLES = ("shader_int64", "shader_storage_image_extended_formats", "buffer_device_address",
                    "descriptor_binding_partially_bound", "descriptor_binding_sampled_image_update_after_bind",
                    "descriptor_binding_variable_descriptor_count", "runtime_descriptor_array",
                    "shader_sampled_image_array_non_uniform_indexing", "dynamic_rendering", "VK_KHR_push_descriptor",
                    "ray_tracing_pipeline", "acceleration_structure", "VK_KHR_ray_tracing_pipeline",
                    "VK_KHR_acceleration_structure", "VK_KHR_deferred_host_operations")


def test_a_pipeline_needing_what_the_renderer_never_enables_fails(classic: Path) -> None:
    """``enables``: the renderer's device features and extensions, declared
    once. A pipeline whose shaders need one it does not list fails, naming
    the name to add; without the key, whatever the SPIR-V asks is enabled."""
    project = classic
    path = project / "shaders" / "pipelines.toml"
    listed = ", ".join(f'"{n}"' for n in RENDERER_ENABLES)   # scalar_block_layout forgotten
    path.write_text(f"enables = [{listed}]\n" + path.read_text())
    res = by_name(run_json(project, "--only", "path_tracing", "--only", "forward", rc=1))
    assert res["forward"]["status"] == "ok", res["forward"]
    pt = res["path_tracing"]
    assert pt["status"] == "failed", pt
    m = next(m for m in pt["messages"] if m["severity"] == "error")
    assert m["message"] == ("the shaders need feature scalarBlockLayout (VkPhysicalDeviceVulkan12Features), which "
                            "the renderer does not enable: add \"scalar_block_layout\" to enables"), m
    assert (m["pipeline"], m["key"], m["line"]) == ("path_tracing", "enables", 1), m
    path.write_text(path.read_text().replace('enables = ["', 'enables = ["scalar_block_layout", "', 1))
    assert by_name(run_json(project, "--only", "path_tracing", rc=0))["path_tracing"]["status"] == "ok"
