"""Memory and disk tiers, and CachedShaderCompiler.

Per entry ``<key>.spv`` and ``<key>.meta`` (JSON). A lookup re-checks every
include (stat fast path, re-hashing files that are new or racy), every
probe (a lookup that found nothing must still find nothing), the ``.spv``
hash and the SPIR-V magic. Anything missing, unreadable, mismatched or of a
newer format is a miss. Writes are a unique temp file then os.replace; the
``.meta`` names the ``.spv`` hash, so a ``.spv`` and ``.meta`` from two
different writers never pass as a pair.
"""
from __future__ import annotations

import dataclasses
import json
import os
import threading
import time
from pathlib import Path
from typing import Any

import xxhash

from .. import __version__
from ..compile import ShaderCompiler
from ..compile.spirv_tools import is_spirv
from ..compile.types import CompileOptions, CompileResult, Diagnostic
from ..stages import ShaderStage, stage_of
from .key import FORMAT_VERSION, cache_key
from ..paths import real_path

RACY_NS = 2_000_000_000  # stat results are trusted only for files older than this


# Test hook of the crash campaign (tests/campaigns.py): SIGKILL this process
# half-way through its Nth atomic write, after half the bytes hit the temp file.
KILL_HOOK = "HIMALAYA_SHADERC_TEST_KILL_AT_WRITE"
_writes = [0]
_kill_at = 0


def read_test_hooks() -> None:
    """Read the hook from the environment (at import, and in a build the
    server forked with the caller's environment)."""
    global _kill_at
    _writes[0] = 0
    _kill_at = int(os.environ.get(KILL_HOOK, "0") or 0)


read_test_hooks()


def _create_temp(path: Path) -> tuple[int, str]:
    """A new, unique ``.<name>.<random>.tmp`` beside ``path``, created with
    mode 0666 less the umask, as any tool creates its files (mkstemp's 0600
    would hide outputs and a shared cache from other users)."""
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0)
    for _ in range(100):
        tmp = os.path.join(path.parent, f".{path.name}.{os.urandom(6).hex()}.tmp")
        try:
            return os.open(tmp, flags, 0o666), tmp
        except FileExistsError:
            continue
    raise FileExistsError(f"no unique temp file name beside {path}")


def atomic_write(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a unique temp file in the same folder."""
    fd, tmp = _create_temp(path)
    try:
        with os.fdopen(fd, "wb") as f:
            if _kill_at:
                _writes[0] += 1
                if _writes[0] == _kill_at:
                    f.write(data[:len(data) // 2])
                    f.flush()
                    import signal

                    os.kill(os.getpid(), signal.SIGKILL)
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def file_digest(data: bytes) -> str:
    return xxhash.xxh3_64_hexdigest(data)


class FileHashes:
    """Digests of files seen in this run, keyed by their stat, thread-safe."""

    def __init__(self) -> None:
        self._memo: dict[str, tuple[tuple[int, int, int], str]] = {}
        self._lock = threading.Lock()

    def digest(self, path: Path, st: os.stat_result | None = None) -> tuple[str, os.stat_result]:
        st = st or os.stat(path)
        sig = (st.st_size, st.st_mtime_ns, st.st_ctime_ns)
        key = str(path)
        hit = self._memo.get(key)
        if hit is not None and hit[0] == sig:
            return hit[1], st
        d = file_digest(path.read_bytes())
        with self._lock:
            self._memo[key] = (sig, d)
        return d, st

    def clear(self) -> None:
        with self._lock:
            self._memo.clear()


def entry_intact(key: str, spirv: bytes, meta: Any) -> bool:
    """The entry's own consistency: format, key, and for a success the
    SPIR-V magic, size and XXH3 the ``.meta`` records."""
    if not isinstance(meta, dict) or meta.get("format") != FORMAT_VERSION or meta.get("key") != key:
        return False
    if not isinstance(meta.get("includes"), list) or not isinstance(meta.get("probes"), list):
        return False
    if meta.get("failed") is True:
        return not spirv and isinstance(meta.get("diagnostics"), list)
    return is_spirv(spirv) and meta.get("spv_xxh3") == file_digest(spirv) and meta.get("spv_size") == len(spirv)


SLOTS = 4   # results kept per key: one per include set, newest first (ccache's direct-mode manifest)


def inputs_of(meta: dict[str, Any]) -> tuple[Any, ...]:
    """What tells two results of one key apart: the included files' paths
    and digests, and the probes."""
    return (tuple((i.get("path"), i.get("xxh3")) for i in meta.get("includes", []) if isinstance(i, dict)),
            tuple(meta.get("probes", [])))


class RemoteTier:
    """A remote backend behind verification, counters and a circuit
    breaker: the first error is one warning, then the remote is left alone
    for the rest of the run and the build goes on locally."""

    STATS = ("remote_hits", "remote_misses", "remote_errors", "remote_rejected", "remote_stored",
             "remote_bytes_in", "remote_bytes_out")

    def __init__(self, storage: Any, read_only: bool = False) -> None:
        self.storage = storage
        self.read_only = read_only
        self.enabled = True
        self.stats = {k: 0 for k in self.STATS}
        self.warnings: list[str] = []
        self._lock = threading.Lock()
        self._seen: dict[str, list[bytes]] = {}   # key -> its packed entries, from a get that missed

    def count(self, name: str, n: int = 1) -> None:
        with self._lock:
            self.stats[name] += n

    def _fail(self, e: Exception) -> None:
        with self._lock:
            self.stats["remote_errors"] += 1
            if self.enabled:
                self.enabled = False
                self.warnings.append(f"remote cache {self.storage.display} unusable ({e}); building locally")

    def _fetch(self, key: str) -> list[bytes] | None:
        """The packed entries stored under ``key`` (None: nothing, or an error)."""
        from .remote import RemoteError, unpack_all

        if not self.enabled:
            return None
        try:
            blob = self.storage.get(key)
        except RemoteError as e:
            self._fail(e)
            return None
        if blob is None:
            return None
        self.count("remote_bytes_in", len(blob))
        return unpack_all(blob) or []

    def get(self, key: str) -> list[tuple[bytes, dict[str, Any]]]:
        """The intact results stored under ``key``, newest first."""
        from .remote import unpack

        packed = self._fetch(key)
        with self._lock:
            self._seen[key] = packed or []      # what put() merges into, without a second round trip
        if packed is None:
            if self.enabled:
                self.count("remote_misses")
            return []
        out = []
        for blob in packed or [b""]:
            parts = unpack(blob)
            try:
                meta = json.loads(parts[0]) if parts else None
            except ValueError:
                meta = None
            if parts is None or not entry_intact(key, parts[1], meta):
                self.count("remote_rejected")
                continue
            out.append((parts[1], meta))
        return out

    def forget(self, key: str | None = None) -> None:
        """Drop what get() kept of ``key`` (it was a hit: nothing to merge),
        or of every key (a new run)."""
        with self._lock:
            if key is None:
                self._seen.clear()
            else:
                self._seen.pop(key, None)

    def put(self, key: str, spirv: bytes, meta: dict[str, Any]) -> None:
        """Store a result as the newest of its key, keeping up to SLOTS - 1
        older ones made from other inputs (one more round trip, on a miss)."""
        from .remote import RemoteError, pack, pack_all, unpack

        if self.read_only or not self.enabled:
            return
        entries = [pack(json.dumps(meta, sort_keys=True).encode(), spirv)]
        with self._lock:
            seen = self._seen.pop(key, None)
        for old in (seen if seen is not None else self._fetch(key) or []):
            parts = unpack(old)
            try:
                old_meta = json.loads(parts[0]) if parts else None
            except ValueError:
                continue
            if (parts is not None and entry_intact(key, parts[1], old_meta) and inputs_of(old_meta) != inputs_of(meta)
                    and len(entries) < SLOTS):
                entries.append(old)
        if not self.enabled:
            return
        blob = pack_all(entries)
        try:
            self.storage.put(key, blob)
        except RemoteError as e:
            self._fail(e)
            return
        self.count("remote_stored")
        self.count("remote_bytes_out", len(blob))


class DiskCache:
    """The on-disk tier: ``<dir>/<key[:2]>/<key>.spv`` and ``.meta``, the
    newest result of a key; ``<key>.<n>.spv`` and ``.meta`` (n < SLOTS) hold
    older results of the same key made with other header contents, so a
    branch switch back to them is a hit."""

    def __init__(self, directory: Path) -> None:
        self.dir = Path(directory)
        self.writable = True
        self.warnings: list[str] = []
        self.stats = {"hits": 0, "misses": 0, "rejected": 0, "stored": 0, "store_errors": 0}
        self._lock = threading.Lock()

    def paths(self, key: str, slot: int = 0) -> tuple[Path, Path]:
        d = self.dir / key[:2]
        name = key if slot == 0 else f"{key}.{slot}"
        return d / f"{name}.spv", d / f"{name}.meta"

    def count(self, name: str) -> None:
        with self._lock:
            self.stats[name] += 1

    def read(self, key: str, slot: int = 0) -> tuple[bytes, dict[str, Any]] | None:
        found = self._read(key, slot)
        return found if isinstance(found, tuple) else None

    def read_all(self, key: str) -> list[tuple[int, tuple[bytes, dict[str, Any]]]]:
        """The intact results of ``key``, newest first, with their slots
        (the first slot that is not there ends the list)."""
        out = []
        for slot in range(SLOTS):
            found = self._read(key, slot)
            if found == "missing":
                break
            if isinstance(found, tuple):
                out.append((slot, found))
        return out

    def _read(self, key: str, slot: int) -> "tuple[bytes, dict[str, Any]] | str":
        spv_path, meta_path = self.paths(key, slot)
        try:
            meta = json.loads(meta_path.read_bytes())
            failed = isinstance(meta, dict) and meta.get("failed") is True
            spirv = b"" if failed else spv_path.read_bytes()   # a cached failure has no module
        except FileNotFoundError:
            return "missing"
        except (OSError, ValueError):
            self.count("rejected")
            return "rejected"
        if not entry_intact(key, spirv, meta):
            self.count("rejected")
            return "rejected"
        return spirv, meta

    def touch(self, key: str, slot: int = 0) -> None:
        """Record a use (the .meta mtime is the LRU clock of ``cache trim``)."""
        if self.writable:
            try:
                os.utime(self.paths(key, slot)[1])
            except OSError:
                pass

    def write(self, key: str, spirv: bytes, meta: dict[str, Any]) -> None:
        """Store a result as the newest of its key. The one it replaces moves
        down a slot unless it was made from the same inputs; the oldest
        falls off."""
        if not self.writable:
            return
        spv_path, meta_path = self.paths(key)
        try:
            spv_path.parent.mkdir(parents=True, exist_ok=True)
            if self._differs(meta_path, meta):
                for slot in range(SLOTS - 2, -1, -1):
                    for src, dst in zip(self.paths(key, slot), self.paths(key, slot + 1)):
                        try:
                            os.replace(src, dst)
                        except FileNotFoundError:
                            pass
            if spirv:
                atomic_write(spv_path, spirv)
            atomic_write(meta_path, json.dumps(meta, sort_keys=True, separators=(",", ":")).encode())
            self.count("stored")
        except OSError as e:
            self.writable = False
            self.count("store_errors")
            self.warnings.append(f"cache folder {self.dir} is not writable ({e.strerror}); "
                                 "building without storing results")

    @staticmethod
    def _differs(meta_path: Path, meta: dict[str, Any]) -> bool:
        """Whether the newest stored result of this key came from other
        inputs (worth keeping in the next slot)."""
        try:
            old = json.loads(meta_path.read_bytes())
        except (OSError, ValueError):
            return False
        return isinstance(old, dict) and old.get("format") == FORMAT_VERSION and inputs_of(old) != inputs_of(meta)


@dataclasses.dataclass
class Prepared:
    """A shader read and keyed, before the cache lookup."""
    source: Path
    stage: ShaderStage
    text: bytes
    key: str
    options: CompileOptions | None
    start: float
    prepare_s: float = 0.0     # reading and keying it; a shader's seconds are this plus its own lookup or compile


class CachedShaderCompiler:
    """ShaderCompiler behind a memory tier and a disk tier.

    ``project_dir`` anchors every path stored in keys and ``.meta`` files, so
    a cache travels between checkouts at different paths.
    """

    def __init__(self, compiler: ShaderCompiler, cache_dir: str | Path | None = None,
                 project_dir: str | Path | None = None, remote: RemoteTier | None = None,
                 memory: bool = True) -> None:
        self.compiler = compiler
        self.remote = remote
        self.project_dir = Path(project_dir or compiler.options.project_dir).resolve()
        self.disk = DiskCache(Path(cache_dir or self.project_dir / "cache"))
        self.memory: dict[str, tuple[bytes, dict[str, Any]]] = {}
        self.use_memory = memory
        self.hashes = FileHashes()
        self._rel_memo: dict[str, str] = {}     # path as given -> project-relative (a run's memo)
        self._real_dirs: dict[str, str] = {}
        self._res_memo: dict[str, Path] = {}
        self._abs_memo: dict[str, Path] = {}
        self._stat_memo: dict[str, os.stat_result] = {}
        self._project_prefix = str(self.project_dir).rstrip("/") + "/"
        self.started_ns = time.time_ns()
        self._mem_lock = threading.Lock()

    @property
    def warnings(self) -> list[str]:
        return self.compiler.warnings + self.disk.warnings + (self.remote.warnings if self.remote else [])

    @property
    def remote_stats(self) -> dict[str, int]:
        return dict(self.remote.stats) if self.remote else {}

    def rel(self, path: Path) -> str:
        """``path`` resolved, relative to the project when inside it (else
        absolute). Folders are resolved once per run (files share them)."""
        key = str(path)
        hit = self._rel_memo.get(key)
        if hit is not None:
            return hit
        resolved = real_path(key, self._real_dirs)
        if resolved.startswith(self._project_prefix):
            out = resolved[len(self._project_prefix):]
        else:
            out = "." if resolved == self._project_prefix[:-1] else resolved
        self._rel_memo[key] = out
        return out

    def abs(self, rel: str) -> Path:
        hit = self._abs_memo.get(rel)
        if hit is None:
            p = Path(rel)
            hit = self._abs_memo[rel] = p if p.is_absolute() else self.project_dir / p
        return hit

    def _abs_str(self, rel: str) -> str:
        # the hot path of every lookup: strings, no Path objects
        return rel if rel.startswith("/") else self._project_prefix + rel

    def _stat(self, path: str) -> os.stat_result:
        """os.stat, once per path per run (a tree of 2,000 shaders with 27
        includes each stats 200 distinct headers, not 54,000 times)."""
        st = self._stat_memo.get(path)
        if st is None:
            st = self._stat_memo[path] = os.stat(path)
        return st

    def key_for(self, source: Path, stage: ShaderStage, text: bytes, root: Path | None = None,
                options: CompileOptions | None = None) -> str:
        o = options or self.compiler.options
        root = root or source.parent
        try:
            rel_source = source.relative_to(self._resolved(root)).as_posix()   # source is resolved already
        except ValueError:
            try:
                rel_source = source.resolve().relative_to(self._resolved(root)).as_posix()
            except ValueError:
                rel_source = source.name
        return cache_key(identity=self.compiler.identity, stage=stage.value, flags=o.flags(self.rel),
                         source_path=rel_source, source=text)

    def _resolved(self, p: Path) -> Path:
        key = str(p)
        hit = self._res_memo.get(key)
        if hit is None:
            hit = self._res_memo[key] = p.resolve()
        return hit

    def new_run(self) -> None:
        """Forget stat and path memos: call between builds in a long-lived process."""
        self.hashes.clear()
        self._rel_memo.clear()
        self._real_dirs.clear()
        self._res_memo.clear()
        self._abs_memo.clear()
        self._stat_memo.clear()
        if self.remote is not None:
            self.remote.forget()
        self.started_ns = time.time_ns()

    def _inputs_unchanged(self, meta: dict[str, Any], foreign: bool = False) -> bool:
        """Every include still has the recorded content and every probe still
        finds nothing. A ``foreign`` (remote) ``.meta`` gets no stat fast
        path, and its paths must stay inside the project."""
        try:
            for inc in meta["includes"]:
                if foreign and not self._inside(inc["path"]):
                    return False
                path = self._abs_str(inc["path"])
                st = self._stat(path)
                same_stat = (st.st_size == inc["size"] and st.st_mtime_ns == inc["mtime_ns"]
                             and st.st_ctime_ns == inc["ctime_ns"])
                trusted = (not foreign and same_stat
                           and meta["hashed_at_ns"] - max(st.st_mtime_ns, st.st_ctime_ns) > RACY_NS)
                if not trusted:
                    digest, _ = self.hashes.digest(Path(path), st)
                    if digest != inc["xxh3"]:
                        return False
            for probe in meta["probes"]:
                if foreign and not self._inside(probe):
                    return False
                if os.path.exists(self._abs_str(probe)):
                    return False
        except (OSError, KeyError, TypeError, ValueError):
            return False
        return True

    def _inside(self, rel: Any) -> bool:
        if not isinstance(rel, str) or not rel or os.path.isabs(rel) or "\0" in rel:
            return False
        return ".." not in Path(rel).parts

    def lookup(self, key: str) -> tuple[bytes, dict[str, Any]] | None:
        hit = self.memory.get(key)
        if hit is not None and self._inputs_unchanged(hit[1]):
            return hit
        for slot, found in self.disk.read_all(key):
            if self._inputs_unchanged(found[1]):
                if self.use_memory:
                    with self._mem_lock:
                        self.memory[key] = found
                self.disk.touch(key, slot)
                return found
        if self.remote is None:
            return None
        for found in self.remote.get(key):
            if self._inputs_unchanged(found[1], foreign=True):
                break
            # its includes or probes do not match our sources: poisoned, or
            # from a tree that differs from ours; never trusted
            self.remote.count("remote_rejected")
        else:
            return None
        self.remote.forget(key)
        self.remote.count("remote_hits")
        local = self._localise(found[1])
        entry = (found[0], local)
        if self.use_memory:
            with self._mem_lock:
                self.memory[key] = entry
        self.disk.write(key, found[0], local)     # back-fill the local tier
        return entry

    def _localise(self, meta: dict[str, Any]) -> dict[str, Any]:
        """A verified remote ``.meta`` with this machine's stat data, so the
        next local lookup takes the stat fast path."""
        out = dict(meta)
        incs = []
        for inc in meta["includes"]:
            inc = dict(inc)
            try:
                st = os.stat(self.abs(inc["path"]))
                inc.update(size=st.st_size, mtime_ns=st.st_mtime_ns, ctime_ns=st.st_ctime_ns)
            except OSError:
                pass
            incs.append(inc)
        out["includes"] = incs
        out["hashed_at_ns"] = time.time_ns()
        return out

    def compile_from_file(self, path: str | Path, stage: ShaderStage | str | None = None,
                          root: str | Path | None = None, options: CompileOptions | None = None) -> CompileResult:
        """Compile through the cache. ``root`` is the source root the shader's
        relative path is taken from (default: its folder); ``options``
        replaces the compiler's own (a define variant)."""
        prep = self.prepare(path, stage, root, options)
        if isinstance(prep, CompileResult):
            return prep
        return self.cached_result(prep) or self.compile_prepared(prep)[0]

    def prepare(self, path: str | Path, stage: ShaderStage | str | None = None, root: str | Path | None = None,
                options: CompileOptions | None = None) -> "Prepared | CompileResult":
        """Read the source and compute its key; a source that cannot be read
        or staged gives its failed CompileResult at once."""
        from ..compile.includer import SourceError, read_source

        start = time.perf_counter()
        source = Path(path).resolve()
        st = ShaderStage(stage) if stage is not None else stage_of(source)
        if st is None:
            return self.compiler.compile_from_file(source, stage, options=options)
        try:
            text = read_source(source)
        except SourceError:
            return self.compiler.compile_from_file(source, st, options=options)
        key = self.key_for(source, st, text, Path(root) if root else None, options)
        return Prepared(source, st, text, key, options, start, time.perf_counter() - start)

    def cached_result(self, prep: "Prepared") -> CompileResult | None:
        """The cached result of ``prep``, or None (a miss)."""
        t0 = time.perf_counter()
        hit = self.lookup(prep.key)
        if hit is None:
            return None
        spirv, meta = hit
        try:
            diags = [self._diag_from(d) for d in meta.get("diagnostics", [])]
        except (KeyError, TypeError, AttributeError):
            return None         # a malformed record: recompile
        self.disk.count("hits")
        includes = [self.abs(i["path"]) for i in meta["includes"]]
        probes = [self.abs(p) for p in meta["probes"]]
        return CompileResult(prep.source, prep.stage, spirv, diags, includes, probes,
                             prep.prepare_s + time.perf_counter() - t0, cached=True, key=prep.key)

    def compile_prepared(self, prep: "Prepared", share: bool = True) -> tuple[CompileResult, dict[str, Any] | None]:
        """Compile a miss and store it on disk. With ``share`` (this process
        owns the build) also in the memory tier and the remote; a forked
        compile worker passes False and its parent calls ``adopt``."""
        self.disk.count("misses")
        t0 = time.perf_counter()
        compile_start = time.time_ns()
        result = self.compiler.compile_from_file(prep.source, prep.stage, text=prep.text, options=prep.options)
        meta = None
        # A failure is cached too (the same inputs give the same diagnostics),
        # but only from the in-process engine, whose includer sees every file
        # the compile read, so the entry is invalidated like a success.
        if result.ok or (result.diagnostics and self.compiler.engine.sees_every_read
                         and not result.back_end_failed):
            meta = self._meta(prep.key, prep.source, prep.stage, result, compile_start, prep.options)
            if meta is not None:
                self.disk.write(prep.key, result.spirv, meta)
                if share:
                    self.adopt(prep.key, result.spirv, meta)
        # Its own time, not the time it waited behind other misses for a worker.
        result.seconds = prep.prepare_s + time.perf_counter() - t0
        result.key = prep.key
        return result, meta

    def adopt(self, key: str, spirv: bytes, meta: dict[str, Any]) -> None:
        """A fresh entry (already on disk) into the memory tier and the remote."""
        if self.use_memory:
            with self._mem_lock:
                self.memory[key] = (spirv, meta)
        if self.remote is not None:
            self.remote.put(key, spirv, meta)

    def _diag_from(self, d: dict[str, Any]) -> Diagnostic:
        return Diagnostic(str(self.abs(d["file"])) if d.get("file") else None, d.get("line"), d["severity"],
                          d["message"], [self._link(c, self.abs) for c in d.get("chain", [])], d.get("source_line"))

    def _link(self, link: str, conv: Any) -> str:
        path, sep, line = link.rpartition(":")
        if not sep or not line.isdigit():
            return link
        return f"{conv(Path(path))}:{line}"

    def _meta(self, key: str, source: Path, stage: ShaderStage, result: CompileResult,
              compile_start: int, options: CompileOptions | None = None) -> dict[str, Any] | None:
        o = options or self.compiler.options
        includes = []
        hashed_at = time.time_ns()
        for inc in result.includes:
            try:
                digest, st = self.hashes.digest(inc)
            except OSError:
                return None
            if max(st.st_mtime_ns, st.st_ctime_ns) >= compile_start:
                return None  # modified while compiling: do not cache (ccache's racy-file rule)
            includes.append({"path": self.rel(inc), "xxh3": digest, "size": st.st_size,
                             "mtime_ns": st.st_mtime_ns, "ctime_ns": st.st_ctime_ns})
        try:
            sst = os.stat(source)
            if max(sst.st_mtime_ns, sst.st_ctime_ns) >= compile_start:
                return None
        except OSError:
            return None
        meta: dict[str, Any] = {"diagnostics": [
            {"file": self.rel(Path(d.file)) if d.file else None, "line": d.line, "severity": d.severity,
             "message": d.message, "chain": [self._link(c, self.rel) for c in d.chain],
             "source_line": d.source_line} for d in result.diagnostics]}   # a success's warnings, replayed on a hit
        if not result.ok:
            meta["failed"] = True
        return meta | {"format": FORMAT_VERSION, "key": key, "source": self.rel(source), "stage": stage.value,
                "engine": self.compiler.identity,
                "flags": o.flags(self.rel),
                "includes": includes, "probes": sorted({self.rel(p) for p in result.probes}),
                "spv_xxh3": file_digest(result.spirv) if result.ok else None, "spv_size": len(result.spirv),
                "hashed_at_ns": hashed_at, "created": time.time(), "tool_version": __version__}
