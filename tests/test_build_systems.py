"""Depfiles and stamps that make and ninja settle on: one rule per tree."""
from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from support import cli, write

FRAG = "#version 450\n#include \"common.glsl\"\nlayout(location = 0) out vec4 o;\nvoid main() {{ o = vec4({e}); }}\n"
TOOL = f"{sys.executable} -m himalaya_shaderc build"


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
    # relative inputs: relative depfiles, as before
    cli("build", "shaders", "-o", "rel", "--depfile", cwd=tmp_path, check_rc=0)
    assert (tmp_path / "rel/sub/b.frag.spv.d").read_text().startswith("rel/sub/b.frag.spv: shaders/sub/b.frag")


def one_rule(tool: str, root: Path, cmd: str) -> None:
    """The README's one rule per tree: ninja (restat) on OUT/manifest.json.d, make on a --stamp.
    The rule echoes RAN when it runs the tool."""
    if tool == "ninja":
        (root / "build.ninja").write_text(
            f"rule shaders\n  command = {cmd} && echo RAN\n  depfile = $out.d\n  restat = 1\n"
            f"build {root}/out/manifest.json: shaders\n")   # named as the tool was given it
    else:
        (root / "Makefile").write_text(f"out/stamp:\n\t@{cmd} --stamp out/stamp && echo RAN\n"
                                       "-include out/manifest.json.d\n")


def run(tool: str, cwd: Path) -> str:
    p = subprocess.run([tool] if tool == "ninja" else ["make", "--no-print-directory"], cwd=cwd,
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout + p.stderr
    return p.stdout


def settled_rule(tool, tmp_path, extra):
    """The test tree with one rule for it: its first run runs the
    tool, its second does not."""
    tree(tmp_path)
    cmd = f"{TOOL} {tmp_path}/shaders -o {tmp_path}/out --cache-dir {tmp_path}/cache --depfile{extra}"
    one_rule(tool, tmp_path, cmd)
    time.sleep(0.02)
    assert "RAN" in run(tool, tmp_path)
    assert "RAN" not in run(tool, tmp_path)


@pytest.mark.parametrize("tool", ["ninja", "make"])
def test_one_rule_per_tree_settles(tmp_path, tool):
    """ninja (restat) on OUT/manifest.json.d, make on a --stamp: the second
    run does nothing, a header edit or a new shader runs the tool once."""
    settled_rule(tool, tmp_path, "")
    assert "RAN" not in run(tool, tmp_path)
    time.sleep(0.02)
    (tmp_path / "shaders/common.glsl").write_text("float f() { return 3.0; }\n")
    assert "RAN" in run(tool, tmp_path)
    assert "RAN" not in run(tool, tmp_path)
    time.sleep(0.02)
    write(tmp_path, {"shaders/sub/new.frag": FRAG.format(e="f() + 1.0")})
    assert "RAN" in run(tool, tmp_path)
    assert (tmp_path / "out/sub/new.frag.spv").is_file()
    assert "RAN" not in run(tool, tmp_path)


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


@pytest.mark.parametrize("tool", ["ninja", "make"])
def test_deleted_prerequisites_rerun_the_tool(tmp_path, tool):
    """The README's rules survive a deleted shader and a deleted shadowing
    header: the depfiles carry gcc -MP-style empty rules, so make treats a
    vanished prerequisite as changed instead of stopping, and ninja (1.11)
    reads them too. Outputs follow: the removed shader's output goes, the
    shader that used the shadowing header gets the value of the next root."""
    write(tmp_path, {"shaders/a.frag": FRAG.format(e="f()"), "shaders/d.frag": FRAG.format(e="f() * 2.0"),
                     "shaders/alone.frag": "#version 450\nlayout(location = 0) out vec4 o;\n"
                                           "void main() { o = vec4(1.0); }\n",
                     "inc0/common.glsl": "float f() { return 1.0; }\n",
                     "inc1/common.glsl": "float f() { return 5.0; }\n"})
    cmd = (f"{TOOL} {tmp_path}/shaders -o {tmp_path}/out --cache-dir {tmp_path}/cache -I {tmp_path}/inc0 "
           f"-I {tmp_path}/inc1 --depfile")
    one_rule(tool, tmp_path, cmd + " -q")
    time.sleep(0.02)
    assert "RAN" in run(tool, tmp_path)
    assert "RAN" not in run(tool, tmp_path)
    # a deleted shader: the tool runs, its output goes
    (tmp_path / "shaders/d.frag").unlink()
    assert "RAN" in run(tool, tmp_path)
    assert not (tmp_path / "out/d.frag.spv").exists() and (tmp_path / "out/a.frag.spv").is_file()
    assert "RAN" not in run(tool, tmp_path)
    # a deleted shadowing header: the tool runs, a.frag now uses inc1's f()
    (tmp_path / "inc0/common.glsl").unlink()
    assert "RAN" in run(tool, tmp_path)
    cli("build", "shaders", "-o", "fresh", "--cache-dir", "cache2", "-I", "inc1", cwd=tmp_path, check_rc=0)
    assert (tmp_path / "out/a.frag.spv").read_bytes() == (tmp_path / "fresh/a.frag.spv").read_bytes()
    assert "RAN" not in run(tool, tmp_path)
    # every prerequisite of both depfiles has its own empty rule, after the rules that name it
    for d in (tmp_path / "out/manifest.json.d", tmp_path / "out/a.frag.spv.d"):
        rules = d.read_text().replace("\\\n", " ").splitlines()
        head, deps = rules[0].split(": ", 1)
        assert rules[1:] == [f"{p}:" for p in deps.split()], d.read_text()


@pytest.mark.parametrize("tool", ["ninja", "make"])
def test_a_deleted_or_tampered_output_reruns_the_tool(tmp_path, tool):
    """The tree's depfile lists every output it vouches for among the
    prerequisites, so make and ninja re-run the tool when one is deleted
    or overwritten, and the tool puts the built output back; then the rule
    settles again."""
    settled_rule(tool, tmp_path, " -q")
    good = (tmp_path / "out/sub/b.frag.spv").read_bytes()
    (tmp_path / "out/sub/b.frag.spv").unlink()
    assert "RAN" in run(tool, tmp_path)
    assert (tmp_path / "out/sub/b.frag.spv").read_bytes() == good
    assert "RAN" not in run(tool, tmp_path)
    time.sleep(0.02)
    (tmp_path / "out/sub/b.frag.spv").write_bytes(b"not SPIR-V")
    assert "RAN" in run(tool, tmp_path)
    assert (tmp_path / "out/sub/b.frag.spv").read_bytes() == good
    assert "RAN" not in run(tool, tmp_path)
