"""scripts/setup.sh waits for another apt-get instead of failing at once,
and makes .venv from an interpreter every user can run."""
from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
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


VENV_PYTHON = REPO / "scripts/venv-python"


def test_setup_makes_the_venv_from_the_interpreter_venv_python_picks() -> None:
    lines = [ln.strip() for ln in (REPO / "scripts/setup.sh").read_text().splitlines()
             if re.search(r"-m venv\b", ln) and not ln.lstrip().startswith("#")]
    assert lines == ['"$PYTHON" -m venv --clear .venv'], lines
    assert "PYTHON=$(bash scripts/venv-python)" in (REPO / "scripts/setup.sh").read_text()


@pytest.mark.skipif(not Path("/usr/bin/python3").is_file(), reason="no /usr/bin/python3")
def test_venv_python_passes_over_a_first_python3_others_cannot_run(tmp_path: Path) -> None:
    """A pyenv-like python3 first on PATH, in a 0700 folder: setup takes
    /usr/bin/python3; one named by HIMALAYA_SHADERC_PYTHON is taken, with a
    warning that other users cannot run it."""
    private = tmp_path / "home"
    private.mkdir(mode=0o700)
    (private / "python3").symlink_to(Path(sys.executable).resolve())
    env = {"PATH": f"{private}:/usr/bin:/bin"}
    p = subprocess.run(["bash", str(VENV_PYTHON)], capture_output=True, text=True, env=env, check=True)
    assert (p.stdout, p.stderr) == ("/usr/bin/python3\n", "")
    env["HIMALAYA_SHADERC_PYTHON"] = str(private / "python3")
    p = subprocess.run(["bash", str(VENV_PYTHON)], capture_output=True, text=True, env=env, check=True)
    assert p.stdout == f"{private / 'python3'}\n"
    assert f"is under {private}, which other users cannot enter or run" in p.stderr, p.stderr


def _others_can_enter(path: Path) -> bool:
    return all(os.stat(p).st_mode & 0o001 for p in [path, *path.parents])


@pytest.mark.skipif(os.geteuid() != 0 or not shutil.which("setpriv"), reason="needs root and setpriv")
@pytest.mark.skipif(not _others_can_enter(REPO), reason="the checkout itself is closed to other users")
def test_another_user_can_run_the_tool_from_the_venv() -> None:
    """The .venv setup made runs for nobody (it linked to a python3 in
    root's 0700 home: Permission denied)."""
    # through env: setpriv's own exec of the path is not refused as nobody's is
    p = subprocess.run(["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups", "/usr/bin/env",
                        str(REPO / ".venv/bin/python"), "-m", "himalaya_shaderc", "--version"],
                       capture_output=True, text=True, cwd="/tmp", env={"PATH": "/usr/bin:/bin", "HOME": "/tmp"})
    assert p.returncode == 0, p.stderr
    assert p.stdout.startswith("himalaya-shaderc"), p.stdout
