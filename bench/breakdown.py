#!/usr/bin/env python3
"""Where the time of a build goes, on the shared corpus: the figures behind
docs/performance.md, measured in one run on this machine.

1. Start-up: a bare interpreter, `import himalaya_shaderc`, the CLI's imports.
2. glslang's per-process cost: the first compile of each #version builds its
   built-in symbol tables; later compiles of that version do not.
3. One process (-j1), in-process timers around the front end, the
   optimiser, the validator and the cache write, summed over the corpus.
4. -j2 cold: wall, the parent's CPU and the worker processes' CPU (rusage).
5. No-op: wall of the whole command against its imports.
6. The build server: its start-up, the client's own imports, and the
   served no-op and cold builds, client wall against the forked build's
   wall and CPU (server status).

usage: .venv/bin/python bench/breakdown.py [--runs 5]
Writes docs/breakdown.json and prints a summary (docs/performance.md quotes it).
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
PY = str(REPO / ".venv/bin/python")
CORPUS = REPO.parent / "shared/corpus/saschawillems-vulkan-glsl"
sys.path.insert(0, str(Path(__file__).resolve().parent))
from _doc import machine  # noqa: E402


def wall(cmd: list[str], runs: int, cwd: Path | None = None) -> float:
    out = []
    for _ in range(runs):
        t = time.perf_counter()
        subprocess.run(cmd, cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        out.append(time.perf_counter() - t)
    return statistics.median(out)


def startup(runs: int) -> dict[str, float]:
    return {what: wall([PY, "-c", code], runs) for what, code in (
        ("python -c pass", "pass"), ("import himalaya_shaderc", "import himalaya_shaderc"),
        ("import himalaya_shaderc.cli (click)", "import himalaya_shaderc.cli"),
        ("+ build command modules", "import himalaya_shaderc.cli.build, himalaya_shaderc.builder.runner, "
                                    "himalaya_shaderc.builder.index, himalaya_shaderc.builder.workers"))}


FIRST = r'''
import json, sys, time
from pathlib import Path
from himalaya_shaderc.compile import ShaderCompiler, CompileOptions
d = Path(sys.argv[1])
c = ShaderCompiler(CompileOptions(include_roots=(d,)))
t = time.perf_counter(); c.warm(); out = {"load glslang + SPIRV-Tools": time.perf_counter() - t}
for ver in ("450", "460"):
    for n in range(2):
        p = d / f"v{ver}_{n}.frag"
        p.write_text(f"#version {ver}\nlayout(location=0) out vec4 o;\nvoid main() {{ o = vec4({n}.0); }}\n")
        t = time.perf_counter(); assert c.compile_from_file(p).ok
        out[f"#version {ver}, {'first' if n == 0 else 'second'} compile"] = time.perf_counter() - t
print(json.dumps(out))
'''

SPLIT = r'''
import collections, json, sys, time
acc = collections.defaultdict(float)
def wrap(cls, name, label):
    orig = getattr(cls, name)
    def f(*a, **k):
        t = time.process_time(); r = orig(*a, **k); acc[label] += time.process_time() - t; return r
    setattr(cls, name, f)
import himalaya_shaderc.compile.glslang_lib as gl, himalaya_shaderc.compile.spirv_tools as st
import himalaya_shaderc.cache.compiler as cached, himalaya_shaderc.cache.disk as disk
wrap(gl.GlslangLibEngine, "compile", "front end (glslang, with the includer)")
wrap(st.SpirvTools, "optimize", "optimiser (SPIRV-Tools -O)")
wrap(st.SpirvTools, "validate", "validator (SPIRV-Tools)")
wrap(disk.DiskCache, "write", "cache write (.spv + .meta)")
wrap(cached.CachedShaderCompiler, "compile_prepared", "one miss, all of it")
import himalaya_shaderc.builder.runner as R
orig = R.run_build
def rb(*a, **k):
    t = time.process_time(); r = orig(*a, **k); acc["run_build (whole build)"] = time.process_time() - t; return r
R.run_build = rb
result = acc
'''

J2 = r'''
import json, resource, sys, time
import himalaya_shaderc.builder.runner as R
out = {}
orig = R.run_build
def rb(*a, **k):
    r0 = resource.getrusage(resource.RUSAGE_SELF); t = time.perf_counter()
    r = orig(*a, **k)
    r1 = resource.getrusage(resource.RUSAGE_SELF); c = resource.getrusage(resource.RUSAGE_CHILDREN)
    out.update(run_build_wall=time.perf_counter() - t,
               parent_cpu=r1.ru_utime - r0.ru_utime + r1.ru_stime - r0.ru_stime,
               workers_cpu=c.ru_utime + c.ru_stime)
    return r
R.run_build = rb
result = out
'''


# the build itself, after SPLIT or J2 set their timers: sys.argv = tree, out, cache, -jN
BUILD = '''
from himalaya_shaderc.cli import main
tree, out_dir, cache, jobs = sys.argv[1:5]
sys.argv = ["himalaya-shaderc", "build", tree, "-o", out_dir, "--cache-dir", cache, jobs, "-q"]
try:
    main()
except SystemExit:
    pass
print(json.dumps(result))
'''


def last_json(cmd: list[str]) -> dict:
    p = subprocess.run(cmd, capture_output=True, text=True)
    return json.loads(p.stdout.strip().splitlines()[-1])


def served(hs: list[str], work: Path, runs: int) -> dict:
    """The build server's figures: start-up, client imports, served no-op
    and cold -j1 / -j2 (client wall, and the forked build's wall and CPU)."""
    cli = [str(REPO / ".venv/bin/himalaya-shaderc-server")]
    t = time.perf_counter()
    subprocess.run(cli + ["start"], check=True, capture_output=True)
    out: dict = {"start (until it answers)": time.perf_counter() - t}

    def status() -> dict:
        return json.loads(subprocess.run(cli + ["status", "--json"], capture_output=True,
                                         text=True).stdout)

    try:
        out.update({f"server {k}": v for k, v in status()["start"].items()})
        out["client imports (himalaya_shaderc + server.client + server.protocol)"] = wall(
            [PY, "-c", "import himalaya_shaderc.server.client, himalaya_shaderc.server.protocol"], max(9, runs))

        def build(prepare, n: int, jobs: str = "-j2") -> dict[str, float]:
            walls, child, cpu = [], [], []
            for _ in range(n):
                prepare()
                time.sleep(0.2)          # the server forks its next spare child while idle
                t = time.perf_counter()
                subprocess.run(hs + [jobs], capture_output=True)
                walls.append(time.perf_counter() - t)
                last = status()["last_build"]
                child.append(last["wall_s"])
                cpu.append(last["cpu_s"])
            return {"client wall": statistics.median(walls), "forked build wall": statistics.median(child),
                    "forked build CPU": statistics.median(cpu)}

        def clean() -> None:
            shutil.rmtree(work / "o", ignore_errors=True)
            shutil.rmtree(work / "c", ignore_errors=True)

        out["cold -j1"] = build(clean, runs, "-j1")
        out["cold -j2"] = build(clean, runs)
        time.sleep(2.1)
        subprocess.run(hs, capture_output=True)
        out["no-op"] = build(lambda: None, max(9, runs))
    finally:
        subprocess.run(cli + ["stop"], capture_output=True)
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=5)
    a = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="himalaya-breakdown-"))
    os.environ["HIMALAYA_SHADERC_SERVER_DIR"] = str(work / "server")     # never a server of the user's
    try:
        doc: dict = {"machine": machine(), "runs": a.runs, "startup_s": startup(max(9, a.runs))}
        tree = work / "corpus"
        shutil.copytree(CORPUS, tree)
        (work / "tiny").mkdir()
        doc["glslang_per_process_s"] = last_json([PY, "-c", FIRST, str(work / "tiny")])
        def medians(script: str, jobs: str) -> dict[str, float]:
            got = []
            for _ in range(a.runs):
                shutil.rmtree(work / "o", ignore_errors=True)
                shutil.rmtree(work / "c", ignore_errors=True)
                got.append(last_json([PY, "-c", script + BUILD, str(tree), str(work / "o"), str(work / "c"), jobs]))
            return {k: statistics.median(g[k] for g in got) for k in got[0]}

        doc["j1_cpu_split_s"] = medians(SPLIT, "-j1")
        doc["j2_cold_s"] = medians(J2, "-j2")
        args = ["build", str(tree), "-o", str(work / "o"), "--cache-dir", str(work / "c"), "-q"]
        hs = [str(REPO / ".venv/bin/himalaya-shaderc"), *args]
        time.sleep(2.1)                  # past the racy window of the outputs just written
        subprocess.run(hs, capture_output=True)
        doc["noop_s"] = {"whole command": wall(hs, a.runs)}
        doc["server"] = served([str(REPO / ".venv/bin/himalaya-shaderc-server"), *args], work, a.runs)
        (REPO / "docs/breakdown.json").write_text(json.dumps(doc, indent=1))
        print(json.dumps(doc, indent=1))
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
