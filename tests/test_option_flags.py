"""The compile flags' on-disk forms are pinned: the cache key bytes, the
``.meta`` flags and the build index fingerprint for one fixed input. The
expected values were computed before the option table existed, so a change
here means the cache format moved (bump FORMAT_VERSION on purpose instead)."""
from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest

from himalaya_shaderc.cache.compiler import CachedShaderCompiler
from himalaya_shaderc.compile.types import CompileOptions, CompileResult
from himalaya_shaderc.stages import ShaderStage

IDENTITY = "glslang|13.1.1|spirv-tools-test"
SOURCE = b"#version 460\nvoid main() {}\n"
# The input defines A twice: the last value wins (variant.last_wins), so the
# key is the one the input without ("A", None) had before that rule.
PINNED_KEY = "a045a710e84accc85b2cf9a1b5365c33fc0dc7e08a6e81510fa3c639faac790c"
PINNED_FLAGS: dict[str, Any] = {
    "target_env": "vulkan1.2", "profile": "debug", "optimize": "size", "strip": False,
    "defines": [["A", ""], ["B", "2"], ["C", "x y"]], "include_roots": ["shaders", "extra"]}
PINNED_FINGERPRINT = "3ed9a3d567cdaa6e04766078e53a069c91aa4c9d12dff49488b07b720672a293"


def _options(project: Path, **over: Any) -> CompileOptions:
    fields: dict[str, Any] = dict(
        include_roots=(project / "shaders", project / "extra"),
        defines=(("B", "2"), ("A", None), ("A", ""), ("C", "x y")),
        target_env="vulkan1.2", profile="debug", optimize="size", strip=None, project_dir=project)
    return CompileOptions(**(fields | over))


def _cached(project: Path, cache_dir: Path, options: CompileOptions) -> CachedShaderCompiler:
    compiler: Any = SimpleNamespace(options=options, identity=IDENTITY, warnings=[])
    return CachedShaderCompiler(compiler, cache_dir, project_dir=project)


@pytest.fixture
def tree(tmp_path: Path) -> Path:
    project = tmp_path / "proj"
    (project / "shaders" / "sub").mkdir(parents=True)
    (project / "extra").mkdir()
    (project / "shaders" / "sub" / "a.frag").write_bytes(SOURCE)
    return project


def test_the_cache_key_is_pinned(tree: Path) -> None:
    cached = _cached(tree, tree / "cache", _options(tree))
    source = tree / "shaders" / "sub" / "a.frag"
    key = cached.key_for(source, ShaderStage.FRAGMENT, SOURCE, tree / "shaders")
    assert key == PINNED_KEY


def test_the_meta_flags_are_pinned(tree: Path) -> None:
    options = _options(tree)
    cached = _cached(tree, tree / "cache", options)
    source = tree / "shaders" / "sub" / "a.frag"
    result = CompileResult(source, ShaderStage.FRAGMENT, b"\x03\x02\x23\x07", [], [], [])
    meta = cached._meta("k" * 32, source, ShaderStage.FRAGMENT, result, {}, options)
    assert meta["flags"] == PINNED_FLAGS


def test_the_index_fingerprint_is_pinned(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import himalaya_shaderc
    from himalaya_shaderc.builder.serve import index_fingerprint
    from himalaya_shaderc.builder.settings import BuildSettings

    monkeypatch.setattr(himalaya_shaderc, "__version__", "0.1.0")
    project = Path("/nonexistent-himalaya-project")     # a fixed path: the fingerprint holds absolute roots
    options = _options(project)
    cached = _cached(project, tmp_path / "cache", options)
    settings = BuildSettings(sources=[project / "shaders"], out_dir=Path("build/shaders"),
                             cache_dir=tmp_path / "cache", options=options)
    assert index_fingerprint(settings, cached) == PINNED_FINGERPRINT


def test_every_compile_option_of_the_table_changes_the_flags(tmp_path: Path) -> None:
    """A row marked ``compile`` reaches CompileOptions and its flags(), so
    the cache key, the .meta and the index all see it."""
    from himalaya_shaderc.options import BY_KEY, COMPILE_KEYS

    base = CompileOptions(project_dir=tmp_path, strip=True, optimize="performance")
    for key in COMPILE_KEYS:
        option = BY_KEY[key]
        values = list(option.choices) if option.choices else [True, False]
        changed = [v for v in values if CompileOptions(**{**vars(base), key: v}).flags() != base.flags()]
        assert changed, f"no value of {key} changes CompileOptions.flags()"


def test_from_config_takes_the_compile_rows(tmp_path: Path) -> None:
    from himalaya_shaderc.config import DEFAULTS

    cfg = {**DEFAULTS, "profile": "debug", "target_env": "vulkan1.4", "optimize": "size", "strip": True,
           "define": [("A", "1")]}
    o = CompileOptions.from_config(cfg, [tmp_path], tmp_path)
    assert o == CompileOptions(include_roots=(tmp_path,), defines=(("A", "1"),), target_env="vulkan1.4",
                               profile="debug", optimize="size", strip=True, project_dir=tmp_path)
