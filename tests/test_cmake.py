"""cmake/HimalayaShaderc.cmake with real CMake (the pinned ``cmake`` wheel)
under both generators, in a renderer-shaped project with a downstream step."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from support import REPO, write

BIN = Path(sys.executable).parent
FRAG = "#version 450\n#include \"common.glsl\"\nlayout(location = 0) out vec4 o;\nvoid main() {{ o = vec4({e}); }}\n"
CMAKELISTS = f"""cmake_minimum_required(VERSION 3.20)
project(renderer NONE)
list(APPEND CMAKE_MODULE_PATH "{REPO}/cmake")
include(HimalayaShaderc)
himalaya_add_shaders(shaders ALL SRC assets/shaders OUT shaders CACHE_DIR shader-cache INCLUDE assets/include)
get_target_property(stamp shaders HIMALAYA_SHADERC_STAMP)
get_target_property(manifest shaders HIMALAYA_SHADERC_MANIFEST)
add_custom_command(OUTPUT packed.json
  COMMAND ${{CMAKE_COMMAND}} -E echo DOWNSTREAM
  COMMAND ${{CMAKE_COMMAND}} -E copy ${{manifest}} packed.json
  DEPENDS ${{stamp}} VERBATIM)
add_custom_target(pack ALL DEPENDS packed.json)
add_dependencies(pack shaders)
"""


def project(root: Path) -> Path:
    return write(root, {"CMakeLists.txt": CMAKELISTS,
                        "assets/include/common.glsl": "float f() { return 1.0; }\n",
                        "assets/shaders/a.frag": FRAG.format(e="f()"),
                        "assets/shaders/post/b.frag": FRAG.format(e="f() * 2.0"),
                        "assets/shaders/c.comp": "#version 450\nlayout(local_size_x = 1) in;\nvoid main() {}\n"})


def cmake(*args: str, cwd: Path) -> str:
    exe = BIN / "cmake"
    assert exe.is_file(), "the cmake wheel of requirements.lock is not installed"
    p = subprocess.run([str(exe), *args], cwd=cwd, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stdout + p.stderr
    return p.stdout + p.stderr


def outputs(build: Path) -> dict[str, int]:
    return {p.relative_to(build / "shaders").as_posix(): p.stat().st_mtime_ns
            for p in sorted((build / "shaders").rglob("*.spv"))}


@pytest.mark.slow
@pytest.mark.parametrize("generator", ["Ninja", "Unix Makefiles"])
def test_cmake_module(tmp_path, generator):
    src = project(tmp_path / "renderer")
    build = tmp_path / "renderer/build"
    cmake("-S", str(src), "-B", str(build), "-G", generator,
          f"-DHIMALAYA_SHADERC_EXECUTABLE={BIN / 'himalaya-shaderc'}", cwd=tmp_path)
    # 1. the first build works and runs the downstream step
    out = cmake("--build", str(build), cwd=tmp_path)
    assert "DOWNSTREAM" in out, out
    first = outputs(build)
    assert set(first) == {"a.frag.spv", "post/b.frag.spv", "c.comp.spv"}
    assert json.loads((build / "packed.json").read_text()) == json.loads((build / "shaders/manifest.json").read_text())
    # 2. the second builds nothing
    out = cmake("--build", str(build), cwd=tmp_path)
    assert "himalaya-shaderc" not in out and "DOWNSTREAM" not in out, out
    # 3. a shared-header edit rebuilds exactly its dependents and re-runs the downstream step
    (src / "assets/include/common.glsl").write_text("float f() { return 3.0; }\n")
    out = cmake("--build", str(build), cwd=tmp_path)
    assert "DOWNSTREAM" in out, out
    now = outputs(build)
    assert {k for k in now if now[k] != first[k]} == {"a.frag.spv", "post/b.frag.spv"}
    out = cmake("--build", str(build), cwd=tmp_path)
    assert "himalaya-shaderc" not in out and "DOWNSTREAM" not in out, out
    # 4. deleting a shader removes its output
    (src / "assets/shaders/post/b.frag").unlink()
    out = cmake("--build", str(build), cwd=tmp_path)
    assert set(outputs(build)) == {"a.frag.spv", "c.comp.spv"}
    assert "post/b.frag.spv" not in json.loads((build / "packed.json").read_text())["outputs"]
    # 5. a parallel build after edits stays correct: one tool run, every output current
    write(src, {"assets/shaders/post/d.frag": FRAG.format(e="f() + 1.0")})
    (src / "assets/include/common.glsl").write_text("float f() { return 4.0; }\n")
    out = cmake("--build", str(build), "-j", "8", cwd=tmp_path)
    assert out.count("himalaya-shaderc: assets/shaders") == 1 and out.count("DOWNSTREAM") == 1, out
    last = outputs(build)
    assert set(last) == {"a.frag.spv", "c.comp.spv", "post/d.frag.spv"}
    assert last["a.frag.spv"] != now["a.frag.spv"] and last["c.comp.spv"] == now["c.comp.spv"]
    out = cmake("--build", str(build), "-j", "8", cwd=tmp_path)
    assert "himalaya-shaderc" not in out and "DOWNSTREAM" not in out, out
