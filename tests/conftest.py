"""Fixtures and the test session's environment. Shared helpers live in
tests/support.py (import them from there, never from this file)."""
from __future__ import annotations

import atexit
import os
import shutil
import tempfile
from pathlib import Path

import pytest

from support import SHADERS

# Subprocess builds must never reach a build server the developer left running:
# every test session gets its own, empty server folder (tests/test_server.py
# starts servers there).
os.environ["HIMALAYA_SHADERC_SERVER_DIR"] = tempfile.mkdtemp(prefix="hs-test-server-")
atexit.register(shutil.rmtree, os.environ["HIMALAYA_SHADERC_SERVER_DIR"], True)


@pytest.fixture
def project(tmp_path: Path) -> Path:
    """A copy of the bundled shaders/ tree in a fresh project folder."""
    shutil.copytree(SHADERS, tmp_path / "shaders")
    return tmp_path
