"""Changing any one input changes the key (black test_cache_key, ccache k_format_version)."""
from __future__ import annotations

import dataclasses

from himalaya_shaderc.cache import key as keymod

FLAGS = dict(target_env="vulkan1.3", profile="release", optimize="performance", strip=True,
             defines=[["A", "1"]], include_roots=["shaders"])
FLAG_VARIANTS = dict(target_env="vulkan1.2", profile="debug", optimize="size", strip=False,
                     defines=[["A", "2"]], include_roots=["shaders", "extra"])
BASE = dict(identity="glslang|13.1.1|opt", stage="frag", flags=FLAGS,
            source_path="forward.frag", source=b"#version 460\nvoid main(){}\n")
VARIANTS = dict(identity="glslang|13.1.2|opt", stage="vert",
                source_path="sub/forward.frag", source=b"#version 460\nvoid main(){ }\n")


def test_each_input_changes_the_key():
    base = keymod.cache_key(**BASE)
    assert len(base) == 64  # BLAKE3, 256 bits
    seen = {base}
    changes = [{name: value} for name, value in VARIANTS.items()]
    changes += [{"flags": {**FLAGS, name: value}} for name, value in FLAG_VARIANTS.items()]
    for change in changes:
        k = keymod.cache_key(**{**BASE, **change})
        assert k not in seen, f"changing {change} did not change the key"
        seen.add(k)


def _flags(**over):
    from pathlib import Path

    from himalaya_shaderc.compile.types import CompileOptions

    return CompileOptions(project_dir=Path("/p"), **over).flags()


def test_define_without_value_differs_from_empty_value():
    a = keymod.cache_key(**{**BASE, "flags": _flags(defines=(("A", None),))})
    b = keymod.cache_key(**{**BASE, "flags": _flags(defines=(("A", ""),))})
    assert a != b


def test_define_order_does_not_matter():
    a = keymod.cache_key(**{**BASE, "flags": _flags(defines=(("A", "1"), ("B", "2")))})
    b = keymod.cache_key(**{**BASE, "flags": _flags(defines=(("B", "2"), ("A", "1")))})
    assert a == b


def test_format_version_changes_the_key(monkeypatch):
    base = keymod.cache_key(**BASE)
    monkeypatch.setattr(keymod, "FORMAT_VERSION", keymod.FORMAT_VERSION + 1)
    assert keymod.cache_key(**BASE) != base


def test_profiles_have_distinct_entries(project):
    from himalaya_shaderc import CachedShaderCompiler, CompileOptions, ShaderCompiler

    keys = set()
    for profile in ("debug", "release"):
        opts = CompileOptions(include_roots=(project / "shaders",), project_dir=project, profile=profile)
        c = CachedShaderCompiler(ShaderCompiler(opts), project / "cache")
        src = project / "shaders/forward.frag"
        keys.add(c.key_for(src, c.compiler.compile_from_file(src).stage, src.read_bytes(), project / "shaders"))
    assert len(keys) == 2


def test_key_has_no_absolute_path(tmp_path, project):
    """Two checkouts at different paths compute the same key."""
    import shutil

    from himalaya_shaderc import CachedShaderCompiler, CompileOptions, ShaderCompiler
    from himalaya_shaderc.stages import ShaderStage

    other = tmp_path / "elsewhere" / "clone"
    shutil.copytree(project / "shaders", other / "shaders")
    keys = []
    for root in (project, other):
        opts = CompileOptions(include_roots=(root / "shaders",), project_dir=root)
        c = CachedShaderCompiler(ShaderCompiler(opts), root / "cache")
        src = root / "shaders/rt/closesthit.rchit"
        keys.append(c.key_for(src, ShaderStage.CLOSEST_HIT, src.read_bytes(), root / "shaders"))
    assert keys[0] == keys[1]


def test_entries_of_the_previous_format_are_a_clean_miss(tmp_path):
    """Format 3 (BLAKE3 keys, 64 digits) after format 2 (XXH3-128, 32): a
    build compiles once, counting no rejected entry and printing no
    warning, and cache verify removes the old entries."""
    import json

    from support import cli, cli_json, write

    write(tmp_path, {"s/a.frag": "#version 450\nlayout(location = 0) out vec4 o;\nvoid main() { o = vec4(1.0); }\n"})
    cli("build", "s", "-q", "--cache-dir", "cache", cwd=tmp_path, check_rc=0)
    (meta,) = (tmp_path / "cache").glob("*/*.meta")
    doc = json.loads(meta.read_text())
    old_key = doc["key"][:32]
    old = meta.parent / old_key
    old.with_suffix(".meta").write_text(json.dumps({**doc, "format": 2, "key": old_key}))
    old.with_suffix(".spv").write_bytes(meta.with_suffix(".spv").read_bytes())
    meta.unlink()
    meta.with_suffix(".spv").unlink()
    again = cli_json("s", "--cache-dir", "cache", "-o", "fresh", cwd=tmp_path, check_rc=0)
    assert again["summary"]["compiled"] == 1 and again["summary"]["warnings"] == []
    assert json.loads((tmp_path / "cache/stats.log").read_text().splitlines()[-1])["rejected"] == 0
    verify = json.loads(cli("cache", "verify", "--json", "--cache-dir", "cache", cwd=tmp_path).stdout)
    assert verify["removed"] == 1 and verify["reasons"] == {"unknown .meta format": 1}
    assert not old.with_suffix(".meta").exists()
