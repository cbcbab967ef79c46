"""A new user's first day: outputs, processes and file modes, through the real CLI."""
from __future__ import annotations

import json
import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import N_BUNDLED, SHADERS, write


def run(*args: str, cwd: Path, umask: int = 0o022, rc: int | None = None) -> subprocess.CompletedProcess[str]:
    """The real CLI in a subprocess, under ``umask``."""
    env = dict(os.environ, NO_COLOR="1")
    env.pop("FORCE_COLOR", None)
    p = subprocess.run([sys.executable, "-m", "himalaya_shaderc", *args], cwd=cwd, capture_output=True, text=True,
                       env=env, timeout=600, umask=umask)
    if rc is not None:
        assert p.returncode == rc, f"rc={p.returncode}\nstdout:\n{p.stdout}\nstderr:\n{p.stderr}"
    assert "Traceback" not in p.stderr, p.stderr
    return p


def modes(folder: Path) -> dict[str, int]:
    return {p.relative_to(folder).as_posix(): stat.S_IMODE(p.stat().st_mode) for p in folder.rglob("*")}


@pytest.mark.parametrize("umask,file_mode,dir_mode", [(0o022, 0o644, 0o755), (0o002, 0o664, 0o775)])
def test_files_are_created_as_0666_minus_the_umask(tmp_path: Path, umask: int, file_mode: int, dir_mode: int) -> None:
    import shutil

    shutil.copytree(SHADERS, tmp_path / "shaders")
    run("build", "--depfile", "-q", cwd=tmp_path, umask=umask, rc=0)
    got = modes(tmp_path / "build") | {f"cache/{k}": v for k, v in modes(tmp_path / "cache").items()}
    files = {k for k in got if (tmp_path / k if k.startswith("cache/") else tmp_path / "build" / k).is_file()}
    assert any(k.endswith(".spv.d") for k in files) and any(k.endswith(".meta") for k in files)
    assert "shaders/manifest.json" in files and "cache/stats.log" in files
    assert {k: v for k, v in got.items() if k in files and v != file_mode} == {}
    assert {k: v for k, v in got.items() if k not in files and v != dir_mode} == {}
