"""A build killed before it wrote its manifest still has its new outputs
removed once their shaders are gone: each output is journaled as it is
written (builder/journal.py), and the next build folds the journal in."""
from __future__ import annotations

import json
import signal
import subprocess
from pathlib import Path

import campaigns
from faults import command as fault_command
from support import cli

from himalaya_shaderc.builder.workers import FORK_AT
from himalaya_shaderc.faults import FaultPlan


def _spv(out: Path) -> list[str]:
    return sorted(p.relative_to(out).as_posix() for p in out.rglob("*.spv"))


def killed_serving(root: Path, shaders: int, at: int) -> Path:
    """A build of a tree whose entries are all cached, so that the build's
    own process writes each output, SIGKILLed half-way through its ``at``-th
    output (no depfiles: each write into OUT is an output). Its OUT."""
    campaigns.make_tree(root, shaders=shaders)
    cli("build", "src", "-q", "-o", "warm", cwd=root, check_rc=0)
    out = root / "build" / "shaders"
    p = subprocess.run(fault_command(FaultPlan(kill_at_write=at, kill_under=out), "himalaya_shaderc", "build", "src",
                                     "-q"), cwd=root, capture_output=True)
    assert p.returncode == -signal.SIGKILL, p.stderr
    return out


def test_outputs_of_a_killed_build_are_removed_with_their_shaders(tmp_path: Path) -> None:
    out = killed_serving(tmp_path, 12, 8)
    assert not (out / "manifest.json").exists()
    written = _spv(out)
    assert len(written) == 7, written
    victims = written[:5]
    for rel in victims:
        (tmp_path / "src" / rel.removesuffix(".spv")).unlink()
    cli("build", "src", "-q", cwd=tmp_path, check_rc=0)
    assert set(victims).isdisjoint(_spv(out)), _spv(out)
    assert len(_spv(out)) == 12 - 5
    manifest = json.loads((out / "manifest.json").read_text())["outputs"]
    assert set(manifest) == set(_spv(out))
    assert not list(out.glob(".manifest.journal*"))      # folded into the manifest, then gone


def test_outputs_of_a_build_killed_on_forked_workers_are_removed(tmp_path: Path) -> None:
    r = campaigns.kill_then_delete(tmp_path / "p", trials=2, shaders=FORK_AT + 8, jobs=2)
    assert r["failures"] == [] and r["deleted"] == 10 and r["left"] == 0, r


def test_a_journaled_output_overwritten_by_hand_is_not_removed(tmp_path: Path) -> None:
    """The journal names what the tool wrote: a file that no longer holds
    those bytes is not the tool's to remove."""
    out = killed_serving(tmp_path, 6, 4)
    written = _spv(out)
    assert len(written) == 3, written
    (out / written[0]).write_bytes(b"mine")
    for rel in written:
        (tmp_path / "src" / rel.removesuffix(".spv")).unlink()
    cli("build", "src", "-q", cwd=tmp_path, check_rc=0)
    assert _spv(out).count(written[0]) == 1 and (out / written[0]).read_bytes() == b"mine"
    assert set(written[1:]).isdisjoint(_spv(out))
