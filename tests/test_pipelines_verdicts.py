"""Wrong verdicts found by describing a real renderer's pipelines: each test
here failed before its fix. Runs on lavapipe with the validation layer
(CI installs both; nothing skips)."""
from __future__ import annotations

import json
import re
from pathlib import Path

from support import cli
import faults as fault_driver
from himalaya_shaderc.faults import FaultPlan
from pipelines_support import NO_DEVICE, by_name, classic, project, create_in_process, edit, run_json  # noqa: F401  (fixtures)


FORWARD_PUSH = 'push_constants = [{ stages = ["vertex", "fragment"], offset = 0, size = 68 }]\nvertex_bindings'


def test_two_colour_attachments_of_one_format_are_accepted(classic: Path) -> None:
    project = classic
    edit(project, 'name = "forward"', 'name = "forward"\ncolor_formats = ["r16g16b16a16_sfloat", "r16g16b16a16_sfloat"]')
    edit(project, 'color_formats = ["r16g16b16a16_sfloat"]\ndepth_format = "d32_sfloat"\ndepth_compare_op',
         'depth_format = "d32_sfloat"\ndepth_compare_op')
    doc = by_name(run_json(project, "--only", "forward", rc=0))
    assert doc["forward"]["status"] == "ok", doc["forward"]


def test_per_stage_push_constant_ranges_cover_what_each_stage_uses(classic: Path) -> None:
    project = classic
    # forward.vert reads pc.model (bytes 0..64), forward.frag pc.material_index (64..68)
    edit(project, FORWARD_PUSH, 'push_constants = [{ stages = ["vertex"], offset = 0, size = 64 }, '
                                '{ stages = ["fragment"], offset = 64, size = 4 }]\nvertex_bindings')
    doc = by_name(run_json(project, "--only", "forward", rc=0))
    assert doc["forward"]["status"] == "ok", doc["forward"]


def test_push_constant_member_outside_its_stage_range_fails(classic: Path) -> None:
    project = classic
    # the fragment stage's material_index (64..68) is not in the fragment range
    edit(project, FORWARD_PUSH, 'push_constants = [{ stages = ["vertex"], offset = 0, size = 68 }, '
                                '{ stages = ["fragment"], offset = 0, size = 64 }]\nvertex_bindings')
    res = by_name(run_json(project, "--only", "forward", rc=1))["forward"]
    assert res["status"] == "failed"
    # one message per stage, giving the range to add
    assert [m["message"] for m in res["messages"] if m.get("key") == "push_constants"] == [
        "forward.frag: the fragment stage reads push constant member 1 at bytes 64..68, but the "
        "pipeline's push-constant ranges for fragment cover 0..64: add "
        '{ stages = ["fragment"], offset = 64, size = 4 }'], res
    # a debug build keeps the member's name
    res = by_name(run_json(project, "--only", "forward", "--profile", "debug", rc=1))["forward"]
    assert "forward.frag: the fragment stage reads push constant member 1 ('material_index') at bytes 64..68" in \
        res["messages"][0]["message"], res


def _bias_seen(project: Path, name: str, monkeypatch) -> dict:
    """The rasterization state's depth-bias fields the driver gets for ``name``."""
    from himalaya_shaderc.pipelines.vulkan import graphics

    seen: dict = {}
    real = graphics.timed_create

    def spy(call, fn, *args):
        rs = args[-1].pRasterizationState
        seen.update(enable=rs.depthBiasEnable, constant=rs.depthBiasConstantFactor,
                    slope=rs.depthBiasSlopeFactor, clamp=rs.depthBiasClamp)
        return real(call, fn, *args)

    monkeypatch.setattr(graphics, "timed_create", spy)
    res = create_in_process(project, name)
    assert [m for m in res["messages"] if m["severity"] == "error"] == []
    return seen


def test_depth_bias_is_enabled_only_where_asked(classic: Path, monkeypatch) -> None:
    project = classic
    # the default dynamic states make the bias values dynamic; enabling it is a separate choice
    assert _bias_seen(project, "shadow", monkeypatch)["enable"] == 0
    edit(project, 'cull_mode = "front"', 'cull_mode = "front"\ndepth_bias = { constant = 1.25, slope = 1.75 }')
    seen = _bias_seen(project, "shadow", monkeypatch)
    assert seen == {"enable": 1, "constant": 1.25, "slope": 1.75, "clamp": 0.0}


def test_depth_bias_enable_can_be_dynamic(classic: Path) -> None:
    project = classic
    edit(project, 'cull_mode = "front"', 'cull_mode = "front"\ndepth_bias = true\n'
         'dynamic_states = ["viewport", "scissor", "depth_bias", "depth_bias_enable"]')
    doc = by_name(run_json(project, "--only", "shadow", rc=0))
    assert doc["shadow"]["status"] == "ok", doc["shadow"]


def test_ray_recursion_depth_must_cover_the_closest_hit_shadow_ray(classic: Path) -> None:
    project = classic
    # raygen traces (depth 1); closesthit.rchit traces a shadow ray (depth 2)
    edit(project, "max_recursion_depth = 2", "max_recursion_depth = 1")
    res = by_name(run_json(project, "--only", "path_tracing", rc=1))["path_tracing"]
    assert res["status"] == "failed"
    assert res["messages"][0]["message"] == (
        "rt/closesthit.rchit calls traceRayEXT at recursion depth 2 (rt/raygen.rgen -> rt/closesthit.rchit), but "
        "max_recursion_depth is 1: the pipeline needs max_recursion_depth = 2"), res


def test_ray_recursion_depth_zero_fails_on_the_raygen_trace(classic: Path) -> None:
    project = classic
    edit(project, "max_recursion_depth = 2", "max_recursion_depth = 0")
    res = by_name(run_json(project, "--only", "path_tracing", rc=1))["path_tracing"]
    # the failing call is raygen's own; the deepest chain explains the depth needed
    assert res["messages"][0]["message"] == (
        "rt/raygen.rgen calls traceRayEXT at recursion depth 1, but max_recursion_depth is 0: the pipeline needs "
        "max_recursion_depth = 2 (rt/raygen.rgen -> rt/closesthit.rchit)"), res


def test_ray_recursion_deeper_than_the_device_allows_is_unsupported(classic: Path) -> None:
    project = classic
    edit(project, "max_recursion_depth = 2", "max_recursion_depth = 32")   # lavapipe: maxRayRecursionDepth 31
    res = by_name(run_json(project, "--only", "path_tracing", rc=1))["path_tracing"]
    assert res["status"] == "unsupported"
    assert len(res["messages"]) == 1, res
    assert re.fullmatch(r"device 'llvmpipe[^']*' lacks ray recursion depth 32 \(maxRayRecursionDepth\)",
                        res["messages"][0]["message"]), res


def test_ray_recursion_counts_callables_and_stops_at_cycles() -> None:
    from himalaya_shaderc.pipelines.interface import ray_recursion
    from himalaya_shaderc.pipelines.reflect import Reflection
    from himalaya_shaderc.pipelines.model import HitGroup, RTPipelineDesc, ShaderRef
    from himalaya_shaderc.pipelines.spirv import ShaderCall
    from himalaya_shaderc.stages import ShaderStage

    def ref(rel: str, stage: ShaderStage) -> ShaderRef:
        return ShaderRef(Path("/x") / rel, rel, stage)

    def refl(*calls: ShaderCall) -> Reflection:
        return Reflection("", (), (), (), (), (), (), (), calls=calls)

    rgen, miss, chit, call = (ref("a.rgen", ShaderStage.RAYGEN), ref("m.rmiss", ShaderStage.MISS),
                              ref("h.rchit", ShaderStage.CLOSEST_HIT), ref("c.rcall", ShaderStage.CALLABLE))
    p = RTPipelineDesc("rt", "ray_tracing", (), (), None, rgen, (miss,), (HitGroup(chit),), (call,), 1)
    r = {rgen.variant: refl(ShaderCall("callable", callable_index=0)),
         call.variant: refl(ShaderCall("trace", ray_flags=0)),        # reaches h.rchit and m.rmiss
         chit.variant: refl(ShaderCall("trace", ray_flags=0)),        # traces again: a cycle through itself
         miss.variant: refl()}
    need, chain = ray_recursion(p, r)
    assert need == 3 and [s.rel for s, _ in chain] == ["a.rgen", "c.rcall", "h.rchit"]
    # a shadow ray that skips closest-hit shaders and names its miss shader reaches only that one
    r[call.variant] = refl(ShaderCall("trace", ray_flags=0x8, miss_index=0))
    assert ray_recursion(p, r)[0] == 2


def test_pipeline_failing_the_static_check_is_not_created(classic: Path) -> None:
    project = classic
    # set 2 missing: the driver would be given invalid usage (lavapipe has crashed on it); the crash hook
    # makes the worker die if gtao ever reaches it
    edit(project, 'shader = "gtao.comp"\nlayouts = ["global", "bindless", "render_targets"]',
         'shader = "gtao.comp"\nlayouts = ["global", "bindless"]')
    doc = run_json(project, "-j", "1", rc=1, faults=FaultPlan(crash_at=frozenset({"gtao"})))
    res = by_name(doc)["gtao"]
    assert res["status"] == "failed"
    assert {(m["vuid"], m["pipeline"], m["key"]) for m in res["messages"]} == {("", "gtao", "layouts")}, res
    assert res["messages"][0]["message"].startswith(
        "gtao.comp: set 2 binding 0: the shader uses a combined_image_sampler, but the pipeline declares only 2 "
        "set(s)"), res
    assert res["driver_seconds"] == 0.0
    assert doc["summary"]["worker_restarts"] == 0
    assert doc["summary"]["failed"] == 1 and doc["summary"]["ok"] == len(doc["pipelines"]) - 1




def test_unsupported_results_are_recorded_and_a_cached_run_never_opens_the_device(classic: Path) -> None:
    project = classic
    # lavapipe lacks extendedDynamicState3RasterizationStream
    edit(project, 'name = "skybox"', 'name = "skybox"\ndynamic_states = ["viewport", "scissor", "rasterization_stream"]')
    first = run_json(project, rc=1)
    assert by_name(first)["skybox"]["status"] == "unsupported"
    again = run_json(project, rc=1, faults=NO_DEVICE)
    res = by_name(again)
    assert res["skybox"]["status"] == "unsupported"
    assert res["skybox"]["messages"] == by_name(first)["skybox"]["messages"]
    assert {r["status"] for n, r in res.items() if n != "skybox"} == {"cached"}
    summary = again["summary"]
    assert summary["device"] is None and summary["enabled"] is None
    assert summary["driver_seconds"] == 0.0   # this run's driver time, not the first run's
    assert summary["unsupported"] == 1 and summary["cached"] == len(res) - 1


def test_the_no_device_hook_fails_a_run_that_opens_the_device(classic: Path) -> None:
    project = classic
    p = fault_driver.run(NO_DEVICE, "pipelines", "shaders/pipelines.toml", "--only", "gtao", cwd=project, check_rc=2)
    assert "fault plan: a worker process was started" in p.stderr


def test_interface_messages_never_name_spirv_cross_ids(tmp_path: Path) -> None:
    """A block's type is its GLSL name; in a stripped module (the release
    profile) it has none left, and spirv-cross's id (_11) means nothing."""
    from support import write

    write(tmp_path, {"s/a.vert": "#version 460\nvoid main() { gl_Position = vec4(0.0); }\n",
                     "s/a.frag": "#version 460\nlayout(location = 0) in VS_OUT { vec2 uv; } fs_in;\n"
                                 "layout(location = 0) out vec4 o;\nvoid main() { o = vec4(fs_in.uv, 0, 1); }\n",
                     "s/p.toml": '[[graphics]]\nname = "g"\nvertex = "a.vert"\nfragment = "a.frag"\n'
                                 'color_formats = ["r8g8b8a8_unorm"]\n'})
    doc = json.loads(cli("pipelines", "s/p.toml", "--json", real=True, cwd=tmp_path, check_rc=1).stdout)
    assert [m["message"] for m in doc["pipelines"][0]["messages"]] == [
        "a.frag: fragment input location 0 (struct) is not written by a.vert"]
    doc = json.loads(cli("pipelines", "s/p.toml", "--json", "--profile", "debug", cwd=tmp_path, check_rc=1).stdout)
    assert [m["message"] for m in doc["pipelines"][0]["messages"]] == [
        "a.frag: fragment input location 0 (VS_OUT) is not written by a.vert"]
