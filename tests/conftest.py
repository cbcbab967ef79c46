"""Fixtures and the test session's environment. Shared helpers live in
tests/support.py (import them from there, never from this file)."""
from __future__ import annotations

import atexit
import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import pytest

from support import CORPUS, DATA, SHADERS, cli

# Subprocess builds must never reach a build server the developer left running:
# every test session gets its own, empty server folder (tests/test_server.py
# starts servers there).
os.environ["HIMALAYA_SHADERC_SERVER_DIR"] = tempfile.mkdtemp(prefix="hs-test-server-")
atexit.register(shutil.rmtree, os.environ["HIMALAYA_SHADERC_SERVER_DIR"], True)


def pytest_xdist_auto_num_workers(config: pytest.Config) -> int:
    """``-n auto``: half as many workers again as cores. Many tests spend
    much of their time waiting (on a subprocess, a sleep, a timeout), and
    an extra worker runs meanwhile."""
    cores = len(os.sched_getaffinity(0))
    return cores + max(1, cores // 2)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Tests marked ``slow`` and grouped tests (one worker runs a group in
    a row) first, the rest in file order: xdist hands out work in this
    order, so the short tests fill the gaps at the end instead of one long
    test running alone on one core."""
    items.sort(key=lambda i: i.get_closest_marker("slow") is None and i.get_closest_marker("xdist_group") is None)


@pytest.fixture
def project(tmp_path: Path) -> Path:
    """A copy of the bundled shaders/ tree in a fresh project folder."""
    shutil.copytree(SHADERS, tmp_path / "shaders")
    return tmp_path


@pytest.fixture(scope="session")
def bundled_shader_cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A cache folder holding the compiled shaders (and their variants) of
    the bundled tree, its pipelines.toml and tests/data's classic one, made
    once per test process: only shader entries, no pipeline results or
    build index, so a project that starts with it compiles nothing it has
    not changed and still runs every pipeline on the device."""
    folder = tmp_path_factory.mktemp("bundled-cache")
    shutil.copytree(SHADERS, folder / "shaders")
    for toml in (SHADERS / "pipelines.toml", DATA / "pipelines_classic.toml"):
        shutil.copyfile(toml, folder / "shaders" / "pipelines.toml")
        p = cli("pipelines", "shaders/pipelines.toml", "--force", "-q", cwd=folder)
        assert p.returncode == 0, p.stderr
    cache = folder / "cache"
    for d in cache.iterdir():
        if not (d.is_dir() and len(d.name) == 2):
            shutil.rmtree(d) if d.is_dir() else d.unlink()
    return cache


@pytest.fixture
def warm_project(tmp_path: Path, bundled_shader_cache: Path) -> Path:
    """A ``project`` with ``bundled_shader_cache`` as its cache/: for the
    tests of what comes after the compile (pipelines on the device). A
    module of such tests overrides ``project`` with it."""
    shutil.copytree(SHADERS, tmp_path / "shaders")
    shutil.copytree(bundled_shader_cache, tmp_path / "cache")
    return tmp_path


@pytest.fixture(scope="session")
def corpus_release(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    """One cold release build of the shared corpus per test process, for the
    tests that only read its report and outputs: (folder, ``--json``
    report). The folder holds the outputs in ``rel/`` and the cache in
    ``c/``; a test may add folders of its own beside them. Tests that use
    it are marked ``xdist_group("corpus")``, so one worker builds it once."""
    if not CORPUS.is_dir():
        pytest.skip(f"{CORPUS} is absent (the shared corpus is not checked out beside the repo)")
    folder = tmp_path_factory.mktemp("corpus-release")
    p = cli("build", str(CORPUS), "-o", "rel", "--cache-dir", "c", "--json", cwd=folder)
    assert p.returncode == 1, p.stderr
    doc: dict[str, Any] = json.loads(p.stdout)
    return folder, doc
