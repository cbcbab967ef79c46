"""create_graphics_pipeline: one graphics pipeline with dynamic rendering
(no render pass), on a 1x1 viewport unless the viewport is dynamic. A mesh
pipeline has no vertex input or input assembly state; a tessellation one has
a tessellation state."""
from __future__ import annotations

from typing import Any, Callable

from .. import enums
from ..model import GraphicsPipelineDesc
from .api import array, ffi, lib, new, shader_stage, specialization_info, timed_create
from .device import Device


def create_graphics_pipeline(dev: Device, p: GraphicsPipelineDesc, layout: Any, module: Callable[[str], Any],
                             keep: list[Any], spec_types: dict[str, dict[int, str]]) -> tuple[Any, float]:
    """Create ``p`` with ``layout``; ``module(variant)`` gives a shader
    module. Returns (pipeline, seconds inside the driver)."""
    shaders = [(enums.STAGE_OF_EXT[ref.stage.value], ref) for ref in p.shaders()]
    stages = ffi.new("VkPipelineShaderStageCreateInfo[]", len(shaders))
    keep.append(stages)
    for i, (stage, ref) in enumerate(shaders):
        shader_stage(keep, stages[i], stage, module(ref.variant),
                     specialization_info(keep, p.specialization_of(stage), spec_types.get(ref.variant, {})))
    vi, ia = _vertex_input(p, keep) if p.mesh is None else (ffi.NULL, ffi.NULL)   # none with a mesh shader
    ts = ffi.NULL
    if p.tess_control is not None:
        # with only the dynamic state the count is ignored, but layers before VUID-...-pStages-09022
        # (1.3.239: VUID-VkGraphicsPipelineCreateInfo-pStages-00731) still want the structure
        ts = new(keep, "VkPipelineTessellationStateCreateInfo",
                 "VK_STRUCTURE_TYPE_PIPELINE_TESSELLATION_STATE_CREATE_INFO",
                 patchControlPoints=p.patch_control_points or 1)
    viewport = new(keep, "VkViewport", None, x=0.0, y=0.0, width=1.0, height=1.0, minDepth=0.0, maxDepth=1.0)
    scissor = new(keep, "VkRect2D")
    scissor.extent.width = scissor.extent.height = 1
    with_count = "viewport_with_count" in p.dynamic_states
    vp = new(keep, "VkPipelineViewportStateCreateInfo", "VK_STRUCTURE_TYPE_PIPELINE_VIEWPORT_STATE_CREATE_INFO",
             viewportCount=0 if with_count else 1, pViewports=viewport,
             scissorCount=0 if "scissor_with_count" in p.dynamic_states else 1, pScissors=scissor)
    rs = new(keep, "VkPipelineRasterizationStateCreateInfo",
             "VK_STRUCTURE_TYPE_PIPELINE_RASTERIZATION_STATE_CREATE_INFO",
             polygonMode=enums.value("VK_POLYGON_MODE_", p.polygon_mode),
             cullMode=enums.value("VK_CULL_MODE_", p.cull_mode),
             frontFace=enums.value("VK_FRONT_FACE_", p.front_face),
             depthBiasEnable=int(p.depth_bias is not None), lineWidth=1.0)
    if p.depth_bias is not None:
        rs.depthBiasConstantFactor = p.depth_bias.constant
        rs.depthBiasSlopeFactor = p.depth_bias.slope
        rs.depthBiasClamp = p.depth_bias.clamp
    ms = new(keep, "VkPipelineMultisampleStateCreateInfo", "VK_STRUCTURE_TYPE_PIPELINE_MULTISAMPLE_STATE_CREATE_INFO",
             rasterizationSamples=p.samples)
    ds = new(keep, "VkPipelineDepthStencilStateCreateInfo",
             "VK_STRUCTURE_TYPE_PIPELINE_DEPTH_STENCIL_STATE_CREATE_INFO",
             depthTestEnable=int(p.depth_test), depthWriteEnable=int(p.depth_write),
             depthCompareOp=enums.value("VK_COMPARE_OP_", p.depth_compare_op), maxDepthBounds=1.0)
    cb = _blend(p, keep)
    dyn_values = [enums.value("VK_DYNAMIC_STATE_", d) for d in p.dynamic_states]
    dyn = new(keep, "VkPipelineDynamicStateCreateInfo", "VK_STRUCTURE_TYPE_PIPELINE_DYNAMIC_STATE_CREATE_INFO",
              dynamicStateCount=len(dyn_values), pDynamicStates=array(keep, "VkDynamicState", dyn_values))
    formats = [enums.value("VK_FORMAT_", f) for f in p.color_formats]
    rendering = new(keep, "VkPipelineRenderingCreateInfo", "VK_STRUCTURE_TYPE_PIPELINE_RENDERING_CREATE_INFO",
                    colorAttachmentCount=len(formats), pColorAttachmentFormats=array(keep, "VkFormat", formats),
                    depthAttachmentFormat=enums.value("VK_FORMAT_", p.depth_format),
                    stencilAttachmentFormat=enums.value("VK_FORMAT_", p.stencil_format))
    info = new(keep, "VkGraphicsPipelineCreateInfo", "VK_STRUCTURE_TYPE_GRAPHICS_PIPELINE_CREATE_INFO",
               pNext=rendering, stageCount=len(shaders), pStages=stages, pVertexInputState=vi,
               pInputAssemblyState=ia, pTessellationState=ts, pViewportState=vp, pRasterizationState=rs,
               pMultisampleState=ms, pDepthStencilState=ds, pColorBlendState=cb, pDynamicState=dyn, layout=layout)
    return timed_create("vkCreateGraphicsPipelines", lib.vkCreateGraphicsPipelines, dev.device, ffi.NULL, 1,
                        info)


def _vertex_input(p: GraphicsPipelineDesc, keep: list[Any]) -> tuple[Any, Any]:
    """The vertex input and input assembly states."""
    vb = ffi.new("VkVertexInputBindingDescription[]", max(1, len(p.vertex_bindings)))
    va = ffi.new("VkVertexInputAttributeDescription[]", max(1, len(p.vertex_attributes)))
    keep += [vb, va]
    for i, b in enumerate(p.vertex_bindings):
        vb[i].binding, vb[i].stride = b.binding, b.stride
        vb[i].inputRate = lib.VK_VERTEX_INPUT_RATE_INSTANCE if b.input_rate == "instance" else lib.VK_VERTEX_INPUT_RATE_VERTEX
    for i, a in enumerate(p.vertex_attributes):
        va[i].location, va[i].binding, va[i].offset = a.location, a.binding, a.offset
        va[i].format = enums.value("VK_FORMAT_", a.format)
    vi = new(keep, "VkPipelineVertexInputStateCreateInfo", "VK_STRUCTURE_TYPE_PIPELINE_VERTEX_INPUT_STATE_CREATE_INFO",
             vertexBindingDescriptionCount=len(p.vertex_bindings), pVertexBindingDescriptions=vb,
             vertexAttributeDescriptionCount=len(p.vertex_attributes), pVertexAttributeDescriptions=va)
    ia = new(keep, "VkPipelineInputAssemblyStateCreateInfo",
             "VK_STRUCTURE_TYPE_PIPELINE_INPUT_ASSEMBLY_STATE_CREATE_INFO",
             topology=enums.value("VK_PRIMITIVE_TOPOLOGY_", p.topology))
    return vi, ia


def _blend(p: GraphicsPipelineDesc, keep: list[Any]) -> Any:
    """The colour blend state: one attachment state per colour attachment."""
    att = ffi.new("VkPipelineColorBlendAttachmentState[]", max(1, len(p.blend)))
    keep.append(att)
    for i, b in enumerate(p.blend):
        att[i].blendEnable = int(b.enable)
        att[i].srcColorBlendFactor = enums.value("VK_BLEND_FACTOR_", b.src_color)
        att[i].dstColorBlendFactor = enums.value("VK_BLEND_FACTOR_", b.dst_color)
        att[i].colorBlendOp = enums.value("VK_BLEND_OP_", b.color_op)
        att[i].srcAlphaBlendFactor = enums.value("VK_BLEND_FACTOR_", b.src_alpha)
        att[i].dstAlphaBlendFactor = enums.value("VK_BLEND_FACTOR_", b.dst_alpha)
        att[i].alphaBlendOp = enums.value("VK_BLEND_OP_", b.alpha_op)
        att[i].colorWriteMask = sum({"r": 1, "g": 2, "b": 4, "a": 8}[c] for c in b.write_mask)
    cb = new(keep, "VkPipelineColorBlendStateCreateInfo", "VK_STRUCTURE_TYPE_PIPELINE_COLOR_BLEND_STATE_CREATE_INFO",
             attachmentCount=len(p.blend), pAttachments=att)
    return cb
