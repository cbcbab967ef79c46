"""A remote that misbehaves never fails, hangs or leaks from a build: a
fake Redis on loopback (fake_redis.py) that trickles, stalls under the
timeout, or answers garbage, and URLs whose password holds an ``@``."""
from __future__ import annotations

import json
import shutil
import sys
import time
from pathlib import Path

import pytest

from fake_redis import FakeRedis
from support import N_BUNDLED, SHADERS, run_subprocess

BUDGET = 2.0


def project(root: Path, budget: float | None = BUDGET) -> Path:
    shutil.copytree(SHADERS, root / "shaders")
    if budget is not None:
        (root / "himalaya-shaderc.toml").write_text(f"remote_budget = {budget}\n")
    return root


def build(root: Path, url: str, timeout: float = 60) -> tuple[dict, str, float]:
    t0 = time.monotonic()
    p = run_subprocess([sys.executable, "-m", "himalaya_shaderc", "build", "shaders", "--json", "--remote", url],
                       cwd=root, timeout=timeout)
    took = time.monotonic() - t0
    assert p.returncode == 0, p.stderr
    assert "Traceback" not in p.stderr, p.stderr
    return json.loads(p.stdout), p.stderr, took


def remote_warnings(doc: dict) -> list[str]:
    return [w for w in doc["summary"]["warnings"] if "remote" in w]


def local_build_seconds(root: Path) -> float:
    """The same build with no remote: what the remote may add to."""
    t0 = time.monotonic()
    p = run_subprocess([sys.executable, "-m", "himalaya_shaderc", "build", "shaders", "-q", "--cache-dir", "c2",
                        "-o", "out2"], cwd=root)
    assert p.returncode == 0, p.stderr
    return time.monotonic() - t0


@pytest.mark.parametrize("fake", [dict(trickle=0.5), dict(delay=0.95)], ids=["trickle", "under-the-timeout"])
def test_a_slow_remote_costs_a_build_at_most_its_budget(tmp_path: Path, fake: dict) -> None:
    root = project(tmp_path)
    with FakeRedis(**fake) as srv:
        doc, _, took = build(root, srv.url)
    assert doc["summary"]["failed"] == 0 and doc["summary"]["compiled"] == N_BUNDLED
    warns = remote_warnings(doc)
    assert len(warns) == 1 and f"{BUDGET:g} s" in warns[0] and "remote_budget" in warns[0], warns
    # bench/reliability.py holds the bound to +1 s on a quiet machine; a shared one needs slack, still far
    # below the hang (trickle) or the 13 s of 0.95 s answers that this build made before the budget
    assert took < local_build_seconds(root) + BUDGET + 2.0, took


@pytest.mark.parametrize("password", [None, "pw"], ids=["no-auth", "auth"])
def test_a_malformed_reply_is_one_warning_and_a_local_build(tmp_path: Path, password: str | None) -> None:
    root = project(tmp_path, budget=None)
    with FakeRedis(reply=b":12\r\n") as srv:
        url = srv.url if password is None else srv.url.replace("redis://", f"redis://u:{password}@")
        doc, err, _ = build(root, url)
    assert doc["summary"]["failed"] == 0 and doc["summary"]["compiled"] == N_BUNDLED
    assert len(list((root / "build/shaders").rglob("*.spv"))) == N_BUNDLED
    warns = remote_warnings(doc)
    assert len(warns) == 1 and "unexpected reply" in warns[0], warns


def test_remote_budget_must_be_positive_seconds(tmp_path: Path) -> None:
    root = project(tmp_path, budget=0)
    p = run_subprocess([sys.executable, "-m", "himalaya_shaderc", "build", "shaders"], cwd=root)
    assert p.returncode == 2 and "'remote_budget' must be a positive number of seconds" in p.stderr, p.stderr


@pytest.mark.parametrize("url, shown", [
    ("redis://u:p@ss@host:6379/0", "redis://***@host:6379/0"),
    ("redis://:a@b@c@host/1", "redis://***@host/1"),
    ("rediss://u:pw@host", "rediss://***@host"),
    ("redis://host:6379/0?password=hunter2&db=1", "redis://host:6379/0?password=***&db=1"),
    ("redis://host:6379/0", "redis://host:6379/0"),
    ("file:///shared/a@b/cache", "file:///shared/a@b/cache"),
])
def test_redact_hides_the_whole_password(url: str, shown: str) -> None:
    from himalaya_shaderc.cache.remote import redact

    assert redact(url) == shown


def test_a_password_with_an_at_sign_never_shows(tmp_path: Path) -> None:
    root = project(tmp_path, budget=None)
    with FakeRedis(reply=b"-WRONGPASS invalid username-password pair\r\n") as srv:
        doc, err, _ = build(root, srv.url.replace("redis://", "redis://u:p@ss@"))
    warns = remote_warnings(doc)
    assert len(warns) == 1 and "rejected the credentials" in warns[0], warns
    assert "ss@" not in err + json.dumps(doc) and "***@127.0.0.1" in warns[0]
