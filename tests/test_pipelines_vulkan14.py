"""Vulkan 1.4 in `pipelines`: a 1.4 instance and device where both the
driver and the judge (the validation layer) know 1.4, 1.4 core features in
place of their extensions. CI: lavapipe 1.4.305 with layer 1.3.239."""
from __future__ import annotations

import json
from pathlib import Path

from support import cli
from pipelines_support import classic, create_in_process, project  # noqa: F401  (fixtures)


def test_vulkan14_core_push_descriptors_replace_the_extension(classic: Path) -> None:
    project = classic
    # without the 1.3.239 layer, lavapipe 1.4.305 is used at 1.4: forward's push-descriptor set
    # (render_targets) needs VkPhysicalDeviceVulkan14Features.pushDescriptor, not VK_KHR_push_descriptor
    res = create_in_process(project, "forward", validation=False)
    assert res["enabled"]["vulkan"] == "1.4"
    assert "v14.pushDescriptor" in res["enabled"]["features"]
    assert "VK_KHR_push_descriptor" not in res["enabled"]["extensions"]
    assert res["seconds"] > 0.0 and res["messages"] == []


def test_a_layer_older_than_14_judges_at_13_with_extensions(classic: Path) -> None:
    project = classic
    p = cli("pipelines", "shaders/pipelines.toml", "--json", "--only", "forward", real=True, cwd=project, check_rc=0)
    enabled = json.loads(p.stdout)["summary"]["enabled"]
    assert enabled["vulkan"] == "1.3"
    assert "VK_KHR_push_descriptor" in enabled["extensions"]
    assert not [f for f in enabled["features"] if f.startswith("v14.")]
    assert enabled["note"] == ("the device offers Vulkan 1.4.305, but the validation layer (1.3.239) predates 1.4: "
                               "pipelines are checked at Vulkan 1.3, with extensions instead of 1.4 core features")
    v = cli("pipelines", "shaders/pipelines.toml", "--only", "forward", "--force", "-v", cwd=project, check_rc=0)
    assert "enabled (Vulkan 1.3): VK_KHR_push_descriptor" in v.stderr and "note: the device offers Vulkan 1.4.305" in v.stderr


def test_an_input_attachment_under_dynamic_rendering_needs_local_read(classic: Path) -> None:
    from himalaya_shaderc.pipelines.features import label, pipeline_needs
    from himalaya_shaderc.pipelines.reflect import Reflection, Resource
    from himalaya_shaderc.pipelines.schema import load_pipeline_file

    desc = load_pipeline_file(classic / "shaders" / "pipelines.toml")
    p = desc.pipeline("tonemapping")
    plain = Reflection("", (), (), (), (), (), (), ())
    reads = Reflection("", (Resource(2, 0, ("input_attachment",), 1, "hdr"),), (), (), (), (), (), ())
    assert "v14.dynamicRenderingLocalRead" not in pipeline_needs(p, {p.vertex.variant: plain,
                                                                     p.fragment.variant: plain}, set()).features
    needs = pipeline_needs(p, {p.vertex.variant: plain, p.fragment.variant: reads}, set())
    assert "v14.dynamicRenderingLocalRead" in needs.features
    assert label("v14.dynamicRenderingLocalRead") == "feature dynamicRenderingLocalRead (VkPhysicalDeviceVulkan14Features)"
