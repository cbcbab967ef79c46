"""What a new user's trial of the build found: --check and the tree depfile,
silent skips, paths in messages, counts in the summary, sizes (real CLI)."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from conftest import SHADERS, cli, write


@pytest.fixture
def proj(tmp_path: Path) -> Path:
    shutil.copytree(SHADERS, tmp_path / "P")
    return tmp_path


# ---- --check notices a missing or stale OUT/manifest.json.d ----

def test_check_notices_a_missing_tree_depfile(proj: Path) -> None:
    cli("build", "P", "-o", "od", "--depfile", "-q", cwd=proj, check_rc=0)
    assert json.loads(cli("build", "P", "-o", "od", "--depfile", "--check", "--json", cwd=proj,
                          check_rc=0).stdout)["summary"]["would_change"] == []
    (proj / "od/manifest.json.d").unlink()
    p = cli("build", "P", "-o", "od", "--depfile", "--check", "--json", cwd=proj, check_rc=1)
    assert json.loads(p.stdout)["summary"]["would_change"] == ["manifest.json.d"]
    assert not (proj / "od/manifest.json.d").exists()       # --check writes nothing


def test_check_notices_a_stale_tree_depfile(proj: Path) -> None:
    cli("build", "P", "-o", "od", "--depfile", "-q", cwd=proj, check_rc=0)
    d = proj / "od/manifest.json.d"
    d.write_text(d.read_text().replace("P/forward.frag", "P/old.frag"))
    p = cli("build", "P", "-o", "od", "--depfile", "--check", "--json", cwd=proj, check_rc=1)
    assert json.loads(p.stdout)["summary"]["would_change"] == ["manifest.json.d"]
    assert "P/old.frag" in d.read_text()
