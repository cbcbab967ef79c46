"""What a cache entry is: the one judge of a ``.meta`` and its ``.spv``.

The disk tier, the remote tier and ``cache verify`` all ask ``judge`` and
act on its verdict:

============  =====================================  ===========================
state         build                                  ``cache verify``
============  =====================================  ===========================
INTACT        a candidate (its inputs are checked)   kept
MISSING       a miss                                 (nothing to check)
INCOMPLETE    a miss                                 removed
CORRUPT       a miss, counted as rejected            removed, with the reason
NEWER         a miss, left in place, not replaced    kept
============  =====================================  ===========================

A NEWER entry was written by a newer himalaya-shaderc sharing the folder
(two tool versions on one CI cache): this tool cannot judge it, so it
neither trusts nor destroys it.

A remote entry may carry a ``signature`` of the entry's key, its ``.meta``
(less the signature) and its module, so that it cannot be changed or moved
to another key by anyone without the signing key: HMAC-SHA256 under the
secret of ``remote_key_file`` (``HmacKey``), or Ed25519 under the private
key of ``remote_signing_key_file`` (``Ed25519Signer``), which the public
key of ``remote_verify_key_file`` checks without being able to sign
(``Ed25519Verifier``; docs/cache.md, "The trust model").
"""
from __future__ import annotations

import dataclasses
import enum
import hashlib
import hmac
import json
import os
import stat
from pathlib import Path
from typing import Any, Callable

from ..compile.spirv_tools import is_spirv
from .files import content_digest
from .key import FORMAT_VERSION

SIGNATURE = "signature"             # the .meta field of a remote entry's signature, hex
_SIGNED = b"himalaya-shaderc remote entry\0"


class EntryState(enum.Enum):
    INTACT = "intact"
    MISSING = "missing"            # no .meta: nothing stored
    INCOMPLETE = "incomplete"      # a success's .meta without its .spv
    CORRUPT = "corrupt"            # unreadable, mismatched, or of an unknown older format
    NEWER = "newer format"         # written by a newer himalaya-shaderc


@dataclasses.dataclass(frozen=True)
class Verdict:
    state: EntryState
    reason: str | None = None                  # why it is not INTACT, in ``cache verify``'s words
    meta: dict[str, Any] | None = None         # the parsed .meta (INTACT)
    spirv: bytes = b""                         # the module (INTACT; empty for a cached failure)

    @property
    def intact(self) -> bool:
        return self.state is EntryState.INTACT


def _corrupt(reason: str) -> Verdict:
    return Verdict(EntryState.CORRUPT, reason)


def is_newer(meta: object) -> bool:
    """Whether a parsed ``.meta`` comes from a newer format than this tool's."""
    return isinstance(meta, dict) and isinstance(meta.get("format"), int) and meta["format"] > FORMAT_VERSION


class NotAFile(OSError):
    """An entry's path names something other than a regular file (a FIFO,
    a device, a folder): never read, since reading it could block forever."""


def read_file(path: Path | str) -> bytes:
    """The bytes of an entry's ``.meta`` or ``.spv``. Raises
    FileNotFoundError when there is none, NotAFile when it is no regular
    file (opened without blocking, so a FIFO cannot hang the build), and
    OSError when it cannot be read."""
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise NotAFile(f"{path}: not a regular file")
        with os.fdopen(fd, "rb", closefd=False) as f:
            return f.read()
    finally:
        os.close(fd)


def parse_meta(raw: bytes) -> object:
    """A ``.meta``'s JSON, or None when it is not JSON (or nests too deeply
    for the parser)."""
    try:
        return json.loads(raw)
    except (ValueError, RecursionError):
        return None


def _malformed(items: list[Any], is_include: bool) -> bool:
    """Whether an include list (entries with a string ``path``) or a probe
    list (strings) holds anything else."""
    if is_include:
        return not all(isinstance(i, dict) and isinstance(i.get("path"), str) for i in items)
    return not all(isinstance(p, str) for p in items)


def judge_meta(key: str, meta: object) -> Verdict | None:
    """The verdict a parsed ``.meta`` alone decides (None: its ``.spv``
    decides). Checks format, key, the include and probe lists, and a
    failure's diagnostics."""
    if not isinstance(meta, dict):
        return _corrupt("unreadable .meta")
    if is_newer(meta):
        return Verdict(EntryState.NEWER, f".meta format {meta['format']} of a newer himalaya-shaderc")
    if meta.get("format") != FORMAT_VERSION:
        return _corrupt("unknown .meta format")
    if meta.get("key") != key:
        return _corrupt(".meta names another key")
    if not isinstance(meta.get("includes"), list) or not isinstance(meta.get("probes"), list):
        return _corrupt(".meta lacks its includes")
    if _malformed(meta["includes"], True) or _malformed(meta["probes"], False):
        return _corrupt(".meta has a malformed include or probe")
    if meta.get("failed") is True:
        if not isinstance(meta.get("diagnostics"), list):
            return _corrupt(".meta of a failure lacks diagnostics")
        return Verdict(EntryState.INTACT, meta=meta)     # a cached failure has no module
    return None


def judge(key: str, meta_bytes: bytes | None, read_spv: Callable[[], bytes]) -> Verdict:
    """What the entry of ``key`` is, from its ``.meta`` bytes (None: there
    is no ``.meta``) and a reader of its ``.spv`` (raising
    FileNotFoundError when there is none, OSError when it cannot be read:
    see read_file).
    The ``.spv`` is read only when the ``.meta`` describes a success."""
    if meta_bytes is None:
        return Verdict(EntryState.MISSING)
    meta = parse_meta(meta_bytes)
    decided = judge_meta(key, meta)
    if decided is not None:
        return decided
    assert isinstance(meta, dict)       # judge_meta decides every other value
    try:
        spirv = read_spv()
    except FileNotFoundError:
        return Verdict(EntryState.INCOMPLETE, "a .meta without its .spv")
    except NotAFile:
        return _corrupt("the .spv is not a regular file")
    except OSError:
        return _corrupt("unreadable .spv")
    if not is_spirv(spirv):
        return _corrupt("the .spv is not SPIR-V")
    if meta.get("spv_size") != len(spirv) or meta.get("spv_blake3") != content_digest(spirv):
        return _corrupt("the .spv does not match its .meta (size or BLAKE3)")
    return Verdict(EntryState.INTACT, meta=meta, spirv=spirv)


def inputs_of(meta: dict[str, Any]) -> tuple[Any, ...]:
    """What tells two results of one key apart: the included files' paths
    and digests, and the probes."""
    return (tuple((i.get("path"), i.get("blake3")) for i in meta.get("includes", []) if isinstance(i, dict)),
            tuple(meta.get("probes", [])))


def _signed_message(key: str, meta: dict[str, Any], spirv: bytes) -> bytes:
    body = json.dumps({k: v for k, v in meta.items() if k != SIGNATURE}, sort_keys=True,
                      separators=(",", ":")).encode()
    return _SIGNED + key.encode() + b"\0" + len(body).to_bytes(8, "little") + body + spirv


def sign(key: str, meta: dict[str, Any], spirv: bytes, secret: bytes) -> str:
    """The hex HMAC-SHA256 under ``secret`` of an entry: its key, its
    ``.meta`` without a signature field, and its module."""
    return hmac.new(secret, _signed_message(key, meta, spirv), hashlib.sha256).hexdigest()


def signature_problem(key: str, meta: dict[str, Any], spirv: bytes, secret: bytes) -> str | None:
    """Why the entry of ``key`` is not signed with ``secret`` ("unsigned",
    "wrong signature"), or None when it is."""
    given = meta.get(SIGNATURE)
    if not isinstance(given, str):
        return "unsigned"
    if not hmac.compare_digest(given, sign(key, meta, spirv, secret)):
        return "wrong signature"
    return None


class HmacKey:
    """A shared secret: it signs and verifies."""

    can_sign = True

    def __init__(self, secret: bytes) -> None:
        self.secret = secret

    def sign(self, key: str, meta: dict[str, Any], spirv: bytes) -> str:
        return sign(key, meta, spirv, self.secret)

    def problem(self, key: str, meta: dict[str, Any], spirv: bytes) -> str | None:
        return signature_problem(key, meta, spirv, self.secret)


class Ed25519Verifier:
    """An Ed25519 public key (32 raw bytes): it verifies, and cannot sign."""

    can_sign = False

    def __init__(self, public: bytes) -> None:
        from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PublicKey

        self._public = Ed25519PublicKey.from_public_bytes(public)

    def sign(self, key: str, meta: dict[str, Any], spirv: bytes) -> str:
        raise TypeError("an Ed25519 public key cannot sign")

    def problem(self, key: str, meta: dict[str, Any], spirv: bytes) -> str | None:
        """Why the entry of ``key`` is not signed by the matching private key
        ("unsigned", "wrong signature"), or None when it is."""
        from cryptography.exceptions import InvalidSignature

        given = meta.get(SIGNATURE)
        if not isinstance(given, str):
            return "unsigned"
        try:
            self._public.verify(bytes.fromhex(given), _signed_message(key, meta, spirv))
        except (ValueError, InvalidSignature):
            return "wrong signature"
        return None


class Ed25519Signer(Ed25519Verifier):
    """An Ed25519 private key (32 raw bytes): it signs, and verifies with its public key."""

    can_sign = True

    def __init__(self, private: bytes) -> None:
        from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey
        from cryptography.hazmat.primitives.serialization import Encoding, PublicFormat

        self._private = Ed25519PrivateKey.from_private_bytes(private)
        self.public = self._private.public_key().public_bytes(Encoding.Raw, PublicFormat.Raw)
        super().__init__(self.public)

    def sign(self, key: str, meta: dict[str, Any], spirv: bytes) -> str:
        return self._private.sign(_signed_message(key, meta, spirv)).hex()
