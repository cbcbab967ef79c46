#!/usr/bin/env python3
"""Save-to-output latency of `himalaya-shaderc watch` on the real filesystem.

50 edits of a leaf shader and 50 of a header with 10 dependents. For each
edit: the time from the write to the new .spv in place (the last of them
for the header), the watcher's own batch time (planning, compiling,
writing), and the set it rebuilt, checked against the expected one.

usage: .venv/bin/python bench/watch.py [--edits 50]
Writes its section of docs/benchmarks.md and docs/benchmarks-watch.json.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _doc import REPO, machine, machine_line, write_section  # noqa: E402

WORK = Path(os.environ.get("BENCH_WORK", "/tmp/himalaya-bench")) / "watch"


def pct(xs: list[float], p: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(round(p / 100 * (len(xs) - 1))))]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--edits", type=int, default=50)
    a = ap.parse_args()
    shutil.rmtree(WORK, ignore_errors=True)
    tree = WORK / "shaders"
    shutil.copytree(REPO / "shaders", tree)
    (tree / "bench").mkdir()
    (tree / "bench/hdr.glsl").write_text("const float K = 0.0;\n")
    for i in range(10):
        (tree / f"bench/dep{i}.frag").write_text(
            f'#version 450\n#include "hdr.glsl"\nlayout(location = 0) out vec4 o;\nvoid main() {{ o = vec4(K + {i}.0); }}\n')
    leaf = tree / "bench/leaf.frag"
    leaf.write_text("#version 450\nlayout(location = 0) out vec4 o;\nvoid main() { o = vec4(0.0); }\n")
    env = dict(os.environ, NO_COLOR="1")
    p = subprocess.Popen([str(REPO / ".venv/bin/himalaya-shaderc"), "watch", "shaders", "--json"], cwd=WORK,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    events: list[dict] = []
    threading.Thread(target=lambda: [events.append(json.loads(line)) for line in p.stdout], daemon=True).start()  # type: ignore[union-attr]

    def wait_batch(n: int, timeout: float = 30) -> dict:
        deadline = time.time() + timeout
        while time.time() < deadline:
            b = [e for e in events[n:] if e["event"] == "batch"]
            if b:
                return b[0]
            time.sleep(0.002)
        raise SystemExit(f"no batch event; stderr: {p.stderr.read() if p.poll() is not None else ''}")  # type: ignore[union-attr]

    wait_batch(0, 60)
    out = WORK / "build/shaders/bench"
    results: dict[str, dict] = {}
    for name, target, outs, expected in (
            ("leaf shader", leaf, [out / "leaf.frag.spv"], {"shaders/bench/leaf.frag"}),
            ("header with 10 dependents", tree / "bench/hdr.glsl", [out / f"dep{i}.frag.spv" for i in range(10)],
             {f"shaders/bench/dep{i}.frag" for i in range(10)})):
        lat, batch, wrong = [], [], 0
        for k in range(1, a.edits + 1):
            time.sleep(0.15)   # let the watcher settle: each edit is its own batch
            before = {o: o.stat().st_mtime_ns for o in outs}
            n = len(events)
            text = target.read_text()
            new = text.replace("0.0", f"{k}.0", 1) if k == 1 else text.replace(f"{k - 1}.0", f"{k}.0", 1)
            t0 = time.perf_counter()
            target.write_text(new)
            pending = set(outs)
            deadline = time.time() + 30
            while pending and time.time() < deadline:
                for o in list(pending):
                    try:
                        if o.stat().st_mtime_ns != before[o]:
                            pending.discard(o)
                    except FileNotFoundError:
                        pass
                if pending:
                    time.sleep(0.001)
            lat.append(time.perf_counter() - t0)
            b = wait_batch(n)
            batch.append(b["seconds"])
            if set(b["rebuilt"]) != expected:
                wrong += 1
        over = [x - y for x, y in zip(lat, batch)]
        results[name] = {"edits": a.edits, "latency_p50": pct(lat, 50), "latency_p95": pct(lat, 95),
                         "batch_p50": pct(batch, 50), "batch_p95": pct(batch, 95),
                         "overhead_p50": pct(over, 50), "overhead_p95": pct(over, 95),
                         "wrong_rebuild_sets": wrong, "expected": sorted(expected)}
    p.send_signal(2)
    rc = p.wait(20)
    doc = {"machine": machine(), "results": results, "watch_exit": rc}
    (REPO / "docs/benchmarks-watch.json").write_text(json.dumps(doc, indent=1))
    rows = [f"| {n} | {r['edits']} | {r['latency_p50'] * 1000:.0f} | {r['latency_p95'] * 1000:.0f} | "
            f"{r['batch_p50'] * 1000:.0f} | {r['batch_p95'] * 1000:.0f} | {r['overhead_p95'] * 1000:.0f} | "
            f"{r['edits'] - r['wrong_rebuild_sets']}/{r['edits']} |" for n, r in results.items()]
    md = "\n".join([
        "## watch: save-to-output latency", "",
        machine_line(),
        f"Command: `.venv/bin/python bench/watch.py --edits {a.edits}` (the real CLI on the real filesystem; "
        "a batch starts after a quiet gap of 8 ms).", "",
        "latency = from the write to the new `.spv` in place (the last of the 10 for the header); batch = the "
        "watcher's own time for the batch (plan, compile, write); overhead = latency − batch, the part the "
        "target bounds (p95 under 30 ms for the leaf edit).", "",
        "| edited | edits | latency p50 ms | p95 | batch p50 ms | p95 | overhead p95 ms | exactly the dependents rebuilt |",
        "|---|---|---|---|---|---|---|---|", *rows, "", f"Watch exited with {rc} on Ctrl-C.", ""])
    write_section("watch", md)
    print(md)


if __name__ == "__main__":
    main()
