#!/usr/bin/env python3
"""The build server against one-shot builds, interleaved A/B: the numbers
behind keeping or removing the server (issue #17).

For each tree: two copies, each built once; then --runs rounds of no-op
builds (one-shot, served, in alternating order), then --runs rounds of a
leaf edit (each round writes a new value into the leaf shader of both
copies, so each timed build compiles exactly one shader). Walls of the
whole `himalaya-shaderc build` process; medians over the rounds. On a
shared machine timings drift; interleaving puts both contenders in the
same drift.

usage: .venv/bin/python bench/server_ab.py [--trees bundled,corpus] [--runs 21]
Writes docs/server-ab.json and prints a table.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
HS = str(REPO / ".venv/bin/himalaya-shaderc")
WORK = Path(os.environ.get("BENCH_WORK", "/tmp/himalaya-bench")) / "server-ab"
TREES = {"bundled": (REPO / "shaders", "fullscreen.vert"),
         "corpus": (REPO.parent / "shared/corpus/saschawillems-vulkan-glsl", "base/textoverlay.frag")}


def timed(cmd: list[str], cwd: Path) -> float:
    t0 = time.perf_counter()
    p = subprocess.run(cmd, cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    wall = time.perf_counter() - t0
    if p.returncode not in (0, 1) or "Traceback" in p.stderr:
        raise SystemExit(f"{cmd} in {cwd}: exit {p.returncode}\n{p.stderr}")
    return wall


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trees", default="bundled,corpus")
    ap.add_argument("--runs", type=int, default=21)
    a = ap.parse_args()
    shutil.rmtree(WORK, ignore_errors=True)
    WORK.mkdir(parents=True)
    env_dir = WORK / "server"
    os.environ["HIMALAYA_SHADERC_SERVER_DIR"] = str(env_dir)
    subprocess.run([HS, "server", "start", "--idle", "3600"], check=True, capture_output=True)
    doc: dict = {"command": "bench/server_ab.py " + " ".join(sys.argv[1:]), "runs": a.runs, "trees": {}}
    try:
        for name in a.trees.split(","):
            src, leaf = TREES[name]
            modes = {"one-shot": ["--no-server"], "server": []}
            roots = {}
            for m in modes:
                roots[m] = WORK / name / m
                shutil.copytree(src, roots[m] / "tree")
                timed([HS, "build", "tree", "--json", *modes[m]], roots[m])
            time.sleep(2.5)      # outputs older than the index's racy window: a no-op only stats
            walls: dict[str, dict[str, list[float]]] = {m: {"no-op": [], "leaf edit": []} for m in modes}
            for scenario in ("no-op", "leaf edit"):
                for r in range(a.runs):
                    order = list(modes) if r % 2 == 0 else list(modes)[::-1]
                    for m in order:
                        if scenario == "leaf edit":
                            p = roots[m] / "tree" / leaf
                            p.write_text(p.read_text() + f"\n// edit {r}\n")
                        walls[m][scenario].append(timed([HS, "build", "tree", "--json", *modes[m]], roots[m]))
            med = {m: {s: statistics.median(v) for s, v in sc.items()} for m, sc in walls.items()}
            doc["trees"][name] = {"median": med, "walls": walls,
                                  "speedup": {s: med["one-shot"][s] / med["server"][s] for s in ("no-op", "leaf edit")}}
    finally:
        subprocess.run([HS, "server", "stop"], capture_output=True)
    doc["date"] = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    (REPO / "docs/server-ab.json").write_text(json.dumps(doc, indent=1))
    print(f"{doc['command']}, {doc['date']}, medians of {a.runs} interleaved rounds")
    print("| tree | scenario | one-shot s | server s | one-shot / server |")
    print("|---|---|---|---|---|")
    for name, t in doc["trees"].items():
        for s in ("no-op", "leaf edit"):
            print(f"| {name} | {s} | {t['median']['one-shot'][s]:.3f} | {t['median']['server'][s]:.3f} | "
                  f"x{t['speedup'][s]:.2f} |")


if __name__ == "__main__":
    main()
