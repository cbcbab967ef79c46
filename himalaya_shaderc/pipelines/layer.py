"""The validation layer's messages, placed in the description: which TOML
key of the pipeline each concerns (read from its VUID and text), the
layer's own sentence without handles and MessageIDs, and one line of the
spec text it quotes. The raw message is kept for ``-v``."""
from __future__ import annotations

import re
from typing import Any

_PREFIX = re.compile(r"^Validation (?:Error|Warning|Performance Warning|Information): \[ [^\]]* \] "
                     r"(?:Object \d+: [^|]*)?\|\s*MessageID = 0x[0-9a-f]+\s*\|\s*")
_SPEC = re.compile(r"\s*The Vulkan spec states:\s*(.*?)\s*(?:\(https?://[^)]*\))?\s*$", re.S)
_STAGE_BIT = re.compile(r"VK_SHADER_STAGE_([A-Z_]+?)_BIT")

# VUID fragments -> the key, first match wins: the more specific ones first
_BY_VUID: tuple[tuple[str, str], ...] = (
    ("PushConstant", "push_constants"),
    ("pPushConstantRanges", "push_constants"),
    ("maxPipelineRayRecursionDepth", "max_recursion_depth"),
    ("VkRayTracingShaderGroupCreateInfo", "hit_groups"),
    ("VkSpecialization", "specialization"),
    ("VkPipelineVertexInputStateCreateInfo", "vertex_attributes"),
    ("VkVertexInputBinding", "vertex_bindings"),
    ("VkVertexInputAttribute", "vertex_attributes"),
    ("VkPipelineInputAssemblyStateCreateInfo", "topology"),
    ("VkPipelineTessellationStateCreateInfo", "patch_control_points"),
    ("VkPipelineColorBlend", "blend"),
    ("VkPipelineMultisampleStateCreateInfo", "samples"),
    ("VkPipelineDynamicStateCreateInfo", "dynamic_states"),
    ("depthBias", "depth_bias"),
    ("VkPipelineDepthStencilStateCreateInfo", "depth_test"),
    ("VkPipelineRenderingCreateInfo-depth", "depth_format"),
    ("VkPipelineRenderingCreateInfo-stencil", "stencil_format"),
    ("VkPipelineRenderingCreateInfo", "color_formats"),
    ("VkPipelineLayoutCreateInfo", "layouts"),
    ("VkDescriptorSetLayout", "layouts"),
    ("PipelineCreateInfo-layout", "layouts"),
    ("InterfaceTypeMismatch", "color_formats"),
)
# the stage names of VK_SHADER_STAGE_*_BIT -> the pipeline's key for that shader
_STAGE_KEYS = {"VERTEX": "vertex", "FRAGMENT": "fragment", "COMPUTE": "shader", "GEOMETRY": "geometry",
               "TESSELLATION_CONTROL": "tess_control", "TESSELLATION_EVALUATION": "tess_evaluation",
               "TASK": "task", "MESH": "mesh", "TASK_EXT": "task", "MESH_EXT": "mesh",
               "RAYGEN_KHR": "raygen", "MISS_KHR": "miss", "CLOSEST_HIT_KHR": "hit_groups",
               "ANY_HIT_KHR": "hit_groups", "INTERSECTION_KHR": "hit_groups", "CALLABLE_KHR": "callable"}


def split(raw: str) -> tuple[str, str]:
    """(the layer's sentence, the first sentence of the spec text it quotes)."""
    text = _PREFIX.sub("", raw.strip())
    spec = ""
    m = _SPEC.search(text)
    if m:
        text, spec = text[:m.start()].strip(), m.group(1).strip()
        spec = re.split(r"(?<=[a-z)])\.\s", spec, maxsplit=1)[0].rstrip(".")
    return text, spec


def key_of(vuid: str, text: str, kind: str) -> str:
    """The TOML key a layer message concerns; ``name`` (the pipeline's table)
    when neither its VUID nor its text names a part of it."""
    if "InterfaceTypeMismatch" in vuid and "Attachment" not in text:
        vuid = ""
    if "InputNotProduced" in vuid or "Interface" in vuid:
        stage = _stage(text)
        if stage:
            return stage
    for frag, key in _BY_VUID:
        if frag in vuid:
            return key
    if "push constant" in text.lower():
        return "push_constants"
    return _stage(text) or ("shader" if kind == "compute" else "name")


def _stage(text: str) -> str | None:
    m = _STAGE_BIT.search(text)
    return _STAGE_KEYS.get(m.group(1)) if m else None


def place(m: dict[str, Any], kind: str) -> dict[str, Any]:
    """A layer message with its ``key``, its sentence as ``message``, the
    ``spec`` line and the ``raw`` text; ``pipeline``, ``file`` and ``line``
    are added by the caller, which knows the description."""
    text, spec = split(m["message"])
    out = dict(m)
    out.update(message=text or m["message"], spec=spec, raw=m["message"],
               key=key_of(m.get("vuid", ""), m["message"], kind))
    return out

