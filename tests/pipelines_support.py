"""Shared by the `pipelines` tests: the ``classic`` project fixture and
``create_in_process``, which creates one pipeline on lavapipe inside the
test process, bypassing the static checks, for tests that ask the
validation layer itself."""
from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import pytest

import faults as fault_driver
from support import cli
from himalaya_shaderc.faults import FaultPlan

CLASSIC = Path(__file__).parent / "data" / "pipelines_classic.toml"


@pytest.fixture
def project(warm_project: Path) -> Path:
    """The `pipelines` tests are about what follows the compile: their
    project starts with the bundled shaders compiled in its cache."""
    return warm_project


@pytest.fixture
def classic(warm_project: Path) -> Path:
    """The bundled shaders with tests/data/pipelines_classic.toml as
    shaders/pipelines.toml, and their compiled shaders in the cache."""
    shutil.copyfile(CLASSIC, warm_project / "shaders" / "pipelines.toml")
    return warm_project

# what `pipelines` enables for the bundled raster and compute pipelines on lavapipe
BUNDLED_FEATURES = frozenset({
    "core.shaderInt64", "core.shaderStorageImageExtendedFormats", "v12.bufferDeviceAddress",
    "v12.descriptorBindingPartiallyBound", "v12.descriptorBindingSampledImageUpdateAfterBind",
    "v12.descriptorBindingVariableDescriptorCount", "v12.runtimeDescriptorArray", "v12.scalarBlockLayout",
    "v12.shaderSampledImageArrayNonUniformIndexing", "v13.dynamicRendering"})


def create_in_process(project: Path, name: str, validation: bool = True) -> dict[str, Any]:
    """The driver's result for pipeline ``name``: {"seconds", "messages", ...,
    "enabled": what the device was created with}."""
    from himalaya_shaderc.compile import ShaderCompiler
    from himalaya_shaderc.compile.types import CompileOptions
    from himalaya_shaderc.pipelines import load_pipeline_file
    from himalaya_shaderc.pipelines.features import Needs
    from himalaya_shaderc.pipelines.vulkan import driver

    desc = load_pipeline_file(project / "shaders" / "pipelines.toml")
    p = desc.pipeline(name)
    assert p is not None, name
    root = project / "shaders"
    compiler = ShaderCompiler(CompileOptions(include_roots=(root,), project_dir=project))
    spirv = {}
    for s in p.shaders():
        opts = CompileOptions(include_roots=(root,), defines=s.defines, project_dir=project)
        res = compiler.compile_from_file(s.path, s.stage, options=opts)
        assert res.ok, res.diagnostics
        spirv[s.variant] = res.spirv
    drv = driver.Driver("lavapipe", validation)
    try:
        drv.open(Needs(BUNDLED_FEATURES, frozenset({"VK_KHR_push_descriptor"})))
        return drv.create(p, spirv, {}) | {"enabled": drv.enabled}
    finally:
        drv.close()


# The project's shaders/pipelines.toml through the real CLI, and edits of it.
def run_json(project: Path, *args: str, rc: int | None = None, env: dict[str, str] | None = None,
             faults: FaultPlan | None = None) -> dict:
    """``pipelines --json ARGS``; with ``faults``, its Vulkan workers are given that fault plan."""
    cmd = ("pipelines", "shaders/pipelines.toml", "--json", *args)
    if faults is not None:
        p = fault_driver.run(faults, *cmd, cwd=project, env=env, check_rc=rc)
    else:
        p = cli(*cmd, cwd=project, env=env, check_rc=rc)
    return json.loads(p.stdout)


# A run that starts a Vulkan worker fails: a cached run must not touch the driver.
NO_DEVICE = FaultPlan(refuse_start=True)


def by_name(doc: dict) -> dict[str, dict]:
    return {p["name"]: p for p in doc["pipelines"]}


def edit(project: Path, old: str, new: str, count: int = 1) -> None:
    path = project / "shaders" / "pipelines.toml"
    text = path.read_text()
    assert old in text, old
    path.write_text(text.replace(old, new, count))
