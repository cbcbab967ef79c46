"""Pipeline descriptions (pipelines.toml) and their proof on a Vulkan device.

    schema.py     raw TOML -> frozen GraphicsPipelineDesc / ComputePipelineDesc / RTPipelineDesc
    reflect.py    what each SPIR-V module uses (spirv-cross --reflect + its capabilities)
    interface.py  shader interfaces against the declared layouts, before the driver
    features.py   device features and extensions each pipeline needs
    sbt.py        shader binding table arithmetic
    check.py      the whole check, with the incremental result cache
    vulkan/       driver.py (create_* on the device), pool.py (crash-isolating workers)
"""
from .check import CheckReport, CheckSettings, PipelineResult, check_pipelines
from .schema import (ComputePipelineDesc, GraphicsPipelineDesc, PipelineFile, RTPipelineDesc,
                     load_pipeline_file)

__all__ = ["CheckReport", "CheckSettings", "PipelineResult", "check_pipelines", "ComputePipelineDesc",
           "GraphicsPipelineDesc", "PipelineFile", "RTPipelineDesc", "load_pipeline_file"]
