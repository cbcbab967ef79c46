"""create_compute_pipeline: one compute pipeline, with its specialization
constants packed as the shader declares them."""
from __future__ import annotations

from typing import Any, Callable

from ..model import ComputePipelineDesc
from .api import ffi, lib, new, shader_stage, specialization_info, timed_create
from .device import Device


def create_compute_pipeline(dev: Device, p: ComputePipelineDesc, layout: Any, module: Callable[[str], Any],
                            keep: list[Any], spec_types: dict[int, str]) -> tuple[Any, float]:
    """Create ``p`` with ``layout``; ``spec_types`` maps a constant id to its
    type in the shader. Returns (pipeline, seconds inside the driver)."""
    spec = specialization_info(keep, p.specialization, spec_types)
    info = new(keep, "VkComputePipelineCreateInfo", "VK_STRUCTURE_TYPE_COMPUTE_PIPELINE_CREATE_INFO", layout=layout)
    shader_stage(keep, info.stage, "compute", module(p.shader.variant), spec)
    return timed_create("vkCreateComputePipelines", lib.vkCreateComputePipelines, dev.device, ffi.NULL, 1,
                        info)

