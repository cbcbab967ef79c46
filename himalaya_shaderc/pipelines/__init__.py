"""Pipeline descriptions (pipelines.toml) and their proof on a Vulkan device.

    model.py      the frozen GraphicsPipelineDesc / ComputePipelineDesc / RTPipelineDesc
    schema.py     raw TOML -> the model (raw.py: typed reads of one key; readers.py: one table kind each)
    reflect.py    what each SPIR-V module uses (spirv-cross --reflect + its capabilities)
    interface.py  shader interfaces against the declared layouts, before the driver
    features.py   device features and extensions each pipeline needs
    sbt.py        shader binding table arithmetic
    check.py      the whole check, phase by phase: compile, static checks, cache, device
    report.py     PipelineResult and CheckReport (JSON); junit.py their JUnit XML
    results.py    the result cache; environment.py the fingerprint that trusts it
    vulkan/       api.py (the raw cffi layer), device.py (instance, device, features),
                  driver.py (set layouts; create dispatches to graphics.py, compute.py and
                  ray_tracing.py), pool.py (crash-isolating workers)

The public names are imported on first use (PEP 562), so the submodules
never need this file and importing one of them imports only what it uses.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

from .._lazy import lazy_exports

_PUBLIC = {"CheckReport": ".report", "PipelineResult": ".report", "CheckSettings": ".check",
           "check_pipelines": ".check", "ComputePipelineDesc": ".model", "GraphicsPipelineDesc": ".model",
           "PipelineFile": ".model", "RTPipelineDesc": ".model", "load_pipeline_file": ".schema"}

__all__ = ["CheckReport", "CheckSettings", "PipelineResult", "check_pipelines", "ComputePipelineDesc",
           "GraphicsPipelineDesc", "PipelineFile", "RTPipelineDesc", "load_pipeline_file"]

if TYPE_CHECKING:
    from .check import CheckSettings, check_pipelines
    from .model import ComputePipelineDesc, GraphicsPipelineDesc, PipelineFile, RTPipelineDesc
    from .report import CheckReport, PipelineResult
    from .schema import load_pipeline_file


__getattr__, __dir__ = lazy_exports(globals(), _PUBLIC)
