#!/usr/bin/env python3
"""watch's batch time, its session pool of forked workers against threads,
A/B interleaved in one process.

Two watchers over two copies of one tree (the bundled shaders/ plus a leaf
shader and a header with 10 dependents): A compiles in its session pool
(what watch does), B on threads (what watch did before, with no crash
isolation). Each round edits the leaf, then the header, in both trees, the
order of A and B alternating, and takes each watcher's own batch time
(plan, compile, write: the "batch" event's seconds).

usage: .venv/bin/python bench/watch_pool.py [--rounds 40]
"""
from __future__ import annotations

import argparse
import os
import shutil
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _doc import REPO, machine_line  # noqa: E402

from himalaya_shaderc import watch  # noqa: E402
from himalaya_shaderc.builder.runner import BuildSettings  # noqa: E402
from himalaya_shaderc.compile.types import CompileOptions  # noqa: E402

WORK = Path(os.environ.get("BENCH_WORK", "/tmp/himalaya-bench")) / "watch-pool"


def tree(root: Path) -> Path:
    shutil.copytree(REPO / "shaders", root / "shaders")
    b = root / "shaders/bench"
    b.mkdir()
    (b / "hdr.glsl").write_text("const float K = 0.0;\n")
    for i in range(10):
        (b / f"dep{i}.frag").write_text(
            f'#version 450\n#include "hdr.glsl"\nlayout(location = 0) out vec4 o;\nvoid main() {{ o = vec4(K + {i}.0); }}\n')
    (b / "leaf.frag").write_text("#version 450\nlayout(location = 0) out vec4 o;\nvoid main() { o = vec4(0.0); }\n")
    return root


def watcher(root: Path, pool: bool) -> watch.Watcher:
    src = (root / "shaders").resolve()
    s = BuildSettings(sources=[src], out_dir=root / "build", cache_dir=root / "cache", jobs=os.cpu_count() or 1,
                      options=CompileOptions(include_roots=(src,), project_dir=root.resolve()))
    w = watch.Watcher(s)
    usable = watch.SessionWorkers.usable
    if not pool:
        watch.SessionWorkers.usable = staticmethod(lambda cached: False)     # type: ignore[method-assign]
    try:
        w.start()
    finally:
        watch.SessionWorkers.usable = usable      # type: ignore[method-assign]
    assert (w.workers is not None) == pool
    return w


def edit(path: Path, k: int) -> None:
    text = path.read_text()
    path.write_text(text.replace("0.0", f"{k}.0", 1) if k == 1 else text.replace(f"{k - 1}.0", f"{k}.0", 1))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=40)
    a = ap.parse_args()
    shutil.rmtree(WORK, ignore_errors=True)
    roots = {"pool": tree(WORK / "pool"), "threads": tree(WORK / "threads")}
    ws = {name: watcher(root, name == "pool") for name, root in roots.items()}
    times: dict[tuple[str, str], list[float]] = {}
    for k in range(1, a.rounds + 1):
        order = ["pool", "threads"] if k % 2 else ["threads", "pool"]
        for what, rel, n in (("leaf", "shaders/bench/leaf.frag", 1), ("header", "shaders/bench/hdr.glsl", 10)):
            for name in order:
                w, path = ws[name], roots[name] / rel
                edit(path, k)
                w.cached.new_run()
                ev = w.apply({path})
                built = [e for e in ev if e.event == "built"]
                assert len(built) == n and all(e.changed for e in built), [e.to_json() for e in ev]
                times.setdefault((what, name), []).append(w.last_seconds)
    for w in ws.values():
        w.close()
    print(machine_line())
    print(f"Command: `.venv/bin/python bench/watch_pool.py --rounds {a.rounds}` (A/B interleaved, one process)")
    print("| batch | threads median ms | session pool median ms | difference ms |")
    print("|---|---|---|---|")
    for what, label in (("leaf", "leaf edit (1 miss)"), ("header", "header edit (10 misses)")):
        t, p = statistics.median(times[(what, "threads")]), statistics.median(times[(what, "pool")])
        print(f"| {label}, median of {a.rounds} | {t * 1000:.1f} | {p * 1000:.1f} | {(p - t) * 1000:+.1f} |")


if __name__ == "__main__":
    main()
