"""The remote cache against a real redis-server on loopback (started here,
stopped after), and the file:// backend.

CI installs redis-server (scripts/setup.sh); these tests do not skip.
"""
from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import threading
import time
from pathlib import Path
from typing import Iterator

import pytest

from support import SHADERS, cli, write

PASSWORD = "s3cret-pw"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class RedisServer:
    def __init__(self, tmp: Path, password: str | None = None) -> None:
        self.port = free_port()
        self.password = password
        args = ["redis-server", "--port", str(self.port), "--bind", "127.0.0.1", "--save", "", "--appendonly", "no",
                "--dir", str(tmp), "--maxmemory", "256mb", "--maxmemory-policy", "allkeys-lru"]
        if password:
            args += ["--requirepass", password]
        self.proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        deadline = time.time() + 10
        while time.time() < deadline:
            try:
                socket.create_connection(("127.0.0.1", self.port), 0.2).close()
                break
            except OSError:
                time.sleep(0.02)
        else:
            raise RuntimeError("redis-server did not start")

    def url(self, password: str | None = None, db: int = 0) -> str:
        pw = password if password is not None else self.password
        return f"redis://:{pw}@127.0.0.1:{self.port}/{db}" if pw else f"redis://127.0.0.1:{self.port}/{db}"

    def client(self):  # type: ignore[no-untyped-def]
        import redis

        return redis.Redis(host="127.0.0.1", port=self.port, password=self.password)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)


@pytest.fixture
def server(tmp_path: Path) -> Iterator[RedisServer]:
    s = RedisServer(tmp_path)
    yield s
    s.stop()


def checkout(root: Path) -> Path:
    shutil.copytree(SHADERS, root / "shaders")
    return root


def build(project: Path, *args: str, rc: int = 0, env: dict[str, str] | None = None) -> tuple[dict, str]:
    p = cli("build", "shaders", "--json", *args, cwd=project, check_rc=rc, env=env)
    return json.loads(p.stdout), p.stderr


def outputs(project: Path) -> dict[str, bytes]:
    return {p.relative_to(project / "build").as_posix(): p.read_bytes() for p in (project / "build").rglob("*.spv")}


def stats(project: Path) -> dict:
    return json.loads(cli("cache", "stats", "--json", cwd=project, check_rc=0).stdout)


def test_two_checkouts_at_different_paths_share_through_redis(tmp_path: Path, server: RedisServer) -> None:
    a = checkout(tmp_path / "machine-a" / "work" / "proj")
    b = checkout(tmp_path / "elsewhere" / "b")
    first, _ = build(a, "--remote", server.url())
    assert first["summary"]["compiled"] > 0
    second, _ = build(b, "--remote", server.url())
    assert second["summary"]["compiled"] == 0 and second["summary"]["cached"] == first["summary"]["compiled"]
    sb = stats(b)
    assert sb["remote_hits"] == first["summary"]["compiled"] and sb["remote_rejected"] == 0
    assert sb["remote_bytes_in"] > 0
    assert outputs(a) == outputs(b)
    # back-filled: a third build of b is all local hits, the remote is not asked
    third, _ = build(b, "--remote", server.url())
    assert third["summary"]["cached"] == first["summary"]["compiled"]
    assert stats(b)["remote_hits"] == sb["remote_hits"]
    # no absolute path, user or host name in what travelled
    for key in server.client().keys("*"):
        blob = server.client().get(key)
        assert str(tmp_path).encode() not in blob and b"machine-a" not in blob


def test_env_var_and_read_only(tmp_path: Path, server: RedisServer) -> None:
    a = checkout(tmp_path / "a")
    build(a, "--remote-read-only", env={"HIMALAYA_SHADERC_REMOTE": server.url()})
    assert server.client().dbsize() == 0                       # read-only wrote nothing
    build(checkout(tmp_path / "b"), env={"HIMALAYA_SHADERC_REMOTE": server.url()})
    assert server.client().dbsize() > 0


def test_namespaces_do_not_share(tmp_path: Path, server: RedisServer) -> None:
    a = checkout(tmp_path / "a")
    (a / "himalaya-shaderc.toml").write_text('remote_namespace = "team-a"\n')
    build(a, "--remote", server.url())
    b = checkout(tmp_path / "b")
    (b / "himalaya-shaderc.toml").write_text('remote_namespace = "team-b"\n')
    doc, _ = build(b, "--remote", server.url())
    assert doc["summary"]["cached"] == 0
    assert all(k.startswith((b"team-a:", b"team-b:")) for k in server.client().keys("*"))


def test_poisoned_and_corrupt_entries_are_rejected_and_rebuilt(tmp_path: Path, server: RedisServer) -> None:
    from himalaya_shaderc.cache.remote import pack, unpack

    a = checkout(tmp_path / "a")
    build(a, "--remote", server.url())
    ref = outputs(a)
    r = server.client()
    keys = sorted(r.keys("*"))
    assert len(keys) >= 6
    blobs = {k: r.get(k) for k in keys}
    meta0, spv0 = unpack(blobs[keys[0]])
    # 1. a bit flipped in the SPIR-V
    spv = bytearray(spv0); spv[-5] ^= 1
    r.set(keys[0], pack(meta0, bytes(spv)))
    # 2. a consistent entry whose .meta claims a header content we do not have
    meta1, spv1 = unpack(blobs[keys[1]])
    m = json.loads(meta1)
    if m["includes"]:
        m["includes"][0]["blake3"] = "0" * 64
    else:
        m["probes"] = [m["source"]]          # claims a lookup found nothing where our file is
    r.set(keys[1], pack(json.dumps(m).encode(), spv1))
    # 3. an include path that leaves the project
    meta2, spv2 = unpack(blobs[keys[2]])
    m = json.loads(meta2)
    m["includes"] = [{"path": "../../../etc/passwd", "blake3": "0", "size": 1, "mtime_ns": 1, "ctime_ns": 1}]
    r.set(keys[2], pack(json.dumps(m).encode(), spv2))
    # 4. garbage; 5. another key's entry; 6. a truncated blob
    r.set(keys[3], b"garbage")
    r.set(keys[4], blobs[keys[5]])
    r.set(keys[5], blobs[keys[5]][:40])
    b = checkout(tmp_path / "b")
    doc, err = build(b, "--remote", server.url())
    s = stats(b)
    # the entry made from another header's content is stale, not poisoned: counted apart, no warning
    assert s["remote_rejected"] == 5 and s["remote_stale"] == 1, s
    warns = [w for w in doc["summary"]["warnings"] if "remote" in w]
    assert len(warns) == 1 and "rejected 5 entries" in warns[0], warns
    assert doc["summary"]["compiled"] == 6 and doc["summary"]["failed"] == 0
    assert outputs(b) == ref
    # the good results replaced the bad ones
    c = checkout(tmp_path / "c")
    doc, _ = build(c, "--remote", server.url())
    assert doc["summary"]["compiled"] == 0 and stats(c)["remote_rejected"] == 0


def test_wrong_password_is_one_warning_and_a_local_build(tmp_path: Path) -> None:
    s = RedisServer(tmp_path, password=PASSWORD)
    try:
        a = checkout(tmp_path / "a")
        doc, err = build(a, "--remote", s.url(password="wrong-pw"))
        assert doc["summary"]["failed"] == 0 and doc["summary"]["compiled"] > 0
        warns = [w for w in doc["summary"]["warnings"] if "remote" in w]
        assert len(warns) == 1 and "rejected the credentials" in warns[0]
        assert "wrong-pw" not in err + json.dumps(doc) and "***@" in warns[0]
        assert stats(a)["remote_errors"] >= 1
        assert "wrong-pw" not in (a / "cache" / "stats.log").read_text()
        b = checkout(tmp_path / "b")
        build(b, "--remote", s.url())                  # the right password works
        assert s.client().dbsize() > 0
    finally:
        s.stop()


def test_remote_down_refusing_or_silent_never_fails_a_build(tmp_path: Path) -> None:
    # refused: nothing listens on the port
    a = checkout(tmp_path / "a")
    doc, _ = build(a, "--remote", f"redis://127.0.0.1:{free_port()}/0")
    assert doc["summary"]["failed"] == 0 and len([w for w in doc["summary"]["warnings"] if "remote" in w]) == 1
    # silent: a server that accepts and never answers (a hung Redis)
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(64)
    held: list[socket.socket] = []
    stop = threading.Event()

    def accept() -> None:
        srv.settimeout(0.2)
        while not stop.is_set():
            try:
                held.append(srv.accept()[0])
            except OSError:
                pass

    t = threading.Thread(target=accept, daemon=True)
    t.start()
    try:
        b = checkout(tmp_path / "b")
        t0 = time.time()
        doc, _ = build(b, "--remote", f"redis://127.0.0.1:{srv.getsockname()[1]}/0")
        took = time.time() - t0
    finally:
        stop.set()
        t.join()
        srv.close()
    assert doc["summary"]["failed"] == 0
    warns = [w for w in doc["summary"]["warnings"] if "remote" in w]
    assert len(warns) == 1 and "no answer within 1 s" in warns[0]
    assert took < 8, took                      # one timeout, not one per shader


def test_redis_stopped_in_the_middle_of_a_build(tmp_path: Path) -> None:
    """The server is killed while a build of 300 shaders is writing to it."""
    s = RedisServer(tmp_path)
    write(tmp_path / "p", {f"shaders/g{i}.frag": f"#version 450\nlayout(location = 0) out vec4 o;\n"
                                                 f"void main() {{ o = vec4({i}.0); }}\n" for i in range(300)})
    env = dict(os.environ, NO_COLOR="1")
    import sys

    proc = subprocess.Popen([sys.executable, "-m", "himalaya_shaderc", "build", "shaders", "--json", "--remote", s.url()],
                            cwd=tmp_path / "p", stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    deadline = time.time() + 30
    while time.time() < deadline:
        try:
            if s.client().dbsize() >= 20:
                break
        except Exception:
            pass
        time.sleep(0.01)
    s.stop()
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    doc = json.loads(out)
    assert doc["summary"]["failed"] == 0 and doc["summary"]["compiled"] == 300
    assert len([w for w in doc["summary"]["warnings"] if "remote" in w]) == 1
    assert "Traceback" not in err


def test_file_backend_shares_like_redis(tmp_path: Path) -> None:
    shared = tmp_path / "shared-cache"
    a = checkout(tmp_path / "a")
    first, _ = build(a, "--remote", f"file://{shared}")
    b = checkout(tmp_path / "b")
    second, _ = build(b, "--remote", f"file://{shared}")
    assert second["summary"]["compiled"] == 0 and outputs(a) == outputs(b)


def test_bad_remote_urls_are_clear(tmp_path: Path) -> None:
    a = checkout(tmp_path / "a")
    p = cli("build", "shaders", "--remote", "ftp://user:pw@host/x", real=True, cwd=a, check_rc=2)
    assert "unknown scheme 'ftp'" in p.stderr and "pw" not in p.stderr.replace("pw@", "")
    assert ":pw@" not in p.stderr


def test_redact() -> None:
    from himalaya_shaderc.cache.remote import redact

    assert redact("redis://bob:hunter2@h:6379/0") == "redis://***@h:6379/0"
    assert redact("rediss://:hunter2@h/1") == "rediss://***@h/1"
    assert redact("redis://h:6379/0") == "redis://h:6379/0"


def test_another_branchs_results_are_stale_not_rejected(tmp_path: Path, server: RedisServer) -> None:
    tree = {"shaders/h.glsl": "#define V 1.0\n", **{
        f"shaders/f{i}.frag": f'#version 450\n#include "h.glsl"\nlayout(location = 0) out vec4 o;\n'
                              f"void main() {{ o = vec4(V * {i}.0); }}\n" for i in range(3)}}
    write(tmp_path / "a", tree)
    build(tmp_path / "a", "--remote", server.url())
    write(tmp_path / "b", {**tree, "shaders/h.glsl": "#define V 2.0\n"})     # the other branch's header
    doc, _ = build(tmp_path / "b", "--remote", server.url())
    s = stats(tmp_path / "b")
    assert doc["summary"]["compiled"] == 3 and s["remote_stale"] == 3 and s["remote_rejected"] == 0, s
    assert not [w for w in doc["summary"]["warnings"] if "remote" in w]
    text = cli("cache", "stats", cwd=tmp_path / "b", check_rc=0).stdout
    assert "3 stale (other inputs), 0 rejected" in text, text


def test_remote_key_file_from_the_environment_and_bad_key_files(tmp_path: Path, server: RedisServer) -> None:
    from himalaya_shaderc.cache.remote import unpack

    a = checkout(tmp_path / "a")
    (tmp_path / "k").write_text("0123456789abcdef0123\n")
    build(a, "--remote", server.url(), env={"HIMALAYA_SHADERC_REMOTE_KEY_FILE": str(tmp_path / "k")})
    blobs = [server.client().get(k) for k in server.client().keys("*")]
    assert blobs and all("signature" in json.loads(unpack(b)[0]) for b in blobs)
    # a reader with the same secret in its config (relative to the config file) hits every entry
    b = checkout(tmp_path / "b")
    (b / "keys").mkdir()
    (b / "keys" / "remote.key").write_text("0123456789abcdef0123")
    (b / "himalaya-shaderc.toml").write_text('remote_key_file = "keys/remote.key"\n')
    doc, _ = build(b, "--remote", server.url())
    assert doc["summary"]["compiled"] == 0 and stats(b)["remote_rejected"] == 0
    for content, words in ((None, "cannot be read"), ("short", "holds 5 bytes; a secret needs at least 16")):
        c = checkout(tmp_path / f"c{len(words)}")
        if content is not None:
            (c / "remote.key").write_text(content)
        (c / "himalaya-shaderc.toml").write_text('remote_key_file = "remote.key"\n')
        p = cli("build", "shaders", "--remote", server.url(), cwd=c, check_rc=2)
        assert f"remote_key_file remote.key: {words}" in p.stderr, p.stderr
        assert not (c / "build").exists()


def test_a_read_only_job_verifies_with_the_secret_through_a_get_only_user(tmp_path: Path, server: RedisServer) -> None:
    """docs/cache.md, "Verify without being able to sign": the secret verifies,
    remote_read_only and a Redis user that may only GET keep the job from storing."""
    from himalaya_shaderc.cache.remote import pack, unpack

    key_file = tmp_path / "remote.key"
    key_file.write_text("a-secret-of-at-least-16-bytes")
    env = {"HIMALAYA_SHADERC_REMOTE_KEY_FILE": str(key_file)}
    first, _ = build(checkout(tmp_path / "writer"), "--remote", server.url(), env=env)
    r = server.client()
    r.execute_command("ACL", "SETUSER", "ci-read", "on", ">ci-pw", "~himalaya-shaderc:*", "+get", "+ping")
    ci_url = f"redis://ci-read:ci-pw@127.0.0.1:{server.port}/0"
    keys = sorted(r.keys("*"))
    meta, spv = unpack(r.get(keys[0]))
    forged = {k: v for k, v in json.loads(meta).items() if k != "signature"}
    r.set(keys[0], pack(json.dumps(forged).encode(), spv))           # the writer's entry, its signature gone
    before = {k: r.get(k) for k in keys}
    ci = checkout(tmp_path / "ci")
    doc, _ = build(ci, "--remote", ci_url, "--remote-read-only", env=env)
    assert doc["summary"]["cached"] == first["summary"]["compiled"] - 1 and doc["summary"]["compiled"] == 1
    assert stats(ci)["remote_rejected"] == 1
    assert {k: r.get(k) for k in keys} == before                       # verified, stored nothing
    # without --remote-read-only the tool tries to store, and the server refuses: one warning, a good build
    ci2 = checkout(tmp_path / "ci2")
    doc, _ = build(ci2, "--remote", ci_url, env=env)
    assert doc["summary"]["failed"] == 0 and {k: r.get(k) for k in keys} == before
    assert any("remote" in w and "unusable" in w for w in doc["summary"]["warnings"]), doc["summary"]["warnings"]


def test_entries_with_paths_outside_the_project_are_not_stored(tmp_path: Path, server: RedisServer) -> None:
    """A tree outside the project records absolute include paths, which every
    reader rejects: such entries are not stored, so no reader warns about them."""
    tree = {"lib/h.glsl": "#define V 1.0\n",
            "lib/a.frag": '#version 450\n#include "h.glsl"\nlayout(location = 0) out vec4 o;\nvoid main() { o = vec4(V); }\n',
            "lib/b.frag": "#version 450\nlayout(location = 0) out vec4 o;\nvoid main() { o = vec4(2.0); }\n"}
    write(tmp_path, tree)
    for name in ("p1", "p2"):
        (tmp_path / name).mkdir()
        (tmp_path / name / ".git").mkdir()          # the project is p1 (p2), the tree lies outside it
    p = cli("build", str(tmp_path / "lib"), "--json", "--remote", server.url(), cwd=tmp_path / "p1", check_rc=0)
    assert server.client().dbsize() == 1           # b.frag, which includes nothing
    p = cli("build", str(tmp_path / "lib"), "--json", "--remote", server.url(), cwd=tmp_path / "p2", check_rc=0)
    doc = json.loads(p.stdout)
    assert doc["summary"]["cached"] == 1 and not [w for w in doc["summary"]["warnings"] if "rejected" in w]
