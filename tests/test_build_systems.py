"""The make and ninja rules of docs/build.md, run as written, and the
depfiles and stamp that rules of one's own can use."""
from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from support import REPO, cli, write

FRAG = "#version 450\n#include \"common.glsl\"\nlayout(location = 0) out vec4 o;\nvoid main() {{ o = vec4({e}); }}\n"
BIN = Path(sys.executable).parent


def tree(root: Path) -> Path:
    return write(root, {"shaders/common.glsl": "float f() { return 1.0; }\n",
                        "shaders/a.frag": FRAG.format(e="f()"), "shaders/sub/b.frag": FRAG.format(e="f() * 2.0"),
                        "shaders/alone.frag": "#version 450\nlayout(location = 0) out vec4 o;\n"
                                              "void main() { o = vec4(1.0); }\n"})


def test_depfiles_hold_absolute_paths_when_the_inputs_were_absolute(tmp_path):
    tree(tmp_path)
    (tmp_path / "himalaya-shaderc.toml").write_text('profile = "release"\n')     # a prerequisite too
    cli("build", str(tmp_path / "shaders"), "-o", str(tmp_path / "out"), "--depfile", cwd=tmp_path, check_rc=0)
    text = (tmp_path / "out/sub/b.frag.spv.d").read_text()
    assert text == (f"{tmp_path}/out/sub/b.frag.spv: {tmp_path}/shaders/sub/b.frag \\\n"
                    f"  {tmp_path}/shaders/common.glsl\n"
                    f"{tmp_path}/shaders/sub/b.frag:\n{tmp_path}/shaders/common.glsl:\n"), text
    tree_text = (tmp_path / "out/manifest.json.d").read_text()
    names = tree_text.replace("\\\n", " ").splitlines()[0].split()
    assert names[0] == f"{tmp_path}/out/manifest.json:"
    assert set(names[1:]) == {f"{tmp_path}/shaders{x}" for x in ("", "/sub", "/a.frag", "/sub/b.frag", "/alone.frag",
                                                                   "/common.glsl")} | {
        f"{tmp_path}/himalaya-shaderc.toml"} | {
        f"{tmp_path}/out/{x}.spv" for x in ("a.frag", "sub/b.frag", "alone.frag")}, tree_text
    # every prerequisite of both depfiles has its own empty rule (gcc -MP), after the rule that names it
    for d in (tmp_path / "out/manifest.json.d", tmp_path / "out/sub/b.frag.spv.d"):
        rules = d.read_text().replace("\\\n", " ").splitlines()
        head, deps = rules[0].split(": ", 1)
        assert rules[1:] == [f"{p}:" for p in deps.split()], d.read_text()
    # relative inputs: relative depfiles, as before
    cli("build", "shaders", "-o", "rel", "--depfile", cwd=tmp_path, check_rc=0)
    assert (tmp_path / "rel/sub/b.frag.spv.d").read_text().startswith("rel/sub/b.frag.spv: shaders/sub/b.frag")


def doc_blocks(lang: str) -> list[str]:
    """docs/build.md's fenced blocks in ``lang``: the tool's rule, then a step that consumes its outputs."""
    return re.findall(rf"^```{lang}\n(.*?)^```", (REPO / "docs/build.md").read_text(), re.S | re.M)


def run(tool: str, cwd: Path, *goals: str) -> str:
    env = dict(os.environ, PATH=f"{BIN}:{os.environ['PATH']}")
    argv = [tool, *goals] if tool == "ninja" else ["make", "--no-print-directory", *goals]
    p = subprocess.run(argv, cwd=cwd, env=env, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout + p.stderr
    return p.stdout


def test_the_readme_shows_the_documented_rules():
    """Each make, ninja and CMake block of the README is one that these tests and tests/test_cmake.py run."""
    readme = re.findall(r"^```(make|ninja|cmake)\n(.*?)^```", (REPO / "README.md").read_text(), re.S | re.M)
    assert sorted({lang for lang, _ in readme}) == ["cmake", "make", "ninja"]
    assert [(lang, text) for lang, text in readme if text not in doc_blocks(lang)] == []


@pytest.mark.parametrize("tool", ["ninja", "make"])
def test_the_documented_rules_never_go_stale(tmp_path, tool):
    """docs/build.md's rules (README's too) run the tool on every build,
    and its downstream step only when an output changed."""
    rules = "".join(doc_blocks(tool))
    (tmp_path / ("build.ninja" if tool == "ninja" else "Makefile")).write_text(rules)
    write(tmp_path, {"shaders/common.glsl": "float f() { return 1.0; }\n", "shaders/a.frag": FRAG.format(e="f()"),
                     "shaders/sub/b.frag": FRAG.format(e="f() * 2.0"), "himalaya-shaderc.toml": "",
                     "shaders/alone.frag": "#version 450\nlayout(location = 0) out vec4 o;\n"
                                           "void main() { o = vec4(1.0); }\n"})
    (tmp_path / "build").mkdir()
    out, packed, header = tmp_path / "build/shaders", tmp_path / "build/packed.json", tmp_path / "shaders/common.glsl"

    def build() -> bool:
        """One build of the step's goal; whether the step ran."""
        before = packed.stat().st_mtime_ns if packed.exists() else None
        run(tool, tmp_path, "build/packed.json")
        assert packed.read_bytes() == (out / "manifest.json").read_bytes()
        return packed.stat().st_mtime_ns != before

    def spv() -> dict[str, bytes]:
        return {p.relative_to(out).as_posix(): p.read_bytes() for p in sorted(out.rglob("*.spv"))}

    assert build()
    first = spv()
    assert set(first) == {"a.frag.spv", "sub/b.frag.spv", "alone.frag.spv"}
    assert not build()
    # a header edit, then the header restored with its old mtime (cp -p): no stale output
    shutil.copy2(header, tmp_path / "common.glsl.bak")
    time.sleep(0.02)
    header.write_text("float f() { return 3.0; }\n")
    assert build()
    assert {k for k, v in spv().items() if v != first[k]} == {"a.frag.spv", "sub/b.frag.spv"}
    shutil.copy2(tmp_path / "common.glsl.bak", header)
    assert build()
    assert [k for k, v in spv().items() if v != first[k]] == [], "stale outputs after a cp -p restore"
    # a comment-only edit and a README in the shader folder: the step does not run
    (tmp_path / "shaders/a.frag").write_text("// the forward pass\n" + FRAG.format(e="f()"))
    write(tmp_path, {"shaders/README.md": "shaders\n"})
    assert not build() and spv() == first
    # a deleted output is put back, and the step does not run (its bytes are what the step saw)
    (out / "alone.frag.spv").unlink()
    assert not build() and spv() == first
    # a delete, then a folder rename: the step runs once, the build after it runs nothing downstream
    (tmp_path / "shaders/alone.frag").unlink()
    assert build() and set(spv()) == {"a.frag.spv", "sub/b.frag.spv"}
    assert not build()
    (tmp_path / "shaders/sub").rename(tmp_path / "shaders/fx")
    assert build() and set(spv()) == {"a.frag.spv", "fx/b.frag.spv"}
    assert not build()


def test_stamp_only_after_success(tmp_path):
    tree(tmp_path)
    stamp = tmp_path / "o/stamp"
    cli("build", "shaders", "--stamp", str(stamp), cwd=tmp_path, check_rc=0)
    first = stamp.stat().st_mtime_ns
    time.sleep(0.02)
    cli("build", "shaders", "--stamp", str(stamp), cwd=tmp_path, check_rc=0)   # a no-op touches it too
    assert stamp.stat().st_mtime_ns > first
    second = stamp.stat().st_mtime_ns
    (tmp_path / "shaders/a.frag").write_text("#version 450\nvoid main() { nope; }\n")
    cli("build", "shaders", "--stamp", str(stamp), cwd=tmp_path, check_rc=1)
    assert stamp.stat().st_mtime_ns == second
    os.utime(stamp, ns=(second, second))


