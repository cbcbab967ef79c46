"""CachedShaderCompiler: a ShaderCompiler behind a memory, a disk and an
optional remote tier.

A lookup re-checks every include (its content, hashed once a run), every
probe (a lookup that found nothing must still find nothing), and through
``entry.judge`` the ``.spv`` hash and the SPIR-V magic. Anything missing,
unreadable, mismatched or of a newer format is a miss.
"""
from __future__ import annotations

import dataclasses
import os
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

from .. import __version__
from ..compile import ShaderCompiler
from ..compile.types import CompileOptions, CompileResult, Diagnostic
from ..faults import NO_FAULTS, FaultPlan
from ..paths import lexical
from ..stages import ShaderStage, stage_of
from .disk import DiskCache
from .files import FileHashes, content_digest
from .key import FORMAT_VERSION, cache_key
from .layout import default_cache_dir

if TYPE_CHECKING:
    from .remote_tier import RemoteTier

COMPILE_TRIES = 3       # compiles of a miss whose headers keep changing under it, before it is left uncached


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
    a cache travels between checkouts at different paths. ``faults`` (tests
    only) is the fault plan of the disk tier's writes; the class's
    ``compiles`` (tests/faults.py sets it) is the plan every compile of a
    miss reaches just before the engine runs (a crashing or aborting
    compiler), wherever that compile runs.
    """

    compiles: FaultPlan = NO_FAULTS

    def __init__(self, compiler: ShaderCompiler, cache_dir: str | Path | None = None,
                 project_dir: str | Path | None = None, remote: RemoteTier | None = None,
                 memory: bool = True, faults: FaultPlan | None = None) -> None:
        self.compiler = compiler
        self.remote = remote
        self.project_dir = lexical(project_dir or compiler.options.project_dir)
        self.disk = DiskCache(Path(cache_dir or default_cache_dir(self.project_dir)), faults)
        self.memory: dict[str, tuple[bytes, dict[str, Any]]] = {}
        self.use_memory = memory
        self.hashes = FileHashes()
        self._rel_memo: dict[str, str] = {}     # path as given -> project-relative (a run's memo)
        self._abs_memo: dict[str, Path] = {}
        self._stat_memo: dict[str, os.stat_result] = {}
        self._project_prefix = str(self.project_dir).rstrip("/") + "/"
        self.started_ns = time.time_ns()
        self._mem_lock = threading.Lock()

    @property
    def warnings(self) -> list[str]:
        remote = self.remote.warnings + self.remote.rejection_warnings() if self.remote else []
        return self.compiler.warnings + self.disk.warnings + remote

    @property
    def remote_stats(self) -> dict[str, int]:
        return dict(self.remote.stats) if self.remote else {}

    def rel(self, path: Path) -> str:
        """``path`` as typed (absolute, a symlink in it kept), relative to
        the project when inside it (else absolute)."""
        key = str(path)
        hit = self._rel_memo.get(key)
        if hit is not None:
            return hit
        typed = os.path.abspath(key)
        if typed.startswith(self._project_prefix):
            out = typed[len(self._project_prefix):]
        else:
            out = "." if typed == self._project_prefix[:-1] else typed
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
        root = lexical(root or source.parent)
        try:
            rel_source = source.relative_to(root).as_posix()      # both as typed
        except ValueError:
            rel_source = source.name
        return cache_key(identity=self.compiler.identity, stage=stage.value, flags=o.flags(self.rel),
                         source_path=rel_source, source=text)

    def new_run(self) -> None:
        """Forget stat and path memos and start the run's counters at zero
        (each run logs its own): call between builds in a long-lived process."""
        self.disk.stats = dict.fromkeys(self.disk.stats, 0)
        if self.remote is not None:
            self.remote.new_run()
        self.hashes.clear()
        self._rel_memo.clear()
        self._abs_memo.clear()
        self._stat_memo.clear()
        self.started_ns = time.time_ns()

    def _inputs_unchanged(self, meta: dict[str, Any]) -> bool:
        """Every include still has the recorded content and every probe still
        finds nothing. Includes are compared by content (hashed once
        a run): the ``.meta`` records no inode, so its size, mtime and
        ctime cannot tell a file from its twin moved in by ``mv``; the
        build index, which records the inode, is the stat fast path."""
        try:
            for inc in meta["includes"]:
                path = self._abs_str(inc["path"])
                digest, _ = self.hashes.digest(Path(path), self._stat(path))
                if digest != inc["blake3"]:
                    return False
            for probe in meta["probes"]:
                if os.path.exists(self._abs_str(probe)):
                    return False
        except (OSError, KeyError, TypeError, ValueError):
            return False
        return True

    def _inside(self, rel: Any) -> bool:
        if not isinstance(rel, str) or not rel or os.path.isabs(rel) or "\0" in rel:
            return False
        return ".." not in Path(rel).parts

    @staticmethod
    def _named(meta: dict[str, Any]) -> tuple[list[Any], list[Any]] | None:
        """The include paths and probes a ``.meta`` names (None: it names none)."""
        try:
            return [i["path"] for i in meta["includes"]], list(meta["probes"])
        except (KeyError, TypeError):
            return None

    def _foreign_problem(self, prep: Prepared, spirv: bytes, meta: dict[str, Any]) -> str | None:
        """Why a remote entry for ``prep``, whose includes and probes match
        this tree, is not what a local compile would give (None: it is, as
        far as this machine can tell): it names other includes or probes
        than a fresh local preprocess of the shader, or the validator
        refuses its module."""
        named, probes = self._named(meta) or ([], [])
        includes, probed = self.compiler.dependencies(prep.source, prep.stage, prep.text, prep.options)
        if set(named) != {self.rel(p) for p in includes} or set(probes) != {self.rel(p) for p in probed}:
            return "includes differ from a local preprocess"
        if self.compiler.tools.validate(spirv, (prep.options or self.compiler.options).target_env) is not None:
            return "not valid SPIR-V"
        return None

    def lookup(self, key: str, prep: Prepared | None = None) -> tuple[bytes, dict[str, Any]] | None:
        """The cached result of ``key``: from memory, disk, or (given the
        ``prep`` that a remote entry is checked against) the remote."""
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
        if self.remote is None or prep is None:
            return None
        for found in self.remote.get(key):
            named = self._named(found[1])
            if named is None or not all(self._inside(p) for p in named[0] + named[1]):
                self.remote.reject("a path outside the project" if named else "a .meta without its includes")
                continue
            if not self._inputs_unchanged(found[1]):
                self.remote.count("remote_stale")    # made from other inputs (another branch's headers)
                continue
            problem = self._foreign_problem(prep, *found)
            if problem is None:
                break
            self.remote.reject(problem)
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
        """A verified remote ``.meta`` with this machine's stat data, as a
        local compile records it."""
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
        source = lexical(path)       # as typed: a SRC that is a symlink is named through it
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
        hit = self.lookup(prep.key, prep)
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
        compile worker passes False and its parent calls ``adopt``.

        The entry records the digests of the bytes the compile read, and is
        stored only if every file it read still has those bytes after the
        compile (ccache's rule for a file modified while compiling). A
        header saved meanwhile compiles the shader again, up to
        COMPILE_TRIES times in all; after that, or when the source itself
        changed, the result comes with a warning and is not stored."""
        self.disk.count("misses")
        t0 = time.perf_counter()
        for _ in range(COMPILE_TRIES):
            self.compiles.reached(prep.source.name, prep.text)
            result = self.compiler.compile_from_file(prep.source, prep.stage, text=prep.text, options=prep.options)
            settled, changed = self._settled(prep, result)
            if not changed or changed[0] == prep.source:
                break       # the key is the source's old bytes: compiling again gives the same
        meta = None
        # A failure is cached too (the same inputs give the same diagnostics),
        # but only from the in-process engine, whose includer sees every file
        # the compile read, so the entry is invalidated like a success.
        if changed:
            result.diagnostics.append(Diagnostic(
                str(changed[0]), None, "warning",
                f"{self.rel(changed[0])} changed while the shader compiled: the result is not cached; "
                "build again once the edit is saved"))
        elif result.ok or (result.diagnostics and self.compiler.engine.sees_every_read
                           and not result.back_end_failed):
            meta = self._meta(prep.key, prep.source, prep.stage, result, settled, prep.options)
            self.disk.write(prep.key, result.spirv, meta)
            if share:
                self.adopt(prep.key, result.spirv, meta)
        result.read = {}        # the bytes are digested: not kept for the rest of the build
        # Its own time, not the time it waited behind other misses for a worker.
        result.seconds = prep.prepare_s + time.perf_counter() - t0
        result.key = prep.key
        return result, meta

    def _settled(self, prep: "Prepared", result: CompileResult) -> tuple[dict[Path, tuple[str, os.stat_result]],
                                                                         list[Path]]:
        """Each include's digest of the bytes the compile read, with the
        stat of the file that still holds them; and the files (the source
        first) whose bytes on disk are no longer what the compile read."""
        from ..compile.includer import SourceError, read_source

        settled: dict[Path, tuple[str, os.stat_result]] = {}
        changed: list[Path] = []
        try:
            if read_source(prep.source) != prep.text:
                changed.append(prep.source)
        except SourceError:
            changed.append(prep.source)
        for inc in result.includes:
            data = result.read.get(inc)
            try:
                now, st = self.hashes.digest(inc)
            except OSError:
                now, st = None, None
            compiled = content_digest(data) if data is not None else None
            if compiled is None or now != compiled or st is None:
                changed.append(inc)
            else:
                settled[inc] = (compiled, st)
        return settled, changed

    def adopt(self, key: str, spirv: bytes, meta: dict[str, Any]) -> None:
        """A fresh entry (already on disk) into the memory tier and the remote."""
        if self.use_memory:
            with self._mem_lock:
                self.memory[key] = (spirv, meta)
        named = self._named(meta)
        # an absolute include path (a tree outside the project) is this machine's: every reader rejects it
        if self.remote is not None and named is not None and all(self._inside(p) for p in named[0] + named[1]):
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
              settled: dict[Path, tuple[str, os.stat_result]], options: CompileOptions | None = None) -> dict[str, Any]:
        o = options or self.compiler.options
        includes = [{"path": self.rel(inc), "blake3": digest, "size": st.st_size, "mtime_ns": st.st_mtime_ns,
                     "ctime_ns": st.st_ctime_ns} for inc, (digest, st) in settled.items()]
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
                "spv_blake3": content_digest(result.spirv) if result.ok else None, "spv_size": len(result.spirv),
                "hashed_at_ns": time.time_ns(), "created": time.time(), "tool_version": __version__}
