#!/usr/bin/env python3
"""Remote cache benchmark on the shared corpus: a cold local build (empty
local cache, no remote) against a cold local build with a warm remote
(Redis on loopback, filled by another checkout at another path), in one run.

usage: .venv/bin/python bench/remote.py [--runs 5]
Starts its own redis-server on a free loopback port and stops it after.
Writes its section of docs/benchmarks.md and docs/benchmarks-remote.json.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import socket
import statistics
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _doc import REPO, machine, machine_line, version, write_section  # noqa: E402

SHARED = REPO.parent / "shared"
CORPUS = SHARED / "corpus/saschawillems-vulkan-glsl"
WORK = Path(os.environ.get("BENCH_WORK", "/tmp/himalaya-bench")) / "remote"
HS = str(REPO / ".venv/bin/himalaya-shaderc")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=5)
    a = ap.parse_args()
    shutil.rmtree(WORK, ignore_errors=True)
    for side in ("filler", "consumer"):
        shutil.copytree(CORPUS, WORK / side / "tree", symlinks=True)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = subprocess.Popen(["redis-server", "--port", str(port), "--bind", "127.0.0.1", "--save", "",
                               "--appendonly", "no", "--maxmemory", "512mb", "--maxmemory-policy", "allkeys-lru"],
                              stdout=subprocess.DEVNULL)
    time.sleep(0.3)
    url = f"redis://127.0.0.1:{port}/0"
    try:
        def run(side: str, *extra: str) -> float:
            d = WORK / side
            shutil.rmtree(d / "cache", ignore_errors=True)
            shutil.rmtree(d / "build", ignore_errors=True)
            t = time.perf_counter()
            subprocess.run([HS, "build", "tree", "-q", *extra], cwd=d, capture_output=True)
            return time.perf_counter() - t

        run("filler", "--remote", url)                        # fills the remote
        cold = [run("consumer") for _ in range(a.runs)]
        warm = [run("consumer", "--remote", url) for _ in range(a.runs)]
        st = json.loads(subprocess.run([HS, "cache", "stats", "--json"], cwd=WORK / "consumer",
                                       capture_output=True, text=True).stdout)
    finally:
        server.kill()
        server.wait()
    res = {"machine": machine(), "runs": a.runs, "cold_local": cold, "cold_local_warm_remote": warm,
           "last_run": st["last_runs"][-1] if st["last_runs"] else {}, "redis": version(["redis-server", "--version"])}
    (REPO / "docs/benchmarks-remote.json").write_text(json.dumps(res, indent=1))
    c, w = statistics.median(cold), statistics.median(warm)
    last = res["last_run"]
    md = "\n".join([
        "## remote cache: shared corpus (347 shaders)", "",
        machine_line() + f" {res['redis']}, on loopback.",
        f"Command: `.venv/bin/python bench/remote.py --runs {a.runs}` (whole-process wall seconds; each run starts "
        "with an empty local cache and output folder).", "",
        "| build | median s | min | max |", "|---|---|---|---|",
        f"| cold local, no remote | {c:.3f} | {min(cold):.3f} | {max(cold):.3f} |",
        f"| cold local, warm remote (filled by another checkout at another path) | {w:.3f} | {min(warm):.3f} | {max(warm):.3f} |",
        "", f"Ratio: the warm remote makes a cold local build x{c / w:.1f} faster. Last run's counters: "
        f"{last.get('remote_hits', 0)} remote hits, {last.get('remote_misses', 0)} misses, "
        f"{last.get('remote_rejected', 0)} rejected, {last.get('remote_bytes_in', 0)} bytes in "
        "(the 2 shaders glslang 13.1.1 cannot compile travel as cached failures).", ""])
    write_section("remote", md)
    print(md)


if __name__ == "__main__":
    main()
