"""cmake/HimalayaShaderc.cmake with real CMake, the pinned ``cmake`` wheel
and Debian 12's /usr/bin/cmake (3.25), under both generators, in a
renderer-shaped project with a downstream step. One configured build folder
per CMake and generator serves every case, in order."""
from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from support import REPO, write

BIN = Path(sys.executable).parent
STEP = "Generating packed.json"     # CMake's comment for the consumer's command
CMAKES = {"wheel": BIN / "cmake", "system": Path("/usr/bin/cmake")}
FRAG = "#version 450\n#include \"common.glsl\"\nlayout(location = 0) out vec4 o;\nvoid main() {{ o = vec4({e}); }}\n"


def cmakelists() -> str:
    """A project of docs/build.md's CMake blocks: the module and its shader target, then a consumer."""
    blocks = re.findall(r"^```cmake\n(.*?)^```", (REPO / "docs/build.md").read_text(), re.S | re.M)
    assert len(blocks) == 2, blocks
    return "cmake_minimum_required(VERSION 3.20)\nproject(renderer NONE)\n" + "".join(blocks)


def project(root: Path) -> Path:
    (root / "external").mkdir(parents=True)
    (root / "external/himalaya-shaderc").symlink_to(REPO)
    return write(root, {"CMakeLists.txt": cmakelists(), "himalaya-shaderc.toml": "",
                        "assets/include/common.glsl": "float f() { return 1.0; }\n",
                        "assets/shaders/a.frag": FRAG.format(e="f()"),
                        "assets/shaders/post/b.frag": FRAG.format(e="f() * 2.0"),
                        "assets/shaders/c.comp": "#version 450\nlayout(local_size_x = 1) in;\nvoid main() {}\n"})


def outputs(build: Path) -> dict[str, bytes]:
    return {p.relative_to(build / "shaders").as_posix(): p.read_bytes()
            for p in sorted((build / "shaders").rglob("*.spv"))}


@pytest.mark.slow
@pytest.mark.parametrize("generator", ["Ninja", "Unix Makefiles"])
@pytest.mark.parametrize("which", ["wheel", "system"])
def test_cmake_module(tmp_path, which, generator):
    exe = CMAKES[which]
    assert exe.is_file(), f"{exe} is missing: run scripts/setup.sh"

    def cmake(*args: str) -> str:
        p = subprocess.run([str(exe), *args], cwd=tmp_path, capture_output=True, text=True, timeout=600)
        assert p.returncode == 0, p.stdout + p.stderr
        return p.stdout + p.stderr

    src = project(tmp_path / "renderer")
    build = tmp_path / "renderer/build"
    header = src / "assets/include/common.glsl"
    cmake("-S", str(src), "-B", str(build), "-G", generator, f"-DHIMALAYA_SHADERC_EXECUTABLE={BIN / 'himalaya-shaderc'}")
    build_ = lambda *a: cmake("--build", str(build), *a)  # noqa: E731
    # 1. the first build works and runs the downstream step; the second runs the tool, not the step
    assert STEP in build_()
    first = outputs(build)
    assert set(first) == {"a.frag.spv", "post/b.frag.spv", "c.comp.spv"}
    assert (build / "packed.json").read_bytes() == (build / "shaders/manifest.json").read_bytes()
    out = build_()
    assert "himalaya-shaderc: assets/shaders" in out and STEP not in out, out
    # 2. a shared-header edit rebuilds exactly its dependents and runs the step once
    shutil.copy2(header, tmp_path / "common.glsl.bak")
    header.write_text("float f() { return 3.0; }\n")
    assert STEP in build_()
    now = outputs(build)
    assert {k for k in now if now[k] != first[k]} == {"a.frag.spv", "post/b.frag.spv"}
    assert STEP not in build_()
    # 3. the header restored with its old mtime (cp -p): no output stays stale
    shutil.copy2(tmp_path / "common.glsl.bak", header)
    out = build_()
    assert STEP in out, out
    assert [k for k, v in outputs(build).items() if v != first[k]] == [], "stale outputs after a cp -p restore"
    # 4. a comment-only edit and a README in the shader folder: the step does not run
    (src / "assets/shaders/a.frag").write_text("// the forward pass\n" + FRAG.format(e="f()"))
    write(src, {"assets/shaders/README.md": "shaders\n"})
    out = build_()
    assert STEP not in out and outputs(build) == first, out
    # 5. a delete, then a folder rename: each runs the step once; the build after it runs nothing downstream
    (src / "assets/shaders/c.comp").unlink()
    assert STEP in build_()
    assert set(outputs(build)) == {"a.frag.spv", "post/b.frag.spv"}
    assert "c.comp.spv" not in json.loads((build / "packed.json").read_text())["outputs"]
    assert STEP not in build_()
    (src / "assets/shaders/post").rename(src / "assets/shaders/fx")
    assert STEP in build_()
    assert set(outputs(build)) == {"a.frag.spv", "fx/b.frag.spv"}
    assert STEP not in build_()
    # 6. a parallel build after edits: one tool run, every output current, the step once
    write(src, {"assets/shaders/fx/d.frag": FRAG.format(e="f() + 1.0")})
    header.write_text("float f() { return 4.0; }\n")
    out = build_("-j", "8")
    assert out.count("himalaya-shaderc: assets/shaders") == 1 and out.count(STEP) == 1, out
    last = outputs(build)
    assert set(last) == {"a.frag.spv", "fx/b.frag.spv", "fx/d.frag.spv"} and last["a.frag.spv"] != first["a.frag.spv"]
    assert STEP not in build_("-j", "8")
