"""The lower bounds of pyproject.toml's dependency ranges work: a fresh
virtual environment with each dependency at its floor (``>=X`` as ``==X``,
wheels only) builds the bundled tree with this checkout, and every
third-party name the package imports lazily is there. pip fetches the
floors from the index (PyPI), once per CI run; its cache serves the next."""
from __future__ import annotations

import re
import subprocess
import sys
import sysconfig
import tomllib
from pathlib import Path

import pytest

from support import REPO, SHADERS

# the third-party names the package imports inside functions (cli/output.py, watch.py,
# cache/remote/redis_backend.py, cli/pipelines.py), which a build of the tree does not reach
LAZY = ("import watchfiles, redis; from redis.backoff import NoBackoff; "
        "from redis.connection import Connection, SSLConnection; from rich.console import Console; "
        "from rich.table import Table; from rich.measure import Measurement; from rich.text import Text; "
        "from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn")


def floors() -> list[str]:
    deps = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["dependencies"]
    out = []
    for d in deps:
        m = re.fullmatch(r"([A-Za-z0-9_.-]+)(?:==|>=)([^,]+)(?:,<[^,]+)?", d)
        assert m, f"pyproject.toml: {d!r} is neither NAME==X nor NAME>=X[,<Y]"
        out.append(f"{m.group(1)}=={m.group(2)}")
    return out


def run(cmd: list[str], **kw) -> subprocess.CompletedProcess[str]:  # type: ignore[no-untyped-def]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=600, **kw)
    assert p.returncode == 0, f"{cmd}\nstdout:\n{p.stdout}\nstderr:\n{p.stderr}"
    return p


def test_the_lock_lies_in_the_ranges() -> None:
    from packaging.requirements import Requirement

    lock = dict(line.lower().split("==") for line in (REPO / "requirements.lock").read_text().split())
    for dep in tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["dependencies"]:
        req = Requirement(dep)
        assert req.specifier.contains(lock[req.name.lower()]), (dep, lock[req.name.lower()])


@pytest.mark.slow
def test_the_dependency_floors_build_the_bundled_tree(tmp_path: Path) -> None:
    venv = tmp_path / "venv"
    run([sys.executable, "-m", "venv", "--without-pip", str(venv)])
    py = venv / "bin/python"
    run([sys.executable, "-m", "pip", "--python", str(py), "install", "-q", "--disable-pip-version-check",
         "--only-binary", ":all:", *floors()])
    listed = run([sys.executable, "-m", "pip", "--python", str(py), "list", "--format=freeze"]).stdout.lower()
    for pin in floors():
        name, version = pin.lower().split("==")
        assert re.search(rf"^{re.escape(name)}=={re.escape(version)}(\.0)*$", listed, re.M), (pin, listed)
    site = run([str(py), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"]).stdout.strip()
    assert site != sysconfig.get_path("purelib")
    (Path(site) / "this-checkout.pth").write_text(f"{REPO}\n")        # the package and its built extension
    p = run([str(py), "-m", "himalaya_shaderc", "build", str(SHADERS), "-o", str(tmp_path / "out"),
             "--cache-dir", str(tmp_path / "cache"), "-j1"], cwd=tmp_path)
    assert " 0 failed, 0 warnings" in p.stderr, p.stderr
    assert len(list((tmp_path / "out").rglob("*.spv"))) >= 18
    run([str(py), "-c", LAZY])
