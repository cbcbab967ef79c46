"""SIGTERM and SIGHUP stop a build as Ctrl-C does: a line that says what
was kept, the manifest of what was finished, and exit 128 + the signal
(143, 129). watch's start-up build stops the same way."""
from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from support import _environment, compute_shaders, write

from himalaya_shaderc.builder.workers import FORK_AT

N = 4 * FORK_AT


def stopped(tmp_path: Path, command: str, sig: signal.Signals) -> tuple[int, str]:
    """``himalaya-shaderc COMMAND s -o o -j 2`` on N shaders, sent ``sig``
    once a few outputs are there: (exit status, stderr)."""
    write(tmp_path, compute_shaders(N))
    p = subprocess.Popen([sys.executable, "-m", "himalaya_shaderc", command, "s", "-o", "o", "-j", "2"],
                         cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         env=_environment(None))
    deadline = time.monotonic() + 60
    while len(list((tmp_path / "o").glob("*.spv"))) < FORK_AT // 2 and time.monotonic() < deadline:
        time.sleep(0.01)
    p.send_signal(sig)
    _, err = p.communicate(timeout=60)
    assert "Traceback" not in err
    return p.returncode, err


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP])
def test_sigterm_and_sighup_stop_a_build_as_ctrl_c_does(tmp_path: Path, sig: signal.Signals) -> None:
    rc, err = stopped(tmp_path, "build", sig)
    assert rc == 128 + sig, err
    said = re.fullmatch(rf"interrupted by {sig.name} after (\d+) of {N} shaders: outputs written so far are "
                        r"complete; the next build does the rest", err.removesuffix("\n"))
    assert said, err
    listed = json.loads((tmp_path / "o" / "manifest.json").read_text())["outputs"]
    assert 0 < len(listed) < N and all((tmp_path / "o" / rel).is_file() for rel in listed)
    assert [q.name for q in (tmp_path / "o").iterdir() if q.name.endswith(".tmp")] == []


def test_sigterm_stops_watchs_start_up_build(tmp_path: Path) -> None:
    rc, err = stopped(tmp_path, "watch", signal.SIGTERM)
    assert rc == 143, err
    assert err.splitlines()[-1].startswith("interrupted by SIGTERM after "), err
    assert "watching" not in err
    assert 0 < len(list((tmp_path / "o").glob("*.spv"))) < N
