"""The build index: what the last full build of one output folder saw,
so that a build where nothing changed costs a stat per file and no read.

One JSON file per output folder, ``<cache>/builds/<xxh3 of the folder>.json``
(ninja's ``.ninja_log`` + ``.ninja_deps``, git's index):

    {"format", "fingerprint", "recorded_ns", "outputs_ns", "touched_ns",
     "paths": [[abs path, size, mtime_ns, ctime_ns, ino, dev] | [abs path] (absent)],
     "jobs": {output_rel: {"src", "stage", "defines", "inc": [path ids], "probe": [path ids],
                           "key", "xxh3", "size", "out": [size, mtime_ns, ctime_ns, ino, dev], "dep": [...] | null,
                           "diag": [[file, line, severity, message, chain, source line]] (warnings; absent: none)}}}

A job is served from the index only when the settings fingerprint (tool
version, engine identity, every compile flag) is the same, every path it
read or probed has the recorded stat (size, mtime, ctime, inode and
device: a ``cp -p`` restore keeps mtime but not ctime, and swapping two
folders by ``mv`` keeps all three but not the inode), and none of them
was written too shortly before the run that recorded it began to prove
that it was not written again since with the same stat (cache.racy:
a write in the same clock tick as our read keeps the stat; FINE_NS on a
filesystem of fine timestamps, RACY_NS on a coarse one). The output must have its recorded stat
and be older than RACY_NS when it was stat'ed, or else its bytes must still
hash to the recorded XXH3 (so a just-written output costs one read, once). Anything else goes
through the content-hash cache, which decides by content, and the index is
rewritten from what that run saw. Every path is stat'ed afresh when the
index is written, and a path modified after the run began is left out, so
the index never vouches for content the build did not use.
"""
from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any, Callable

import xxhash

from ..cache.files import atomic_write, content_digest, file_digest
from ..cache.racy import RACY_NS, racy
from ..cache.layout import CacheLayout
from ..compile.types import Diagnostic
from .plan import ShaderJob

FORMAT = 3       # 2: jobs record their warnings ("diag"); 3: stats hold inode and device
# One shader whose output is in place: (job, output, key, xxh3, size,
# includes, probes, depfile digest or None, diagnostics).
IndexRecord = tuple[ShaderJob, Path, str, str, int, list[str], list[str], str | None, list[Diagnostic]]
TOUCH_EVERY_NS = 3600 * 10**9   # refresh the cache entries' LRU clock at most hourly


def _sig(st: os.stat_result) -> list[int]:
    """What stands in for a file's content: git's index fields, inode included."""
    return [st.st_size, st.st_mtime_ns, st.st_ctime_ns, st.st_ino, st.st_dev]


class BuildIndex:
    def __init__(self, path: Path, fingerprint: str) -> None:
        self.path = path
        self.fingerprint = fingerprint
        self.recorded_ns = 0       # the run's start: inputs untouched since RACY_NS before it are trusted
        self.outputs_ns = 0        # when the outputs were stat'ed for the index (the same rule for them)
        self.touched_ns = 0
        self.paths: list[list[Any]] = []
        self.jobs: dict[str, dict[str, Any]] = {}
        self._ok: dict[int, bool] = {}     # path id -> stat still as recorded and trusted (this run)
        self._as_path: dict[int, Path] = {}
        self.dirty_outputs = False          # an output was verified by its bytes: record its settled stat
        self.out_dir = ""                   # the output folder it is of (recorded, and checked on load)
        self.xxh3: str | None = None        # of the bytes on disk this run read or wrote last (None: neither)

    @classmethod
    def load(cls, cache_dir: Path, out_dir: Path, fingerprint: str) -> "BuildIndex":
        name = xxhash.xxh3_64_hexdigest(str(out_dir).encode()) + ".json"
        index = cls(CacheLayout(cache_dir).builds / name, fingerprint)
        try:
            raw = index.path.read_bytes()
            index.xxh3 = file_digest(raw)
            data = json.loads(raw)
            if (isinstance(data, dict) and data.get("format") == FORMAT and data.get("fingerprint") == fingerprint
                    and data.get("out_dir") == str(out_dir)):
                index.recorded_ns = int(data["recorded_ns"])
                index.outputs_ns = int(data["outputs_ns"])
                index.touched_ns = int(data.get("touched_ns", 0))
                index.paths = list(data["paths"])
                index.jobs = dict(data["jobs"])
        except (OSError, ValueError, KeyError, TypeError):
            index.paths, index.jobs = [], {}
        index.out_dir = str(out_dir)
        return index

    def outputs(self) -> dict[str, tuple[str, str]]:
        """output_rel -> (source path, XXH3 of the output) of every job recorded."""
        out: dict[str, tuple[str, str]] = {}
        for rel, e in self.jobs.items():
            try:
                out[rel] = (str(self.paths[e["src"]][0]), str(e["xxh3"]))
            except (LookupError, TypeError):
                continue
        return out

    def _path_ok(self, i: int, stat: Callable[[str], os.stat_result]) -> bool:
        ok = False
        try:
            rec = self.paths[i]
            try:
                st = stat(rec[0])
            except FileNotFoundError:
                ok = len(rec) == 1          # recorded absent, still absent
            except OSError:
                ok = False
            else:
                ok = (rec[1:] == _sig(st) and not racy(st.st_mtime_ns, self.recorded_ns)
                      and not racy(st.st_ctime_ns, self.recorded_ns))
        except (IndexError, TypeError):
            ok = False
        self._ok[i] = ok
        return ok

    def lookup(self, job: ShaderJob, output: Path, depfile: bool,
               stat: Callable[[str], os.stat_result]) -> dict[str, Any] | None:
        """The recorded entry of ``job`` when nothing it depends on changed, else None."""
        e = self.jobs.get(job.output_rel)
        if e is None:
            return None
        memo = self._ok
        try:
            if (e["stage"] != job.stage.value or e["defines"] != [list(d) for d in job.defines]
                    or self.paths[e["src"]][0] != str(job.source)):
                return None
            for ids in ((e["src"],), e["inc"], e["probe"]):
                for i in ids:
                    ok = memo.get(i)
                    if ok is None:
                        ok = self._path_ok(i, stat)
                    if not ok:
                        return None
            if not self._output_ok(str(output), e["out"], e["xxh3"], e["size"]):
                return None
            if depfile:
                if e.get("dep") is None or not self._output_ok(str(output) + ".d", e["dep"][0], e["dep"][1],
                                                               e["dep"][2]):
                    return None
            elif e.get("dep") is not None:
                return None     # a depfile was written then; this build writes none and must say so
            self.diagnostics(e)     # a malformed record decides by content
        except (KeyError, IndexError, TypeError, ValueError):
            return None
        return e

    def _output_ok(self, path: str, sig: list[int], digest: str, size: int) -> bool:
        try:
            st = os.stat(path)
        except OSError:
            return False
        if st.st_size != size:
            return False
        if (sig == _sig(st) and self.outputs_ns - max(st.st_mtime_ns, st.st_ctime_ns) > RACY_NS):
            return True
        # written in the last run, or touched since: decide by the bytes
        try:
            with open(path, "rb") as f:
                data = f.read()
        except OSError:
            return False
        if file_digest(data) != digest:
            return False
        self.dirty_outputs = True      # rewrite with the settled stat
        return True

    def includes(self, e: dict[str, Any]) -> tuple[list[Path], list[Path]]:
        """The include and probe paths of an entry (one Path object per file)."""
        return [self._path(i) for i in e["inc"]], [self._path(i) for i in e["probe"]]

    @staticmethod
    def diagnostics(e: dict[str, Any]) -> list[Diagnostic]:
        """The warnings recorded with an entry, replayed as a compile would report them."""
        return [Diagnostic(f, line, sev, msg, list(chain), src) for f, line, sev, msg, chain, src in e.get("diag", ())]

    def _path(self, i: int) -> Path:
        p = self._as_path.get(i)
        if p is None:
            p = self._as_path[i] = Path(self.paths[i][0])
        return p

    def write(self, run_start_ns: int, records: list[IndexRecord], touched: bool) -> None:
        """Record this run: one (job, output, key, xxh3, size, includes,
        probes, depfile digest, diagnostics) per shader whose output is in place. Paths
        modified since ``run_start_ns`` leave their jobs out."""
        ids: dict[str, int] = {}
        paths: list[list[Any]] = []
        bad: set[int] = set()

        def pid(p: str) -> int:
            i = ids.get(p)
            if i is None:
                i = ids[p] = len(paths)
                try:
                    st = os.stat(p)
                except FileNotFoundError:
                    paths.append([p])
                except OSError:
                    paths.append([p])
                    bad.add(i)
                else:
                    paths.append([p, *_sig(st)])
                    if max(st.st_mtime_ns, st.st_ctime_ns) >= run_start_ns:
                        bad.add(i)
            return i

        jobs: dict[str, Any] = {}
        outputs_ns = time.time_ns()     # before any output is stat'ed below
        for job, output, key, digest, size, incs, probes, dep_digest, diags in records:
            src = pid(str(job.source))
            inc = [pid(p) for p in incs]
            probe = [pid(p) for p in probes]
            if src in bad or any(i in bad for i in inc) or any(i in bad for i in probe):
                continue
            if len(paths[src]) == 1 or any(len(paths[i]) == 1 for i in inc) or \
                    any(len(paths[i]) != 1 for i in probe):
                continue            # changed under us: an include gone or a probe now there
            try:
                out_sig = _sig(os.stat(output))
                dep = None
                if dep_digest is not None:
                    dst = os.stat(str(output) + ".d")
                    dep = [_sig(dst), dep_digest, dst.st_size]
            except OSError:
                continue
            jobs[job.output_rel] = {"src": src, "stage": job.stage.value, "defines": [list(d) for d in job.defines],
                                    "inc": inc, "probe": probe, "key": key, "xxh3": digest, "size": size,
                                    "out": out_sig, "dep": dep}
            if diags:
                jobs[job.output_rel]["diag"] = [[d.file, d.line, d.severity, d.message, d.chain, d.source_line]
                                                for d in diags]
        doc = {"format": FORMAT, "fingerprint": self.fingerprint, "out_dir": self.out_dir,
               "recorded_ns": run_start_ns, "outputs_ns": outputs_ns, "touched_ns": run_start_ns if touched else self.touched_ns,
               "paths": paths, "jobs": jobs}
        raw = json.dumps(doc, separators=(",", ":")).encode()
        try:
            # builds/ made if missing and never followed if a link (a shared cache): inside the cache folder
            atomic_write(self.path, raw, inside=self.path.parent.parent)
        except OSError:
            return      # an index is an optimisation: a read-only cache only makes the next no-op slower
        # what the next run loads: the no-op record vouches for these bytes
        self.xxh3 = file_digest(raw)
        self.recorded_ns, self.outputs_ns = run_start_ns, outputs_ns
        if touched:
            self.touched_ns = run_start_ns
        self.paths, self.jobs = paths, jobs
        self._ok, self._as_path = {}, {}

    def needs_touch(self, now_ns: int) -> bool:
        return now_ns - self.touched_ns > TOUCH_EVERY_NS


def fingerprint(parts: dict[str, Any]) -> str:
    """The settings an index was recorded with (tool version, engine
    identity, every compile flag), as BLAKE3: an index is used only under
    the same fingerprint, and a crafted config must not pass for another."""
    return content_digest(json.dumps(parts, sort_keys=True, default=str).encode())
