"""``mypy --strict`` over the packages that have been made clean (mypy as
pinned in requirements.lock). A package joins the list once it passes."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent

STRICT = ["himalaya_shaderc/builder", "himalaya_shaderc/cache"]


@pytest.mark.slow
def test_mypy_strict_is_clean(tmp_path: Path) -> None:
    # one mypy run over every package in the list: each run analyses the
    # standard library and the shared modules again, so one run per package
    # would only repeat that
    p = subprocess.run([sys.executable, "-m", "mypy", "--strict", "--cache-dir", str(tmp_path / "mypy"), *STRICT],
                       cwd=REPO, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stdout + p.stderr
