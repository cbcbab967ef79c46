#!/usr/bin/env python3
"""Benchmark of a warm `himalaya-shaderc reflect` against a no-op `build`,
on the shared corpus, through the console script (one-shot, as neither
command goes to the opt-in build server).

Both share one cache and output folder. After a cold build and a cold
reflect, each is run once unmeasured (the first warm run after a write
re-hashes what it wrote less than 2 s before: the build index's racy-stat
rule), then once measured. The target: the warm reflect costs at most x1.5
the no-op build.

usage: .venv/bin/python bench/reflect.py [--runs 1]
Writes its section of docs/benchmarks.md and docs/benchmarks-reflect.json.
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
from datetime import datetime, timezone
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _doc import REPO, machine, machine_line, write_section  # noqa: E402

HS = str(REPO / ".venv/bin/himalaya-shaderc")
CORPUS = REPO.parent / "shared" / "corpus" / "saschawillems-vulkan-glsl"


def wall(cmd: list[str], cwd: Path) -> float:
    t = time.perf_counter()
    p = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)
    took = time.perf_counter() - t
    if p.returncode not in (0, 1) or "Traceback" in p.stderr:   # 1: the corpus's two known failures
        raise SystemExit(f"{' '.join(cmd)} failed:\n{p.stderr}")
    return took


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=1)
    a = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="hs-bench-reflect-"))
    try:
        common = [str(CORPUS), "--cache-dir", "cache", "-o", "out"]
        build = [HS, "build", *common, "-q"]
        reflect = [HS, "reflect", *common, "--json"]
        cold_build = wall(build, work)
        cold_reflect = wall(reflect, work)
        time.sleep(2.1)
        wall(build, work)
        wall(reflect, work)
        noop, warm = [], []
        for _ in range(a.runs):
            noop.append(wall(build, work))
            warm.append(wall(reflect, work))
        load = os.getloadavg()
    finally:
        shutil.rmtree(work, ignore_errors=True)
    n, w = statistics.median(noop), statistics.median(warm)
    ratio = w / n
    when = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    doc = {"command": f"bench/reflect.py --runs {a.runs}", "when": when, "machine": machine(),
           "load_average_1m": round(load[0], 2), "cold_build_s": round(cold_build, 3),
           "cold_reflect_s": round(cold_reflect, 3), "noop_build_s": [round(x, 3) for x in noop],
           "warm_reflect_s": [round(x, 3) for x in warm], "ratio": round(ratio, 2), "target": 1.5}
    (REPO / "docs" / "benchmarks-reflect.json").write_text(json.dumps(doc, indent=1) + "\n")
    runs = "one run" if a.runs == 1 else f"medians of {a.runs} runs"
    md = "\n".join([
        "## reflect: shared corpus (347 shaders)", "",
        f"From `bench/reflect.py --runs {a.runs}`, {when}, {runs}; 1-minute load average "
        f"{load[0]:.2f} at the end: the 2 cores were shared with other work, so one run is noisy. "
        f"{machine_line()}", "",
        "| command | wall s |", "|---|---|",
        f"| cold `build` (345 compiled, 2 failed) | {cold_build:.3f} |",
        f"| cold `reflect` after it (the binding-preserving compiles, spirv-cross) | {cold_reflect:.3f} |",
        f"| no-op `build` | {n:.3f} |",
        f"| warm `reflect --json` | {w:.3f} |", "",
        f"Target: a warm `reflect` costs at most x1.5 a no-op build: x{ratio:.2f}, "
        f"{'met' if ratio <= 1.5 else 'not met'}.", ""])
    write_section("reflect", md)
    print(md)


if __name__ == "__main__":
    main()
