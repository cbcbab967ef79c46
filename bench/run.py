#!/usr/bin/env python3
"""Benchmark: himalaya-shaderc (both engines) against ninja + glslc -MD and
ninja + glslangValidator --depfile, same machine, same run, same flags.

For every tree, contender and scenario it records wall time (median, min,
max over --runs), CPU time, peak memory, and the error: outputs that differ
from a clean build by the same contender, dependents that should have been
rebuilt and were not, and shaders rebuilt needlessly.

usage: .venv/bin/python bench/run.py [--trees bundled,corpus,gen2000,gen10000] [--runs 5] [-j N]
                                    [--big-at 10000] [--big-peer-runs 1] [--big-peers "ninja + glslc"]
Trees of --big-at shaders or more run the contenders other than
himalaya-shaderc (glslang) --big-peer-runs times, and only those named by
--big-peers (each cold build of one takes minutes there); the doc says so.
Writes its section of docs/benchmarks.md and docs/benchmarks.json.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
SHARED = REPO.parent / "shared"
WORK = Path(os.environ.get("BENCH_WORK", "/tmp/himalaya-bench"))
HS = [str(REPO / ".venv/bin/himalaya-shaderc")]
HS_SERVER = [str(REPO / ".venv/bin/himalaya-shaderc-server")]    # the opt-in build server
sys.path.insert(0, str(REPO))
from himalaya_shaderc.stages import stage_of  # noqa: E402


def run_measured(cmd: list[str], cwd: Path) -> dict:
    """Wall, CPU (user+sys) and peak RSS of one command. CPU comes from
    os.wait4 on the child, which covers ninja's compilers. The peak comes
    from GNU time around the command: a child forked from this (large)
    bench process starts with its resident set, so the ru_maxrss of a
    direct child reads at least the bench's own size (ninja's no-op showed
    33 MB that way). ru_maxrss is the largest single process of the tree."""
    import tempfile
    with tempfile.TemporaryFile() as fo, tempfile.TemporaryFile() as fe, \
            tempfile.NamedTemporaryFile(suffix=".rss") as rss:
        t0 = time.perf_counter()
        p = subprocess.Popen(["/usr/bin/time", "-f", "%M", "-o", rss.name, *cmd], cwd=cwd, stdout=fo, stderr=fe)
        _, status, ru = os.wait4(p.pid, 0)
        wall = time.perf_counter() - t0
        p.returncode = os.waitstatus_to_exitcode(status)
        fo.seek(0)
        fe.seek(0)
        out, err = fo.read(), fe.read()
        lines = Path(rss.name).read_text().split()
        peak_kb = int(lines[-1]) if lines and lines[-1].isdigit() else 0
    return {"wall": wall, "rc": p.returncode, "stdout": out.decode("utf-8", "replace"),
            "stderr": err.decode("utf-8", "replace"), "cpu": ru.ru_utime + ru.ru_stime,
            "rss_mb": peak_kb / 1024}


class Contender:
    name = ""

    def __init__(self, tree: Path, work: Path, jobs: int) -> None:
        self.tree, self.work, self.jobs = tree, work, jobs
        self.out = work / "out"

    def clean(self) -> None:
        shutil.rmtree(self.work, ignore_errors=True)
        self.work.mkdir(parents=True)

    def command(self) -> list[str]:
        raise NotImplementedError

    def rebuilt(self, result: dict) -> set[str]:
        raise NotImplementedError

    def outputs(self) -> dict[str, bytes]:
        return {p.relative_to(self.out).as_posix(): p.read_bytes() for p in self.out.rglob("*.spv")}


class Himalaya(Contender):
    def __init__(self, tree: Path, work: Path, jobs: int, engine: str) -> None:
        super().__init__(tree, work, jobs)
        self.engine = engine
        self.name = f"himalaya-shaderc ({engine})"
        self.served = False

    def command(self) -> list[str]:
        return (HS_SERVER if self.served else HS) + [
            "build", str(self.tree), "-o", str(self.out), "--cache-dir", str(self.work / "cache"),
            "--engine", self.engine, "-j", str(self.jobs), "--json"]

    def rebuilt(self, result: dict) -> set[str]:
        """Compiled, or brought up to date from the cache: served under a
        cache key other than the one of the previous build (the new content),
        or its output rewritten."""
        doc = json.loads(result["stdout"])
        self.keys_before = getattr(self, "keys_before", {})
        out = set()
        keys = {}
        for s in doc["shaders"]:
            rel = str(Path(s["source"]).resolve().relative_to(self.tree))
            keys[rel] = s.get("key")
            if (s["status"] == "compiled" or self.mtime_before.get(rel + ".spv") != self._mtime(rel + ".spv")
                    or (rel in self.keys_before and self.keys_before[rel] != s.get("key"))):
                out.add(rel)
        self.keys_before = keys
        # served from the cache after a content check, not by the build index
        # (which serves with 0 seconds): the tool looked at the change. A
        # cache key covers the shader's own source only (the includes are
        # checked against the entry's record), so a restored header brings
        # back the same key, and an output whose bytes did not change is not
        # rewritten.
        self.checked = {str(Path(s["source"]).resolve().relative_to(self.tree)) for s in doc["shaders"]
                        if s["status"] == "cached" and s.get("seconds", 0) > 0}
        return out

    def record(self, result: dict) -> None:
        """Remember the keys of a preparing build (see rebuilt)."""
        try:
            doc = json.loads(result["stdout"])
        except ValueError:
            return
        self.keys_before = {str(Path(s["source"]).resolve().relative_to(self.tree)): s.get("key")
                            for s in doc["shaders"]}

    def _mtime(self, rel: str) -> int | None:
        try:
            return (self.out / rel).stat().st_mtime_ns
        except OSError:
            return None

    def snapshot(self) -> None:
        self.mtime_before = {p.relative_to(self.out).as_posix(): p.stat().st_mtime_ns for p in self.out.rglob("*.spv")}


class Served(Himalaya):
    """himalaya-shaderc (glslang) through the build server that main()
    started before the first tree (`himalaya-shaderc-server start`; its
    start-up is reported apart, in no row). Each build is a fresh fork of
    the warm server and keeps nothing (see server.py), so a cold build here
    still compiles every shader. The client's wall time is the build's; CPU
    adds the forked build's (server status), and the peak is the larger of
    the client's and the forked build's (its workers included)."""

    def __init__(self, tree: Path, work: Path, jobs: int) -> None:
        super().__init__(tree, work, jobs, "glslang")
        self.name = SERVED
        self.served = True

    def adjust(self, r: dict) -> None:
        last = server_status()["last_build"]
        r["cpu"] += last["cpu_s"]
        r["rss_mb"] = max(r["rss_mb"], last["peak_kb"] / 1024)


SERVED = "himalaya-shaderc (glslang, server)"


def server_status() -> dict:
    p = subprocess.run(HS_SERVER + ["status", "--json"], capture_output=True, text=True)
    return json.loads(p.stdout)


class Ninja(Contender):
    def __init__(self, tree: Path, work: Path, jobs: int, compiler: str) -> None:
        super().__init__(tree, work, jobs)
        self.compiler = compiler
        self.name = f"ninja + {compiler}"

    def write_ninja(self) -> None:
        if self.compiler == "glslc":
            rule = ("rule cc\n  command = glslc --target-env=vulkan1.3 -O -I {root} -MD -MF $out.d $in -o $out\n"
                    "  depfile = $out.d\n  deps = gcc\n")
        else:
            rule = ("rule cc\n  command = glslangValidator -V --target-env vulkan1.3 -g0 -I{root} "
                    "--depfile $out.d $in -o $out > /dev/null\n  depfile = $out.d\n  deps = gcc\n")
        lines = [rule.format(root=self.tree)]
        for f in sorted(self.tree.rglob("*")):
            if f.is_file() and stage_of(f):
                rel = f.relative_to(self.tree).as_posix()
                lines.append(f"build {self.out}/{rel}.spv: cc {f}\n")
        (self.work / "build.ninja").write_text("".join(lines))

    def clean(self) -> None:
        super().clean()
        self.write_ninja()

    def command(self) -> list[str]:
        return ["ninja", "-j", str(self.jobs), "-k", "0", "-v", "-C", str(self.work)]

    def rebuilt(self, result: dict) -> set[str]:
        out = set()
        for m in re.finditer(r" -o (\S+)\.spv", result["stdout"]):
            out.add(str(Path(m.group(1)).relative_to(self.out)))
        return out


def dependents(tree: Path, header: Path) -> set[str]:
    """Reference: shaders whose clean-build depfile lists ``header`` (himalaya --depfile, verified
    against its own include tests)."""
    ref = WORK / "ref-deps"
    shutil.rmtree(ref, ignore_errors=True)
    subprocess.run(HS + ["build", str(tree), "-o", str(ref / "out"), "--cache-dir", str(ref / "cache"),
                         "--depfile", "-q"], cwd=ref.parent, capture_output=True)
    out = set()
    for d in (ref / "out").rglob("*.spv.d"):       # not the tree's manifest.json.d
        text = d.read_text().replace("\\\n", " ")
        _, _, deps = text.partition(": ")
        for tok in re.split(r"(?<!\\)\s+", deps.strip()):
            tok = re.sub(r"\\(.)", r"\1", tok).replace("$$", "$")
            if tok and (ref.parent / tok).resolve() == header.resolve():
                out.add(d.relative_to(ref / "out").as_posix()[:-len(".spv.d")])
    return out


def pick_header(tree: Path) -> Path:
    """The header included by the most shaders."""
    counts: dict[Path, int] = {}
    for f in tree.rglob("*"):
        if f.is_file() and stage_of(f):
            for m in re.finditer(r'#\s*include\s*[<"]([^>"]+)[>"]', f.read_text(errors="replace")):
                for cand in (f.parent / m.group(1), tree / m.group(1)):
                    if cand.is_file():
                        counts[cand.resolve()] = counts.get(cand.resolve(), 0) + 1
                        break
    return max(counts, key=lambda p: counts[p])


_edits = [0]


def edit(path: Path) -> None:
    """A real change: a new constant, inside the include guard of a header
    (after its first #define) or at the end of a shader. Its value differs
    on every call, as a developer's next edit would: a repeated edit would be
    served by himalaya's cache from the second run on, and measure a hit,
    not a rebuild (each new tree state gets its own clean reference build)."""
    _edits[0] += 1
    lines = path.read_text().splitlines(keepends=True)
    new = f"const float HIMALAYA_BENCH_EDIT = {_edits[0]}.0;\n"
    at = next((i + 1 for i, l in enumerate(lines) if l.lstrip().startswith("#define")), None)
    if path.suffix == ".glsl" and at is not None:
        lines.insert(at, new)
    else:
        lines.append("\n" + new)
    path.write_text("".join(lines))


def measure(c: Contender, runs: int, prepare, expected_fn, floor: list[str] | None = None) -> dict:
    """``floor``: a command timed just before each run (the no-op floor), so
    that the ratio compares two figures of the same moments on this
    (noisy, shared) machine."""
    walls, cpus, rss, stale, missed, needless, rcs, floors_ = [], [], [], [], [], [], [], []
    for _ in range(runs):
        prepare()
        if hasattr(c, "snapshot"):
            c.snapshot()
        if floor:
            floors_.append(run_measured(floor, c.work)["wall"])
        r = run_measured(c.command(), c.work)
        if hasattr(c, "adjust"):
            c.adjust(r)
        walls.append(r["wall"])
        cpus.append(r["cpu"])
        rss.append(r["rss_mb"])
        rcs.append(r["rc"])
        got = c.rebuilt(r)
        expected = expected_fn()
        if expected is not None:
            missed.append(len(expected - got - getattr(c, "checked", set())))
            needless.append(len(got - expected))
        stale.append(c.stale_count())
    return {"wall_median": statistics.median(walls), "wall_min": min(walls), "wall_max": max(walls),
            "cpu_median": statistics.median(cpus), "peak_rss_mb": max(rss), "stale": max(stale),
            "missed": max(missed) if missed else 0, "needless": max(needless) if needless else 0,
            "rc": sorted(set(rcs)), "runs": runs, **({"floor_median": statistics.median(floors_)} if floors_ else {})}


def bench_tree(name: str, src: Path, runs: int, jobs: int, big_peer_runs: int = 1,
               big_peers: tuple[str, ...] = ("ninja + glslc",), big_at: int = 10000,
               only: tuple[str, ...] = ()) -> dict:
    tree = WORK / name / "tree"
    shutil.rmtree(WORK / name, ignore_errors=True)
    shutil.copytree(src, tree, symlinks=True)
    tree = tree.resolve()
    header = pick_header(tree)
    shaders_sorted = [f for f in sorted(tree.rglob("*")) if f.is_file() and stage_of(f)]
    # a shader without includes if there is one, else one that does not depend on the edited header
    leaf = next((f for f in shaders_sorted if "include" not in f.read_text(errors="replace")), None)
    hdeps_early = dependents(tree, header)
    if leaf is None:
        leaf = next((f for f in shaders_sorted if f.relative_to(tree).as_posix() not in hdeps_early),
                    shaders_sorted[0])
    header_saved = WORK / name / "header.orig"
    leaf_saved = WORK / name / "leaf.orig"
    shutil.copy2(header, header_saved)
    shutil.copy2(leaf, leaf_saved)
    hdeps = hdeps_early
    results: dict[str, dict] = {}
    contenders = [Himalaya(tree, WORK / name / "hs-lib", jobs, "glslang"),
                  Served(tree, WORK / name / "hs-server", jobs),
                  Himalaya(tree, WORK / name / "hs-gv", jobs, "glslangValidator"),
                  Ninja(tree, WORK / name / "ninja-glslc", jobs, "glslc"),
                  Ninja(tree, WORK / name / "ninja-gv", jobs, "glslangValidator")]
    n_shaders = sum(1 for f in tree.rglob("*") if f.is_file() and stage_of(f))
    big = n_shaders >= big_at
    fast = ("himalaya-shaderc (glslang)", SERVED)
    if big:
        contenders = [c for c in contenders if c.name in fast or c.name in big_peers]
    if only:
        contenders = [c for c in contenders if c.name in only]
    for c in contenders:
        c_runs = big_peer_runs if big and c.name not in fast else runs
        print(f"[{name}] {c.name} x{c_runs}", flush=True)

        def reference() -> dict[str, bytes]:
            ref = type(c).__new__(type(c))
            ref.__dict__.update(c.__dict__)
            ref.work = c.work.parent / (c.work.name + "-ref")
            ref.out = ref.work / "out"
            ref.clean()
            subprocess.run(ref.command(), cwd=ref.work, capture_output=True)
            return ref.outputs()

        refs: dict[str, dict[str, bytes]] = {}

        def stale_count() -> int:
            import hashlib
            h = hashlib.sha256()
            for f in sorted(tree.rglob("*")):
                if f.is_file():
                    h.update(str(f).encode() + f.read_bytes())
            state = h.hexdigest()
            if state not in refs:
                refs[state] = reference()
            ref = refs[state]
            mine = c.outputs()
            return sum(1 for k in set(ref) | set(mine) if ref.get(k) != mine.get(k))

        c.stale_count = stale_count  # type: ignore[attr-defined]
        # Restoring between runs gives a new mtime (plain copy): only the cp -p
        # scenario keeps the old one.
        restore = lambda: (shutil.copy(header_saved, header), shutil.copy(leaf_saved, leaf))  # noqa: E731
        def build() -> None:
            r = run_measured(c.command(), c.work)
            if hasattr(c, "record"):
                c.record(r)
        all_shaders = {f.relative_to(tree).as_posix() for f in tree.rglob("*") if f.is_file() and stage_of(f)}
        r: dict[str, dict] = {}
        r["cold"] = measure(c, c_runs, lambda: (restore(), c.clean()), lambda: None)
        restore(); c.clean(); build()
        r["no-op"] = measure(c, c_runs, lambda: None, lambda: set(),
                             floor_command(tree) if isinstance(c, Himalaya) else None)
        # A settled tree, as make or CMake find it long after the last edit:
        # every input and output older than the build index's racy window
        # (2 s), and the no-ops that re-check what was that young already run.
        for _ in range(2):
            time.sleep(SETTLE_S)
            run_measured(c.command(), c.work)
        r["settled no-op"] = measure(c, c_runs, lambda: None, lambda: set(),
                                     floor_command(tree) if isinstance(c, Himalaya) else None)

        def prep_header_edit() -> None:
            restore(); build(); edit(header)
        r["header edit"] = measure(c, c_runs, prep_header_edit, lambda: hdeps)

        def prep_header_restore() -> None:
            restore(); build(); edit(header); build()
            subprocess.run(["cp", "-p", str(header_saved), str(header)], check=True)
        r["header restored (cp -p)"] = measure(c, c_runs, prep_header_restore, lambda: hdeps)

        def prep_leaf() -> None:
            restore(); build(); edit(leaf)
        r["leaf edit"] = measure(c, c_runs, prep_leaf, lambda: {leaf.relative_to(tree).as_posix()})
        restore()
        results[c.name] = r
        del all_shaders
    extra = floors(tree, jobs, runs, WORK / name)
    return {"tree": name, "shaders": n_shaders, "extra": extra, "peak": "GNU time",
            "header": header.relative_to(tree).as_posix(), "header_dependents": len(hdeps),
            "leaf": leaf.relative_to(tree).as_posix(), "results": results}


def floor_command(tree: Path) -> list[str]:
    """The no-op floor, what ninja pays: the venv's interpreter start with
    nothing imported (``python -I``) plus a stat of every
    shader and header under the tree, in one fresh process."""
    script = ("import os, sys\n"
              "for root, dirs, files in os.walk(sys.argv[1]):\n"
              "    for f in files:\n"
              "        if f.endswith(('.glsl', '.h', '.vert', '.frag', '.comp', '.geom', '.tesc', '.tese', '.rgen',"
              " '.rchit', '.rahit', '.rmiss', '.rint', '.rcall', '.mesh', '.task')):\n"
              "            os.stat(os.path.join(root, f))\n")
    return [str(REPO / ".venv/bin/python"), "-I", "-c", script, str(tree)]


def floors(tree: Path, jobs: int, runs: int, work: Path) -> dict:
    """The no-op floor on its own, and the compile-work limit of a cold
    build: the per-shader compile seconds (front end, optimiser, validator:
    each shader's "seconds" in the --json report) of a one-shot -j1 cold
    build, summed, divided by -j."""
    floor = [run_measured(floor_command(tree), work)["wall"] for _ in range(runs)]
    out: dict = {"noop_floor": statistics.median(floor)}
    c = Himalaya(tree, work / "hs-j1", 1, "glslang")
    walls, work_s = [], []
    for _ in range(min(runs, 3)):
        c.clean()
        r = run_measured(c.command(), c.work)
        walls.append(r["wall"])
        work_s.append(sum(sh["seconds"] for sh in json.loads(r["stdout"])["shaders"]
                          if sh["status"] in ("compiled", "failed")))
    out["cold_j1"] = statistics.median(walls)
    out["compile_work_j1"] = statistics.median(work_s)
    out["compile_work_limit"] = out["compile_work_j1"] / jobs
    return out


def startup(runs: int) -> float:
    return statistics.median(run_measured(HS + ["--help"], REPO)["wall"] for _ in range(max(runs, 7)))


def machine() -> dict:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from _doc import machine as base, version as ver

    return {**base(), "himalaya-shaderc": ver(HS + ["--version"]), "glslc": ver(["glslc", "--version"]),
            "glslangValidator": ver(["glslangValidator", "--version"]), "ninja": ver(["ninja", "--version"])}


def markdown(doc: dict) -> str:
    m = doc["machine"]
    out = ["## build: himalaya-shaderc against ninja + glslc and ninja + glslangValidator", "",
           f"Machine: {m['cores']} cores, {m['cpu']}, {m['os']}, Python {m['python']}.",
           f"Tools: {m['himalaya-shaderc']}; {m['glslc']}; glslangValidator {m['glslangValidator']}; ninja {m['ninja']}.",
           f"Command: `{doc['command']}` ({doc['runs']} runs per cell, -j {doc['jobs']}).", "",
           "Error columns: **stale** = outputs that differ from a clean build by the same contender; "
           "**missed** = dependents that should have been rebuilt and were not; **needless** = shaders rebuilt "
           "that did not need it. A fast answer that is stale is wrong. Peak MB is the largest resident "
           "set of one process (for ninja, of ninja or one compiler it ran), from GNU time around the "
           "command. "
           "Every edit writes a new value (never one a cache has seen), so an edit row times a rebuild; "
           "the **no-op** row runs right after a build, which left the record of that no-op (the no-op "
           "fast path, `cli/noop.py`), so it replays it, checking the outputs written a moment before by "
           "content (git's racy-git rule); the **settled no-op** row runs once every file is older than 2 s "
           "and two no-ops have run, as make or CMake find a tree long after the last edit: its replay "
           "only stats. A failed shader is a cached failure: its no-op replays the same diagnostics and "
           "exit code. Exit 1 on the corpus: 2 of its shaders use "
           "GL_EXT_descriptor_heap, which no contender's glslang knows.", "",
           f"Start-up: `himalaya-shaderc --help` {doc['startup'] * 1000:.0f} ms (median of 7; target under "
           f"{HELP_MAX_S * 1000:.0f} ms: {'met' if doc['startup'] < HELP_MAX_S else 'not met'}).", ""]
    if doc.get("server"):
        sv = doc["server"]
        out += [f"**{SERVED}** is the same build through the build server (`himalaya-shaderc-server start`, "
                f"run once before the first tree: {sv['start_s']:.2f} s until it answered, of which "
                f"{sv['warm_s']:.2f} s loading glslang and building its tables; "
                + (f"{sv['rss_mb']:.0f} MB resident at the end; " if sv.get("rss_mb") else "")
                + "that start-up is in no row). Every build there is a fresh fork of the warm server that "
                "keeps nothing between builds, so its cold rows compile every shader. Its CPU column adds the "
                "forked build's CPU (workers included) to the client's, and its peak is the larger of the two.",
                ""]
    for t in doc["trees"]:
        out += [f"### {t['tree']} ({t['shaders']} shaders; header edited: `{t['header']}`, "
                f"{t['header_dependents']} dependents; leaf: `{t['leaf']}`)", "",
                f"From `{t.get('command', doc['command'])}`" + (f", {t['date']}" if t.get("date") else "") + "; "
                f"{t['results'][next(iter(t['results']))]['cold']['runs']} runs for himalaya-shaderc (glslang)"
                + ("; the others ran " + ", ".join(f"{n} x{r['cold']['runs']}" for n, r in t["results"].items()
                                                    if n != "himalaya-shaderc (glslang)"
                                                    and n not in t.get("carried", {}))) + ".", "",
                *([] if t.get("peak") == "GNU time" else [
                    "Peak MB here was read from os.wait4 on a direct child of the bench process, which starts "
                    "with the bench's own resident set, so it is at least the bench's size at that moment (it "
                    "grows with the reference outputs it holds); wall, CPU and the error columns are "
                    "unaffected. Runs after this one take the peak from GNU time around the command "
                    "(bench/scale.py gives the 10,000-shader peak that way).", ""]),
                "| contender | scenario | wall median s | min | max | CPU s | peak MB | stale | missed | needless | exit |",
                "|---|---|---|---|---|---|---|---|---|---|---|"]
        for cname, when in t.get("carried", {}).items():
            out += [f"Rows of **{cname}** come from an earlier run ({when}), not this one; they are kept for "
                    "reference and enter no target below.", ""]
        for name, scen in t["results"].items():
            for s, r in scen.items():
                out.append(f"| {name}{' (earlier run)' if name in t.get('carried', {}) else ''} | {s} | {r['wall_median']:.3f} | {r['wall_min']:.3f} | {r['wall_max']:.3f} | "
                           f"{r['cpu_median']:.2f} | {r['peak_rss_mb']:.0f} | {r['stale']} | {r['missed']} | "
                           f"{r['needless']} | {','.join(map(str, r['rc']))} |")
        out.append("")
        out += targets(t)
        out.append("")
    return "\n".join(out) + "\n"


# Issue #17's targets, for the one-shot build (no server). No-op: at most
# x1.5 the floor and under this many seconds; header edit: at least this
# many times faster than ninja + glslc; leaf edit: at most this many times
# its time; cold: at least this many times faster, and within x1.2 of the
# compile-work limit.
NOOP_MAX_S = {"bundled": 0.045, "corpus": 0.07}
HEADER_X = {"bundled": 3.0, "corpus": 1.0}
LEAF_MAX_X = {"bundled": 1.2}
COLD_X = {"corpus": 18.0}
HELP_MAX_S = 0.060
SETTLE_S = 2.1       # past the build index's racy window (RACY_NS, 2 s)


def targets(t: dict) -> list[str]:
    """The issue's targets for this tree, checked against this run
    (one-shot `himalaya-shaderc build`; the server rows enter none)."""
    r = t["results"]
    peer = r.get("ninja + glslc", {})
    e = t["extra"]
    name = t["tree"]
    lines = ["| target | measured | met |", "|---|---|---|"]

    def row(what: str, value: str, ok: bool) -> None:
        lines.append(f"| {what} | {value} | {'yes' if ok else 'no'} |")

    hs = r.get("himalaya-shaderc (glslang)")
    if not hs:
        return []
    for scenario in ("no-op", "settled no-op"):
        if scenario not in hs:
            continue
        noop = hs[scenario]["wall_median"]
        fl = hs[scenario].get("floor_median", e["noop_floor"])
        row(f"{scenario}: at most x1.5 the floor (`python -I -c pass` + a stat of every input, timed before "
            f"each run)", f"{noop:.3f} s against {fl:.3f} s: x{noop / fl:.2f}", noop <= 1.5 * fl)
        if name in NOOP_MAX_S:
            row(f"{scenario}: under {NOOP_MAX_S[name]:.3f} s", f"{noop:.3f} s", noop < NOOP_MAX_S[name])
    if peer and name in LEAF_MAX_X:
        x = hs["leaf edit"]["wall_median"] / peer["leaf edit"]["wall_median"]
        row(f"leaf edit: at most x{LEAF_MAX_X[name]:g} ninja + glslc",
            f"x{x:.2f} ({hs['leaf edit']['wall_median']:.3f} s against {peer['leaf edit']['wall_median']:.3f} s)",
            x <= LEAF_MAX_X[name])
    if peer and name in HEADER_X:
        x = peer["header edit"]["wall_median"] / hs["header edit"]["wall_median"]
        row(f"one header edited: at least x{HEADER_X[name]:g} faster than ninja + glslc",
            f"x{x:.2f} ({hs['header edit']['wall_median']:.3f} s against {peer['header edit']['wall_median']:.3f} s)",
            x >= HEADER_X[name])
    if peer and name in COLD_X:
        cold = hs["cold"]["wall_median"]
        x = peer["cold"]["wall_median"] / cold
        row(f"cold: at least x{COLD_X[name]:g} faster than ninja + glslc",
            f"x{x:.1f} ({cold:.3f} s against {peer['cold']['wall_median']:.3f} s)", x >= COLD_X[name])
        if "compile_work_limit" in e:
            lim = e["compile_work_limit"]
            row("cold: within x1.2 of the compile-work limit (per-shader compile seconds of a -j1 cold build, "
                "summed, / -j)", f"{cold:.3f} s against {lim:.3f} s ({e['compile_work_j1']:.3f} s / -j): "
                f"x{cold / lim:.2f}", cold <= 1.2 * lim)
    errs = sum(s["stale"] + s["missed"] + s["needless"] for s in hs.values())
    row("error: 0 stale, 0 missed, 0 needless in every scenario", f"{errs} in all", errs == 0)
    return lines


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trees", default="bundled,corpus,gen2000,gen10000")
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("-j", "--jobs", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--big-peer-runs", type=int, default=1)
    ap.add_argument("--big-peers", default="ninja + glslc",
                    help="on big trees, the contenders besides himalaya-shaderc (glslang) that run, comma-separated")
    ap.add_argument("--big-at", type=int, default=10000,
                    help="a tree of this many shaders or more is big: its slow contenders run --big-peer-runs times")
    ap.add_argument("--merge", action="store_true",
                    help="keep the other trees of docs/benchmarks.json (each tree records its own command)")
    ap.add_argument("--render", action="store_true", help="only write the docs section from docs/benchmarks.json")
    ap.add_argument("--only", default="",
                    help="run only these contenders (comma-separated names); the rows go to stdout and "
                         "$BENCH_WORK/only.json, not to the docs, whose tables need every contender")
    a = ap.parse_args()
    if a.render:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from _doc import write_section

        doc = json.loads((REPO / "docs/benchmarks.json").read_text())
        write_section("build", markdown(doc) + scale(doc))
        print(markdown(doc))
        return
    trees = {"bundled": REPO / "shaders", "corpus": SHARED / "corpus/saschawillems-vulkan-glsl"}
    for n in (2000, 10000):
        gen = WORK / f"gen{n}-src"
        if f"gen{n}" in a.trees and not gen.exists():
            subprocess.run([sys.executable, str(SHARED / "tools/gen_corpus.py"), str(gen), "--shaders", str(n),
                            "--headers", "200", "--fan-in", "8", "--depth", "5", "--rt"], check=True)
        trees[f"gen{n}"] = gen
    doc = {"machine": machine(), "runs": a.runs, "jobs": a.jobs, "startup": startup(a.runs),
           "command": "bench/run.py " + " ".join(sys.argv[1:]), "trees": []}
    carried: dict[str, dict] = {}
    if a.merge and (REPO / "docs/benchmarks.json").exists():
        old = json.loads((REPO / "docs/benchmarks.json").read_text())
        wanted = a.trees.split(",")
        doc["trees"] = [t for t in old.get("trees", []) if t["tree"] not in wanted]
        for t in doc["trees"]:
            t.setdefault("command", old.get("command"))
        carried = {t["tree"]: t for t in old.get("trees", []) if t["tree"] in wanted}
        if old.get("server"):
            doc["server"] = old["server"]
    # The server contender's server, in a folder of the bench's own (a user's server is left alone).
    os.environ["HIMALAYA_SHADERC_SERVER_DIR"] = str(WORK / "server")
    only = tuple(n.strip() for n in a.only.split(",") if n.strip())
    if only:
        for name in a.trees.split(","):
            t = bench_tree(name, trees[name], a.runs, a.jobs, a.big_peer_runs,
                           tuple(p.strip() for p in a.big_peers.split(",")), a.big_at, only)
            doc["trees"].append(t)
            for cname, rows in t["results"].items():
                for scenario, r in rows.items():
                    floor = f" floor {r['floor_median']:.3f} s" if "floor_median" in r else ""
                    print(f"[{name}] {cname} {scenario}: {r['wall_median']:.3f} s (min {r['wall_min']:.3f}, "
                          f"cpu {r['cpu_median']:.3f}){floor} rc {r['rc']} stale {r['stale']} "
                          f"missed {r['missed']} needless {r['needless']}")
            print(f"[{name}] no-op floor {t['extra']['noop_floor']:.3f} s")
        (WORK / "only.json").write_text(json.dumps(doc, indent=1))
        return
    subprocess.run(HS_SERVER + ["stop"], capture_output=True)
    t0 = time.perf_counter()
    subprocess.run(HS_SERVER + ["start", "--idle", "7200"], check=True, capture_output=True)
    doc["server"] = {"start_s": time.perf_counter() - t0, **server_status()["start"]}
    for name in a.trees.split(","):
        t = bench_tree(name, trees[name], a.runs, a.jobs, a.big_peer_runs,
                       tuple(p.strip() for p in a.big_peers.split(",")), a.big_at)
        t["command"] = doc["command"]
        t["date"] = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
        # --merge: contenders this run left out of a tree keep their rows of the earlier run, marked as such
        before = carried.get(name)
        if before:
            for cname, rows in before["results"].items():
                if cname not in t["results"]:
                    t["results"][cname] = rows
                    t.setdefault("carried", {})[cname] = before.get("carried", {}).get(
                        cname, f"{before.get('date', 'an earlier run')}, `{before.get('command', '?')}`")
        doc["trees"].append(t)
        (REPO / "docs/benchmarks.json").write_text(json.dumps(doc, indent=1))
    doc["server"]["rss_mb"] = server_status()["rss_kb"] / 1024
    subprocess.run(HS_SERVER + ["stop"], capture_output=True)
    (REPO / "docs/benchmarks.json").write_text(json.dumps(doc, indent=1))
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from _doc import write_section

    md = markdown(doc) + scale(doc)
    write_section("build", md)
    print(md)


def scale(doc: dict) -> str:
    """Scale targets between the generated trees of 2,000 and 10,000 shaders."""
    t = {x["tree"]: x for x in doc["trees"]}
    if "gen2000" not in t or "gen10000" not in t:
        return ""
    a, b = (t[n]["results"]["himalaya-shaderc (glslang)"] for n in ("gen2000", "gen10000"))
    per_a = a["cold"]["wall_median"] / t["gen2000"]["shaders"]
    per_b = b["cold"]["wall_median"] / t["gen10000"]["shaders"]
    peak = max(s["peak_rss_mb"] for s in b.values())
    rows = [("cold time per shader at 10,000 within x1.3 of that at 2,000",
             f"{per_b * 1000:.2f} ms against {per_a * 1000:.2f} ms: x{per_b / per_a:.2f}", per_b <= 1.3 * per_a),
            ("peak memory under 300 MB at 10,000", f"{peak:.0f} MB", peak < 300),
            ("no-op under 2 s at 10,000", f"{b['no-op']['wall_median']:.2f} s", b["no-op"]["wall_median"] < 2)]
    return "\n".join(["### scale (himalaya-shaderc, in-process engine)", "", "| target | measured | met |",
                      "|---|---|---|", *[f"| {n} | {v} | {'yes' if ok else 'no'} |" for n, v, ok in rows], ""]) + "\n"


if __name__ == "__main__":
    main()
