"""Permutations that change nothing: variants of one source whose SPIR-V is
byte-identical are reported, stored once in the cache, and with --scene
mapped to one output through the manifest."""
from __future__ import annotations

import json
import os
from pathlib import Path

from support import cli, cli_json, write

# QUALITY changes the code; DEAD is never read
FRAG = """#version 450
layout(location = 0) out vec4 o;
void main() { o = vec4(float(QUALITY)); }
"""
COMP = """#version 450
layout(local_size_x = 1) in;
layout(set = 0, binding = 0) buffer B { float x[]; } b;
void main() { b.x[0] = 1.0; }
"""


def tree(root: Path) -> None:
    write(root, {"src/a.frag": FRAG,
                 "himalaya-shaderc.toml": 'permutations = { "a.frag" = { QUALITY = [1, 2], DEAD = [0, 1] } }\n'})


def test_dead_axis_reported_and_stored_once_real_axis_not(tmp_path: Path) -> None:
    tree(tmp_path)
    p = cli("build", "src", "-o", "out", "--cache-dir", "c", cwd=tmp_path, check_rc=0)
    assert ("identical SPIR-V: out/a.frag.DEAD-0.QUALITY-1.spv = out/a.frag.DEAD-1.QUALITY-1.spv; "
            "out/a.frag.DEAD-0.QUALITY-2.spv = out/a.frag.DEAD-1.QUALITY-2.spv") in p.stderr
    doc = cli_json("src", "-o", "out", "--cache-dir", "c", cwd=tmp_path, check_rc=0)
    assert doc["summary"]["identical_variants"] == [
        ["out/a.frag.DEAD-0.QUALITY-1.spv", "out/a.frag.DEAD-1.QUALITY-1.spv"],
        ["out/a.frag.DEAD-0.QUALITY-2.spv", "out/a.frag.DEAD-1.QUALITY-2.spv"]]
    blobs = {}
    for s in doc["shaders"]:
        key = s["key"]
        blobs[Path(s["output"]).name] = os.stat(tmp_path / "c" / key[:2] / f"{key}.spv")
    inode = {name: (st.st_dev, st.st_ino) for name, st in blobs.items()}
    # the dead axis: one blob for both entries; the real axis: two blobs
    assert inode["a.frag.DEAD-0.QUALITY-1.spv"] == inode["a.frag.DEAD-1.QUALITY-1.spv"]
    assert inode["a.frag.DEAD-0.QUALITY-2.spv"] == inode["a.frag.DEAD-1.QUALITY-2.spv"]
    assert inode["a.frag.DEAD-0.QUALITY-1.spv"] != inode["a.frag.DEAD-0.QUALITY-2.spv"]
    assert len(set(inode.values())) == 2
    # every output is still written without --scene
    assert sorted(f.name for f in (tmp_path / "out").glob("*.spv")) == sorted(inode)
    verify = cli("cache", "verify", "--cache-dir", "c", real=True, cwd=tmp_path, check_rc=0)
    assert "Traceback" not in verify.stderr


def test_scene_maps_identical_variants_to_one_output(tmp_path: Path) -> None:
    write(tmp_path, {"src/c.comp": COMP, "src/scene.toml":
                     '[layouts.l]\nbindings = [{ binding = 0, type = "storage_buffer", stages = ["compute"] }]\n'
                     '[[compute]]\nname = "a"\nshader = { path = "c.comp", defines = { DEAD = 0 } }\nlayouts = ["l"]\n'
                     '[[compute]]\nname = "b"\nshader = { path = "c.comp", defines = { DEAD = 1 } }\nlayouts = ["l"]\n'})
    p = cli("build", "--scene", "src/scene.toml", "-o", "out", "--cache-dir", "c", cwd=tmp_path,
            check_rc=0)
    assert ("identical SPIR-V: out/c.comp.DEAD-0.spv = out/c.comp.DEAD-1.spv (--scene: one output, "
            "the manifest maps out/c.comp.DEAD-1.spv to it)") in p.stderr
    assert sorted(f.name for f in (tmp_path / "out").glob("*.spv")) == ["c.comp.DEAD-0.spv"]
    manifest = json.loads((tmp_path / "out" / "manifest.json").read_text())["outputs"]
    assert manifest["c.comp.DEAD-1.spv"]["same_as"] == "c.comp.DEAD-0.spv"
    assert manifest["c.comp.DEAD-1.spv"]["xxh3"] == manifest["c.comp.DEAD-0.spv"]["xxh3"]
    assert "same_as" not in manifest["c.comp.DEAD-0.spv"]
    before = (tmp_path / "out" / "manifest.json").stat().st_mtime_ns
    doc = cli_json("--scene", "src/scene.toml", "-o", "out", "--cache-dir", "c", cwd=tmp_path,
                   check_rc=0)
    assert {s["output"] for s in doc["shaders"]} == {"out/c.comp.DEAD-0.spv"}   # where the SPIR-V is
    assert (tmp_path / "out" / "manifest.json").stat().st_mtime_ns == before
    assert sorted(f.name for f in (tmp_path / "out").glob("*.spv")) == ["c.comp.DEAD-0.spv"]
    cli("build", "--scene", "src/scene.toml", "-o", "out", "--cache-dir", "c", "--check",
        cwd=tmp_path, check_rc=0)
    # a plain build of the tree writes both files again, and no entry maps
    cli("build", "src", "-o", "out", "--cache-dir", "c", "-D", "DEAD=0", cwd=tmp_path, check_rc=0)
    manifest = json.loads((tmp_path / "out" / "manifest.json").read_text())["outputs"]
    assert not any("same_as" in e for e in manifest.values())
