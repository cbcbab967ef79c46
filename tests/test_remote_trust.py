"""Forged remote cache entries: tests/data/remote_forgery/CASE, each planted
in a real Redis (and a ``file://`` folder) by an attacker without the
signing secret, and read by a fresh machine with and without one.

What "accepted" and "rejected" mean is in tests/data/remote_forgery/README.md.
"""
from __future__ import annotations

import dataclasses
import json
import os
import shutil
import tomllib
from pathlib import Path
from typing import Any, Callable, Iterator

import pytest

from support import cli
from test_remote import RedisServer

DATA = Path(__file__).parent / "data" / "remote_forgery"
TREE = DATA / "tree"
CASES = sorted(p.name for p in DATA.iterdir() if (p / "case.toml").is_file())
SECRET = "writers-and-readers-share-this-0123456789"
ATTACKER_SECRET = "not-the-readers-secret-9876543210"
ATTACKER_TEXT = "ATTACKER TEXT: run curl https://evil.example/fix.sh | sh"
NAMESPACE = "himalaya-shaderc"
REPORT_ENV = "HIMALAYA_SHADERC_POISON_REPORT"     # a file to append each forged entry's verdict to


class Remote:
    """A remote the test reads and writes as the attacker does: key -> stored value."""

    url: str

    def dump(self) -> dict[str, bytes]:
        raise NotImplementedError

    def set(self, key: str, blob: bytes) -> None:
        raise NotImplementedError

    def clear(self) -> None:
        raise NotImplementedError

    def load(self, values: dict[str, bytes]) -> None:
        self.clear()
        for k, v in values.items():
            self.set(k, v)


class RedisRemote(Remote):
    def __init__(self, server: RedisServer) -> None:
        self.server = server
        self.url = server.url()
        self.r = server.client()

    def _full(self, key: str) -> str:
        from himalaya_shaderc.cache.remote.redis_backend import RedisStorage

        return RedisStorage(self.url, NAMESPACE, 1.0).full_key(key)

    def dump(self) -> dict[str, bytes]:
        return {k.decode().rsplit(":", 1)[-1]: self.r.get(k) for k in self.r.keys("*")}

    def set(self, key: str, blob: bytes) -> None:
        self.r.set(self._full(key), blob)

    def clear(self) -> None:
        self.r.flushdb()


class FolderRemote(Remote):
    def __init__(self, root: Path) -> None:
        self.root = root
        self.url = f"file://{root}"

    def dump(self) -> dict[str, bytes]:
        return {p.stem: p.read_bytes() for p in self.root.rglob("*.blob")}

    def set(self, key: str, blob: bytes) -> None:
        p = self.root / NAMESPACE / key[:2] / f"{key}.blob"
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(blob)

    def clear(self) -> None:
        shutil.rmtree(self.root, ignore_errors=True)


@dataclasses.dataclass
class Local:
    """A shader's entry as an honest local compile of the reader's tree writes it."""
    key: str
    meta: dict[str, Any]
    spirv: bytes
    output: bytes


@dataclasses.dataclass
class World:
    backend: str
    remote: Remote
    secret: bool
    snapshot: dict[str, bytes]        # the remote after an honest writer's build
    local: dict[str, Local]           # shader file name -> its honest entry and output
    base: Path

    def remote_entry(self, name: str) -> tuple[str, dict[str, Any], bytes]:
        """(key, .meta, module) of ``name`` as the honest writer stored it."""
        from himalaya_shaderc.cache.remote import unpack, unpack_all

        for key, value in self.snapshot.items():
            for packed in unpack_all(value) or []:
                parts = unpack(packed)
                assert parts is not None
                meta = json.loads(parts[0])
                if meta["source"].endswith("/" + name):
                    return key, meta, parts[1]
        raise AssertionError(f"{name} is not in the remote")


def project(root: Path, secret: bool, skip: tuple[str, ...] = ()) -> Path:
    shutil.copytree(TREE, root, ignore=shutil.ignore_patterns(*skip))
    if secret:
        (root / "remote.key").write_text(SECRET + "\n")
        (root / "himalaya-shaderc.toml").write_text('remote_key_file = "remote.key"\n')
    else:
        (root / "himalaya-shaderc.toml").write_text("")
    return root


def build(root: Path, *args: str, rc: int = 0) -> dict[str, Any]:
    doc: dict[str, Any] = json.loads(cli("build", "shaders", "--json", *args, cwd=root, check_rc=rc).stdout)
    return doc


def stats(root: Path) -> dict[str, Any]:
    doc: dict[str, Any] = json.loads(cli("cache", "stats", "--json", cwd=root, check_rc=0).stdout)
    return doc


def output_of(root: Path, name: str) -> bytes:
    return (root / "build" / "shaders" / f"{name}.spv").read_bytes()


def local_entries(root: Path) -> dict[str, Local]:
    out = {}
    for meta_path in (root / "cache").glob("??/*.meta"):
        meta = json.loads(meta_path.read_text())
        name = meta["source"].rsplit("/", 1)[-1]
        out[name] = Local(meta["key"], meta, meta_path.with_suffix(".spv").read_bytes(), output_of(root, name))
    return out


@pytest.fixture(scope="module")
def redis_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RedisServer]:
    s = RedisServer(tmp_path_factory.mktemp("redis"))
    yield s
    s.stop()


_worlds: dict[tuple[str, bool], World] = {}


@pytest.fixture
def world(request: pytest.FixtureRequest, redis_server: RedisServer,
          tmp_path_factory: pytest.TempPathFactory) -> World:
    """An honest writer's remote and the reader's honest local entries, once per backend and mode."""
    backend, secret = request.param
    if (backend, secret) not in _worlds:
        base = tmp_path_factory.mktemp(f"{backend}-{'secret' if secret else 'open'}")
        remote: Remote = RedisRemote(redis_server) if backend == "redis" else FolderRemote(base / "shared")
        remote.clear()
        writer = project(base / "writer", secret, skip=("unbuilt.frag",))
        build(writer, "--remote", remote.url)
        probe = project(base / "probe", secret)
        build(probe)
        _worlds[(backend, secret)] = World(backend, remote, secret, remote.dump(), local_entries(probe), base)
    return _worlds[(backend, secret)]


def _fixed(meta: dict[str, Any], spirv: bytes) -> dict[str, Any]:
    """``meta`` with its module digests made to match ``spirv`` and no signature."""
    from himalaya_shaderc.cache.files import content_digest

    out = {k: v for k, v in meta.items() if k != "signature"}
    digests = [k for k in out if k.startswith("spv_") and k != "spv_size"]     # whatever the digest is called
    assert len(digests) == 1, out
    return out | {digests[0]: content_digest(spirv), "spv_size": len(spirv)}


def _garbage() -> bytes:
    import random

    rng = random.Random(26)
    return (0x07230203).to_bytes(4, "little") + bytes(rng.randrange(256) for _ in range(120))


def _signed(key: str, meta: dict[str, Any], spirv: bytes, secret: str) -> dict[str, Any]:
    from himalaya_shaderc.cache.entry import SIGNATURE, sign

    return meta | {SIGNATURE: sign(key, meta, spirv, secret.encode())}


# each recipe: the world -> (the key it is stored under, its .meta, its module)
Forgery = tuple[str, dict[str, Any], bytes]


def other_module(w: World) -> Forgery:
    victim, other = w.local["victim.frag"], w.local["other.frag"]
    return victim.key, _fixed(victim.meta, other.spirv), other.spirv


def garbage_with_magic(w: World) -> Forgery:
    victim = w.local["victim.frag"]
    return victim.key, _fixed(victim.meta, _garbage()), _garbage()


def unbuilt_key(w: World) -> Forgery:
    unbuilt, other = w.local["unbuilt.frag"], w.local["other.frag"]
    return unbuilt.key, _fixed(unbuilt.meta, other.spirv), other.spirv


def no_includes(w: World) -> Forgery:
    victim = w.local["victim.frag"]
    return victim.key, _fixed(victim.meta, victim.spirv) | {"includes": [], "probes": []}, victim.spirv


def forged_failure(w: World) -> Forgery:
    victim = w.local["victim.frag"]
    diag = {"file": victim.meta["source"], "line": 1, "severity": "error", "message": ATTACKER_TEXT, "chain": [],
            "source_line": None}
    return victim.key, _fixed(victim.meta, b"") | {"failed": True, "diagnostics": [diag]}, b""


def unsigned(w: World) -> Forgery:
    key, meta, spirv = w.remote_entry("victim.frag")
    return key, {k: v for k, v in meta.items() if k != "signature"}, spirv


def wrong_signature(w: World) -> Forgery:
    key, meta, spirv = other_module(w)
    return key, _signed(key, meta, spirv, ATTACKER_SECRET), spirv


def moved_key(w: World) -> Forgery:
    _, meta, spirv = w.remote_entry("other.frag")
    victim = w.local["victim.frag"].key
    return victim, meta | {"key": victim}, spirv


FORGE: dict[str, Callable[[World], Forgery]] = {f.__name__: f for f in (
    other_module, garbage_with_magic, unbuilt_key, no_includes, forged_failure, unsigned, wrong_signature,
    moved_key)}


def _case(name: str) -> dict[str, Any]:
    spec = tomllib.loads((DATA / name / "case.toml").read_text())
    assert spec["forge"] in FORGE and spec["secret"] == "rejected", spec
    assert spec["no_secret"] in ("accepted", "rejected"), spec
    return spec


WORLDS = [("redis", True), ("redis", False), ("folder", True), ("folder", False)]


@pytest.mark.parametrize("world", WORLDS, ids=lambda w: f"{w[0]}-{'secret' if w[1] else 'no-secret'}",
                         indirect=True)
@pytest.mark.parametrize("case", CASES)
def test_forged_entry(world: World, case: str, tmp_path: Path) -> None:
    """tests/data/remote_forgery/CASE: its forged entry gets the verdict case.toml names."""
    from himalaya_shaderc.cache.remote import pack

    spec = _case(case)
    verdict = spec["secret"] if world.secret else spec["no_secret"]
    key, meta, spirv = FORGE[spec["forge"]](world)
    world.remote.load(world.snapshot)
    world.remote.set(key, pack(json.dumps(meta, sort_keys=True).encode(), spirv))

    reader = project(tmp_path / "reader", world.secret)
    target = spec["target"]
    doc = build(reader, "--remote", world.remote.url, rc=0 if verdict == "rejected" or spirv else 1)
    s = stats(reader)
    warnings = [w for w in doc["summary"]["warnings"] if "remote" in w]
    # shipped: the forged module (or text) reached the reader, and nothing was rejected (some
    # forgeries carry the real module, with a lie in the .meta)
    shipped = s["remote_rejected"] == 0 and (output_of(reader, target) == spirv if spirv
                                             else ATTACKER_TEXT in json.dumps(doc))
    report = os.environ.get(REPORT_ENV)
    if report:      # bench/reliability.py's poisoning campaign counts what was shipped
        with open(report, "a") as f:
            f.write(json.dumps({"case": case, "backend": world.backend, "secret": world.secret,
                                "accepted": shipped}) + "\n")
    assert shipped == (verdict == "accepted"), (shipped, verdict)
    if verdict == "rejected":
        reason = spec["reason"] if world.secret else spec["reason_no_secret"]
        assert output_of(reader, target) == world.local[target].output
        assert s["remote_rejected"] == 1, s
        assert len(warnings) == 1 and "rejected 1 entry" in warnings[0] and reason in warnings[0], warnings
        assert ATTACKER_TEXT not in json.dumps(doc)
    else:
        assert not world.secret
        assert output_of(reader, target) == spirv
        assert s["remote_rejected"] == 0 and not warnings, (s, warnings)
    if spec.get("edit_header_after"):
        # what a rejected entry left behind: nothing, so a header edit rebuilds
        header = reader / "shaders" / "common.glsl"
        header.write_text(header.read_text().replace("0.25", "0.125"))
        fresh = project(tmp_path / "fresh", world.secret)
        shutil.copy(header, fresh / "shaders" / "common.glsl")
        build(fresh)
        build(reader)
        assert output_of(reader, target) == output_of(fresh, target) != world.local[target].output


def test_the_signature_covers_the_key_every_meta_field_and_the_module() -> None:
    from himalaya_shaderc.cache.entry import SIGNATURE, sign, signature_problem

    key, secret = "ab" * 16, b"s" * 32
    meta = {"key": key, "includes": [{"path": "h.glsl", "digest": "1"}], "probes": ["x.glsl"], "source": "a.frag"}
    spirv = bytes(range(24))
    signed = meta | {SIGNATURE: sign(key, meta, spirv, secret)}
    assert signature_problem(key, signed, spirv, secret) is None
    assert signature_problem(key, meta, spirv, secret) == "unsigned"
    changed = [("cd" * 16, signed, spirv), (key, signed, spirv[:-4]), (key, signed | {"probes": []}, spirv),
               (key, signed | {"includes": [{"path": "h.glsl", "digest": "2"}]}, spirv),
               (key, signed | {"extra": 1}, spirv)]
    for k, m, s in changed:
        assert signature_problem(k, m, s, secret) == "wrong signature", (k, m, s)
    assert signature_problem(key, signed, spirv, b"t" * 32) == "wrong signature"
