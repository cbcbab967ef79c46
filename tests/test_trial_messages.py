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


# ---- nothing named like a shader is skipped without a word ----

def test_a_broken_symlink_and_a_folder_named_like_shaders_are_warned_of(tmp_path: Path) -> None:
    write(tmp_path, {"s/ok.frag": "#version 450\nvoid main() {}\n", "s/dir.frag/inner.comp":
                     "#version 450\nlayout(local_size_x = 1) in;\nvoid main() {}\n"})
    (tmp_path / "s/broken.frag").symlink_to("nowhere.frag")
    p = cli("build", "s", "-o", "o", cwd=tmp_path, check_rc=0)
    assert "warning: s/broken.frag: a symlink to nowhere.frag, which does not exist; not built" in p.stderr
    assert "warning: s/dir.frag: a folder named like a shader; searched for shaders, not built" in p.stderr
    assert "2 compiled" in p.stderr       # ok.frag and dir.frag/inner.comp
    j = json.loads(cli("build", "s", "-o", "o", "--json", cwd=tmp_path, check_rc=0).stdout)
    assert sorted(j["summary"]["warnings"]) == [
        "s/broken.frag: a symlink to nowhere.frag, which does not exist; not built",
        "s/dir.frag: a folder named like a shader; searched for shaders, not built"]
