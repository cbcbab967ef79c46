from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

# Subprocess builds must never reach a build server the developer left running:
# every test session gets its own, empty server folder (tests/test_server.py
# starts servers there).
import atexit  # noqa: E402
import tempfile  # noqa: E402

os.environ["HIMALAYA_SHADERC_SERVER_DIR"] = tempfile.mkdtemp(prefix="hs-test-server-")
atexit.register(shutil.rmtree, os.environ["HIMALAYA_SHADERC_SERVER_DIR"], True)

REPO = Path(__file__).resolve().parent.parent
SHADERS = REPO / "shaders"
SHARED = REPO.parent / "shared"
CORPUS = SHARED / "corpus" / "saschawillems-vulkan-glsl"


def _count_shaders() -> int:
    from himalaya_shaderc.stages import stage_of

    return sum(1 for p in SHADERS.rglob("*") if p.is_file() and stage_of(p) is not None)


N_BUNDLED = _count_shaders()   # shaders in the bundled tree (no permutations outside the repo root)


def cli(*args: str, cwd: Path, env: dict[str, str] | None = None, check_rc: int | None = None) -> subprocess.CompletedProcess[str]:
    """Run the real CLI in a subprocess."""
    e = dict(os.environ)
    e.pop("FORCE_COLOR", None)
    e["NO_COLOR"] = "1"
    if env:
        e.update(env)
    p = subprocess.run([sys.executable, "-m", "himalaya_shaderc", *args], cwd=cwd, capture_output=True,
                       text=True, env=e, timeout=600)
    if check_rc is not None:
        assert p.returncode == check_rc, f"rc={p.returncode}\nstdout:\n{p.stdout}\nstderr:\n{p.stderr}"
    assert "Traceback" not in p.stderr, p.stderr
    return p


def cli_json(*args: str, cwd: Path, check_rc: int | None = None) -> dict:
    p = cli("build", "--json", *args, cwd=cwd, check_rc=check_rc)
    return json.loads(p.stdout)


def wheel_glslang_validator() -> str | None:
    from himalaya_shaderc.compile.native_libs import cmeel_prefix

    prefix = cmeel_prefix()
    if prefix is None:
        return None
    b = prefix / "bin" / "glslangValidator"
    return str(b) if b.exists() else None


@pytest.fixture
def project(tmp_path: Path) -> Path:
    """A copy of the bundled shaders/ tree in a fresh project folder."""
    shutil.copytree(SHADERS, tmp_path / "shaders")
    return tmp_path


def write(root: Path, files: dict[str, str | bytes]) -> Path:
    for rel, text in files.items():
        p = root / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(text, bytes):
            p.write_bytes(text)
        else:
            p.write_text(text)
    return root
