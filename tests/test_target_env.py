"""--target-env vulkan1.4: SPIR-V 1.6 that SPIRV-Tools' Vulkan 1.4
environment accepts."""
from __future__ import annotations

import subprocess
from pathlib import Path

from support import N_BUNDLED, cli, cli_json


def wheel_tool(name: str) -> str:
    from himalaya_shaderc.compile.native_libs import cmeel_prefix

    prefix = cmeel_prefix()
    assert prefix is not None, "the glslang wheel is part of the install (scripts/setup.sh)"
    return str(prefix / "bin" / name)


def test_vulkan14_output_passes_spirv_val_for_vulkan14(project: Path) -> None:
    doc = cli_json("shaders", "-o", "out", "--target-env", "vulkan1.4", cwd=project, check_rc=0)
    spvs = sorted((project / "out").rglob("*.spv"))
    assert len(spvs) == N_BUNDLED, doc
    for spv in spvs:
        assert spv.read_bytes()[4:8] == bytes([0, 6, 1, 0]), spv   # version word: SPIR-V 1.6
        p = subprocess.run([wheel_tool("spirv-val"), "--target-env", "vulkan1.4", "--scalar-block-layout", str(spv)],
                           capture_output=True, text=True)
        assert p.returncode == 0, (spv, p.stdout, p.stderr)


def test_vulkan14_in_the_config_file_and_a_bad_value(project: Path) -> None:
    (project / "himalaya-shaderc.toml").write_text('target_env = "vulkan1.4"\n')
    cli_json("shaders", "-o", "out", cwd=project, check_rc=0)
    assert (project / "out" / "forward.frag.spv").exists()
    (project / "himalaya-shaderc.toml").write_text('target_env = "vulkan1.5"\n')
    p = cli("build", "shaders", "-o", "out", real=True, cwd=project, check_rc=2)
    assert "'target_env' must be one of vulkan1.0, vulkan1.1, vulkan1.2, vulkan1.3, vulkan1.4" in p.stderr, p.stderr


def test_watch_offers_vulkan14(project: Path) -> None:
    p = cli("watch", "shaders", "--target-env", "vulkan1.5", cwd=project, check_rc=2)
    assert "'vulkan1.5' is not one of 'vulkan1.0', 'vulkan1.1', 'vulkan1.2', 'vulkan1.3', 'vulkan1.4'" in p.stderr, \
        p.stderr
