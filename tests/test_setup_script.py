"""scripts/setup.sh waits for another apt-get instead of failing at once."""
from __future__ import annotations

import re
import shutil
import subprocess
import threading
import time
from pathlib import Path

import pytest

from support import REPO

WAITING = REPO / "scripts/apt-get-waiting"


def test_every_apt_get_of_setup_goes_through_the_waiting_wrapper() -> None:
    lines = [ln for ln in (REPO / "scripts/setup.sh").read_text().splitlines()
             if re.search(r"\bapt-get\b", ln) and not ln.lstrip().startswith("#")]
    assert lines and all("scripts/apt-get-waiting " in ln for ln in lines), lines


def _private_apt(tmp: Path) -> list[str]:
    """apt options for a private state (lists, dpkg status, cache): no system lock, no network."""
    for d in ("lists/partial", "none", "cache/archives/partial", "dpkg"):
        (tmp / d).mkdir(parents=True, exist_ok=True)
    shutil.copy("/var/lib/dpkg/status", tmp / "dpkg/status")
    return ["-o", f"Dir::State::Lists={tmp}/lists", "-o", "Dir::Etc::sourcelist=/dev/null",
            "-o", f"Dir::Etc::sourceparts={tmp}/none", "-o", f"Dir::Cache={tmp}/cache",
            "-o", f"Dir::State::status={tmp}/dpkg/status"]


def _hold(lock: Path, seconds: float) -> threading.Thread:
    """Hold ``lock`` as apt does (an fcntl lock) for ``seconds``, from a child process."""
    ready = threading.Event()

    def run() -> None:
        p = subprocess.Popen(["python3", "-c", "import fcntl, os, sys, time\n"
                              f"fd = os.open({str(lock)!r}, os.O_RDWR | os.O_CREAT, 0o640)\n"
                              "fcntl.lockf(fd, fcntl.LOCK_EX); print('held', flush=True)\n"
                              f"time.sleep({seconds})\n"], stdout=subprocess.PIPE, text=True)
        assert p.stdout is not None
        p.stdout.readline()
        ready.set()
        p.wait()

    t = threading.Thread(target=run)
    t.start()
    assert ready.wait(10)
    return t


@pytest.mark.parametrize("command,lock", [(["update", "-qq"], "lists/lock"),
                                          (["install", "-y", "-qq"], "dpkg/lock-frontend")])
def test_apt_get_waiting_waits_for_a_held_lock(tmp_path: Path, command: list[str], lock: str) -> None:
    opts = _private_apt(tmp_path)
    held = _hold(tmp_path / lock, 3)
    bare = subprocess.run(["apt-get", *opts, *command], capture_output=True, text=True)
    assert bare.returncode == 100 and "Could not get lock" in bare.stderr, bare.stderr    # what setup.sh met
    start = time.monotonic()
    p = subprocess.run(["bash", str(WAITING), *opts, *command], capture_output=True, text=True, timeout=120)
    took = time.monotonic() - start
    held.join()
    assert p.returncode == 0, p.stderr
    assert took > 1.5, took          # it waited for the lock rather than failing
    assert "Could not get lock" not in p.stderr


def test_apt_get_waiting_passes_other_failures_through_at_once(tmp_path: Path) -> None:
    start = time.monotonic()
    p = subprocess.run(["bash", str(WAITING), *_private_apt(tmp_path), "install", "-y", "-qq", "no-such-package-x"],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 100 and "Unable to locate package no-such-package-x" in p.stderr, p.stderr
    assert time.monotonic() - start < 10
