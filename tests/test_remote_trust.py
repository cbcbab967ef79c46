"""Forged remote cache entries: tests/data/remote_forgery/CASE, each planted
in a real Redis (and a ``file://`` folder) by an attacker without the
signing secret or private key, and read by a fresh machine with the shared
secret, with only the writers' Ed25519 public key, and with neither.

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
ATTACKER_PRIVATE = bytes(range(32))      # a raw Ed25519 private key that is not the writers'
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
    secret: bool                      # the reader checks signatures ("hmac" or "ed25519" mode)
    snapshot: dict[str, bytes]        # the remote after an honest writer's build
    local: dict[str, Local]           # shader file name -> its honest entry and output
    base: Path
    mode: str = "hmac"                # "hmac", "ed25519" (the reader holds only the public key) or "none"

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


def key_pair() -> tuple[bytes, bytes]:
    """A fresh Ed25519 key pair as PEM: (private, public)."""
    from cryptography.hazmat.primitives import serialization as ser
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

    k = Ed25519PrivateKey.generate()
    return (k.private_bytes(ser.Encoding.PEM, ser.PrivateFormat.PKCS8, ser.NoEncryption()),
            k.public_key().public_bytes(ser.Encoding.PEM, ser.PublicFormat.SubjectPublicKeyInfo))


_PAIR: list[tuple[bytes, bytes]] = []


def writers_pair() -> tuple[bytes, bytes]:
    if not _PAIR:
        _PAIR.append(key_pair())
    return _PAIR[0]


def project(root: Path, secret: bool | str, skip: tuple[str, ...] = (), writer: bool = False) -> Path:
    """A copy of the tree; ``secret`` True or "hmac": the shared secret; "ed25519": the
    writers' private key if ``writer``, else only their public key."""
    shutil.copytree(TREE, root, ignore=shutil.ignore_patterns(*skip))
    if secret == "ed25519":
        private, public = writers_pair()
        name, body = ("signing.pem", private) if writer else ("verify.pem", public)
        (root / name).write_bytes(body)
        option = "remote_signing_key_file" if writer else "remote_verify_key_file"
        (root / "himalaya-shaderc.toml").write_text(f'{option} = "{name}"\n')
    elif secret:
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


_worlds: dict[tuple[str, str], World] = {}


@pytest.fixture
def world(request: pytest.FixtureRequest, redis_server: RedisServer,
          tmp_path_factory: pytest.TempPathFactory) -> World:
    """An honest writer's remote and the reader's honest local entries, once per backend and mode."""
    backend, mode = request.param
    if (backend, mode) not in _worlds:
        base = tmp_path_factory.mktemp(f"{backend}-{mode}")
        remote: Remote = RedisRemote(redis_server) if backend == "redis" else FolderRemote(base / "shared")
        remote.clear()
        writer = project(base / "writer", mode != "none" and mode, skip=("unbuilt.frag",), writer=True)
        build(writer, "--remote", remote.url)
        probe = project(base / "probe", False)
        build(probe)
        _worlds[(backend, mode)] = World(backend, remote, mode != "none", remote.dump(), local_entries(probe), base,
                                         mode)
    return _worlds[(backend, mode)]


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


def _ed25519_signed(key: str, meta: dict[str, Any], spirv: bytes, private: bytes) -> dict[str, Any]:
    from himalaya_shaderc.cache.entry import SIGNATURE, Ed25519Signer

    return meta | {SIGNATURE: Ed25519Signer(private).sign(key, meta, spirv)}


def wrong_signature(w: World) -> Forgery:
    """Signed as the reader's mode signs, with a key that is not the writers'."""
    key, meta, spirv = other_module(w)
    if w.mode == "ed25519":
        return key, _ed25519_signed(key, meta, spirv, ATTACKER_PRIVATE), spirv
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


WORLDS = [(b, m) for b in ("redis", "folder") for m in ("hmac", "ed25519", "none")]


@pytest.mark.parametrize("world", WORLDS, ids=lambda w: f"{w[0]}-{w[1]}", indirect=True)
@pytest.mark.parametrize("case", CASES)
def test_forged_entry(world: World, case: str, tmp_path: Path) -> None:
    """tests/data/remote_forgery/CASE: its forged entry gets the verdict case.toml names."""
    from himalaya_shaderc.cache.remote import pack

    spec = _case(case)
    verdict = spec["secret"] if world.secret else spec["no_secret"]
    key, meta, spirv = FORGE[spec["forge"]](world)
    world.remote.load(world.snapshot)
    world.remote.set(key, pack(json.dumps(meta, sort_keys=True).encode(), spirv))

    reader = project(tmp_path / "reader", world.mode != "none" and world.mode)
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
                                "mode": world.mode, "accepted": shipped}) + "\n")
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
        fresh = project(tmp_path / "fresh", False)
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


def _folder_build(root: Path, url: str, rc: int = 0) -> tuple[dict[str, Any], dict[str, Any], list[str]]:
    doc = build(root, "--remote", url, rc=rc)
    return doc, stats(root), [w for w in doc["summary"]["warnings"] if "remote" in w]


def test_a_verify_only_reader_hits_its_writers_entries_rejects_others_and_never_writes(tmp_path: Path) -> None:
    remote = FolderRemote(tmp_path / "shared")
    project(tmp_path / "writer", "ed25519", writer=True)
    _folder_build(tmp_path / "writer", remote.url)
    written = remote.dump()
    assert written and all(len(json.loads(_meta_of(v))["signature"]) == 128 for v in written.values())
    # the matching public key: every entry is a hit
    doc, s, warnings = _folder_build(project(tmp_path / "reader", "ed25519"), remote.url)
    assert doc["summary"]["compiled"] == 0 and s["remote_rejected"] == 0 and not warnings, (s, warnings)
    # another pair's public key: every entry is wrongly signed, compiled locally, and nothing stored
    other = project(tmp_path / "other", False)
    (other / "verify.pem").write_bytes(key_pair()[1])
    (other / "himalaya-shaderc.toml").write_text('remote_verify_key_file = "verify.pem"\n')
    doc, s, warnings = _folder_build(other, remote.url)
    n = len(written)
    assert doc["summary"]["compiled"] == n and s["remote_rejected"] == n, s
    assert any(f"rejected {n} entries" in w and f"{n} wrong signature" in w for w in warnings), warnings
    assert any("read-only by construction" in w and "remote_verify_key_file" in w for w in warnings), warnings
    assert remote.dump() == written
    # asked not to write (remote_read_only): no such warning
    (other / "himalaya-shaderc.toml").write_text('remote_verify_key_file = "verify.pem"\nremote_read_only = true\n')
    shutil.rmtree(other / "cache")
    shutil.rmtree(other / "build")
    doc, s, warnings = _folder_build(other, remote.url)
    assert not any("read-only by construction" in w for w in warnings), warnings
    assert remote.dump() == written


def _meta_of(value: bytes) -> bytes:
    from himalaya_shaderc.cache.remote import unpack, unpack_all

    parts = unpack((unpack_all(value) or [b""])[0])
    assert parts is not None
    return parts[0]


@pytest.mark.parametrize("writer_mode,reader_mode", [("hmac", "ed25519"), ("ed25519", "hmac")])
def test_an_entry_signed_in_one_mode_is_rejected_in_the_other(tmp_path: Path, writer_mode: str,
                                                              reader_mode: str) -> None:
    remote = FolderRemote(tmp_path / "shared")
    _folder_build(project(tmp_path / "writer", writer_mode, writer=True), remote.url)
    n = len(remote.dump())
    doc, s, warnings = _folder_build(project(tmp_path / "reader", reader_mode), remote.url)
    assert doc["summary"]["compiled"] == n and s["remote_rejected"] == n, s
    assert any(f"{n} wrong signature" in w for w in warnings), warnings


def test_ed25519_key_files_raw_or_pem_and_bad_ones(tmp_path: Path) -> None:
    from cryptography.hazmat.primitives import serialization as ser
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

    remote = FolderRemote(tmp_path / "shared")
    # raw 32-byte private and public keys work as PEM ones do
    k = Ed25519PrivateKey.generate()
    w = project(tmp_path / "w", False)
    (w / "signing.key").write_bytes(k.private_bytes(ser.Encoding.Raw, ser.PrivateFormat.Raw, ser.NoEncryption()))
    (w / "himalaya-shaderc.toml").write_text('remote_signing_key_file = "signing.key"\n')
    _folder_build(w, remote.url)
    r = project(tmp_path / "r", False)
    (r / "verify.key").write_bytes(k.public_key().public_bytes(ser.Encoding.Raw, ser.PublicFormat.Raw))
    (r / "himalaya-shaderc.toml").write_text('remote_verify_key_file = "verify.key"\n')
    doc, s, _ = _folder_build(r, remote.url)
    assert doc["summary"]["compiled"] == 0 and s["remote_rejected"] == 0, s
    # bad key files: exit 2 naming the file, nothing built
    private_pem, public_pem = key_pair()
    bad = [("remote_verify_key_file", None, "cannot be read"),
           ("remote_verify_key_file", b"not a key", "not an Ed25519 public key"),
           ("remote_verify_key_file", private_pem, "not an Ed25519 public key"),
           ("remote_signing_key_file", public_pem, "not an Ed25519 private key"),
           ("remote_signing_key_file", b"x" * 31, "not an Ed25519 private key")]
    for i, (option, body, words) in enumerate(bad):
        c = project(tmp_path / f"c{i}", False)
        if body is not None:
            (c / "the.key").write_bytes(body)
        (c / "himalaya-shaderc.toml").write_text(f'{option} = "the.key"\n')
        p = cli("build", "shaders", "--remote", remote.url, cwd=c, check_rc=2)
        assert f"{option} the.key: {words}" in p.stderr and "Traceback" not in p.stderr, p.stderr
        assert not (c / "build").exists()


@pytest.mark.parametrize("options", [("remote_key_file", "remote_verify_key_file"),
                                     ("remote_key_file", "remote_signing_key_file"),
                                     ("remote_signing_key_file", "remote_verify_key_file")])
def test_two_kinds_of_key_are_refused(tmp_path: Path, options: tuple[str, str]) -> None:
    c = project(tmp_path / "c", "ed25519", writer=True)
    (c / "remote.key").write_text(SECRET)
    (c / "verify.pem").write_bytes(writers_pair()[1])
    files = {"remote_key_file": "remote.key", "remote_signing_key_file": "signing.pem",
             "remote_verify_key_file": "verify.pem"}
    (c / "himalaya-shaderc.toml").write_text("".join(f'{o} = "{files[o]}"\n' for o in options))
    p = cli("build", "shaders", "--remote", FolderRemote(tmp_path / "shared").url, cwd=c, check_rc=2)
    assert all(o in p.stderr for o in options) and "at most one" in p.stderr and "Traceback" not in p.stderr, \
        p.stderr
    assert not (c / "build").exists()


def test_the_ed25519_signature_covers_what_the_hmac_covers() -> None:
    from himalaya_shaderc.cache.entry import SIGNATURE, Ed25519Signer, Ed25519Verifier

    key = "ab" * 16
    signer = Ed25519Signer(bytes(range(1, 33)))
    verifier = Ed25519Verifier(signer.public)
    meta = {"key": key, "includes": [{"path": "h.glsl", "digest": "1"}], "probes": ["x.glsl"], "source": "a.frag"}
    spirv = bytes(range(24))
    signed = meta | {SIGNATURE: signer.sign(key, meta, spirv)}
    assert verifier.problem(key, signed, spirv) is None and signer.problem(key, signed, spirv) is None
    assert verifier.problem(key, meta, spirv) == "unsigned"
    changed = [("cd" * 16, signed, spirv), (key, signed, spirv[:-4]), (key, signed | {"probes": []}, spirv),
               (key, signed | {"includes": [{"path": "h.glsl", "digest": "2"}]}, spirv),
               (key, signed | {"extra": 1}, spirv), (key, signed | {SIGNATURE: "zz" * 64}, spirv)]
    for k, m, s in changed:
        assert verifier.problem(k, m, s) == "wrong signature", (k, m, s)
    assert Ed25519Verifier(Ed25519Signer(bytes(32)).public).problem(key, signed, spirv) == "wrong signature"


def test_ed25519_key_files_from_the_environment(tmp_path: Path) -> None:
    remote = FolderRemote(tmp_path / "shared")
    private, public = key_pair()
    (tmp_path / "signing.pem").write_bytes(private)
    (tmp_path / "verify.pem").write_bytes(public)
    w = project(tmp_path / "w", False)
    cli("build", "shaders", "--remote", remote.url, cwd=w, check_rc=0,
        env={"HIMALAYA_SHADERC_REMOTE_SIGNING_KEY_FILE": str(tmp_path / "signing.pem")})
    written = remote.dump()
    assert written and all(len(json.loads(_meta_of(v))["signature"]) == 128 for v in written.values())
    r = project(tmp_path / "r", False)
    doc = json.loads(cli("build", "shaders", "--json", "--remote", remote.url, cwd=r, check_rc=0,
                         env={"HIMALAYA_SHADERC_REMOTE_VERIFY_KEY_FILE": str(tmp_path / "verify.pem")}).stdout)
    assert doc["summary"]["compiled"] == 0 and stats(r)["remote_rejected"] == 0
