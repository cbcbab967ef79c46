"""The project is found from the sources, as black and ruff find theirs, so a
build run from a CMake build folder is the same build as one from the root."""
from __future__ import annotations

import json
import os

from support import cli, write

FRAG = ("#version 450\n#include \"common/c.glsl\"\nlayout(location = 0) out vec4 o;\n"
        "void main() {{\n#if defined(ALPHA) && ALPHA\n  o = vec4(f() * 0.5);\n#else\n  o = vec4({v});\n#endif\n}}\n")
CONFIG = 'src = "shaders"\nout = "build/shaders"\npermutations = { "pass.frag" = { ALPHA = [0, 1] } }\n'


def clone(root):
    write(root, {"himalaya-shaderc.toml": CONFIG, "shaders/common/c.glsl": "float f() { return 1.0; }\n",
                 "shaders/pass.frag": FRAG.format(v="f()"), "shaders/other.frag": FRAG.format(v="2.0")})
    (root / ".git").mkdir()
    (root / "build/cmake").mkdir(parents=True)
    return root


def build(cwd, *args):
    p = cli("build", "--json", *args, cwd=cwd, check_rc=0)
    doc = json.loads(p.stdout)
    return doc["summary"], {s["output"].rsplit("/", 1)[-1]: s["key"] for s in doc["shaders"]}


def manifest(root):
    return (root / "build/shaders/manifest.json").read_bytes()


def test_same_build_from_the_root_and_from_a_cmake_build_folder(tmp_path):
    remote = tmp_path / "remote"
    remote.mkdir()
    a = clone(tmp_path / "a")
    sa, keys_a = build(a, "--remote", f"file://{remote}")
    assert sa["compiled"] == 3 and set(keys_a) == {"other.frag.spv", "pass.frag.ALPHA-0.spv", "pass.frag.ALPHA-1.spv"}
    b = clone(tmp_path / "b")
    sb, keys_b = build(b / "build/cmake", "../../shaders", "-o", "../../build/shaders", "--remote", f"file://{remote}")
    assert (sb["compiled"], sb["cached"]) == (0, 3), sb        # remote hits: the keys are the same
    assert keys_b == keys_a
    assert manifest(b) == manifest(a)
    assert (b / "cache").is_dir() and not (b / "build/cmake/cache").exists()   # the project's cache
    # absolute paths from anywhere: still the same build (and a local hit)
    sc, keys_c = build(tmp_path, str(b / "shaders"), "-o", str(b / "build/shaders"))
    assert (sc["compiled"], keys_c) == (0, keys_a)
    assert manifest(b) == manifest(a)
    assert str(tmp_path) not in manifest(b).decode()


def test_project_dir_and_config_options(tmp_path):
    a = clone(tmp_path / "a")
    _, keys_a = build(a)
    # no config, no VCS marker: --project-dir names the project
    b = clone(tmp_path / "b")
    (b / "himalaya-shaderc.toml").unlink()
    os.rmdir(b / ".git")
    write(b, {"conf/shaders.toml": CONFIG.replace('"shaders"', '"../shaders"').replace('"build/', '"../build/')})
    s, keys_b = build(tmp_path, "--config", str(b / "conf/shaders.toml"), "--project-dir", str(b))
    assert keys_b == keys_a and manifest(b) == manifest(a)
    p = cli("build", "--config", str(b / "nothere.toml"), real=True, cwd=b, check_rc=2)
    assert "nothere.toml: no such file" in p.stderr


def test_vcs_root_is_the_project_without_a_config(tmp_path):
    a = clone(tmp_path / "a")
    (a / "himalaya-shaderc.toml").unlink()
    b = clone(tmp_path / "b")
    (b / "himalaya-shaderc.toml").unlink()
    _, keys_a = build(a, "shaders")
    _, keys_b = build(b / "build/cmake", "../../shaders", "-o", "../../build/shaders", "--cache-dir", "../../cache")
    assert keys_b == keys_a
    assert manifest(b) == manifest(a)


def test_without_config_or_vcs_the_working_folder_is_the_project(tmp_path):
    a = clone(tmp_path / "a")
    (a / "himalaya-shaderc.toml").unlink()
    os.rmdir(a / ".git")
    _, keys_default = build(a)
    _, keys_named = build(a, "shaders")
    assert keys_named == keys_default
    assert json.loads(manifest(a))["outputs"]["other.frag.spv"]["source"] == "shaders/other.frag"


def test_a_config_beside_the_sources_takes_the_vcs_root_as_the_project(tmp_path):
    """``--config conf/shaders.toml`` with ``src = "../shaders"``: the
    sources lie outside the config's folder, so the project is the nearest
    VCS root above it that holds them, and no absolute path enters a key or
    the manifest. Without one, a warning names --project-dir."""
    a = clone(tmp_path / "a")
    _, keys_a = build(a)
    b = clone(tmp_path / "b")
    (b / "himalaya-shaderc.toml").unlink()
    write(b, {"conf/shaders.toml": CONFIG.replace('"shaders"', '"../shaders"').replace('"build/', '"../build/')})
    p = cli("build", "--json", "--config", str(b / "conf/shaders.toml"), "--cache-dir", str(b / "cache"),
            cwd=tmp_path, check_rc=0)
    doc = json.loads(p.stdout)
    assert {s["output"].rsplit("/", 1)[-1]: s["key"] for s in doc["shaders"]} == keys_a
    assert manifest(b) == manifest(a) and str(tmp_path) not in manifest(b).decode()
    assert not doc["summary"]["warnings"], doc["summary"]["warnings"]
    metas = [m.read_text() for m in (b / "cache").rglob("*.meta")]
    assert metas and not any(str(tmp_path) in m for m in metas)
    # no VCS root holds both: the config's folder stays the project, and a warning says what to do
    os.rmdir(b / ".git")
    p = cli("build", "--config", str(b / "conf/shaders.toml"), cwd=tmp_path, check_rc=0)
    assert ("warning: b/shaders lies outside the project b/conf (the config file's folder), so its "
            f"absolute path enters cache keys and the manifest; pass --project-dir with a folder that holds "
            "both") in p.stderr, p.stderr


def test_a_config_src_array_of_non_paths_is_a_config_error(tmp_path):
    # found by tests/test_fuzz.py: the project search read src before its elements were checked
    (tmp_path / "himalaya-shaderc.toml").write_text('\nsrc = [false]\n')
    p = cli("build", cwd=tmp_path, check_rc=2)
    assert "himalaya-shaderc.toml:2: 'src' must be a path or an array of paths (strings)" in p.stderr, p.stderr
