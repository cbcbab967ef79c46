#!/usr/bin/env python3
"""Scale probe on the generated trees (gen_corpus.py --headers 200 --fan-in 8
--depth 5 --rt at 2,000 and 10,000 shaders): himalaya-shaderc cold and no-op
wall time, CPU and peak memory (os.wait4), and ninja + glslc cold on the
2,000-shader tree, in one run; and ``pipelines`` on a file of 10,000 compute
pipelines (one shader, one template), cold (a fresh cache) and cached. A cold build here takes minutes for the peers
(tens of seconds for us), so this probe runs --runs times (default 3), not
the five of bench/run.py.

usage: .venv/bin/python bench/scale.py [--runs 3] [--no-peer]
Writes its section of docs/benchmarks.md and docs/benchmarks-scale.json.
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

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _doc import REPO, machine, machine_line, write_section  # noqa: E402
from run import Ninja, WORK, SHARED, run_measured  # noqa: E402

HS = [str(REPO / ".venv/bin/himalaya-shaderc")]


def gen(n: int) -> Path:
    d = WORK / f"gen{n}-src"
    if not d.exists():
        subprocess.run([sys.executable, str(SHARED / "tools/gen_corpus.py"), str(d), "--shaders", str(n),
                        "--headers", "200", "--fan-in", "8", "--depth", "5", "--rt"], check=True)
    return d


PIPELINES = 10_000


def gen_pipelines(n: int) -> Path:
    """A pipelines file of ``n`` compute pipelines on one shader, each
    from one template (what tests/test_pipelines_schema.py reads at 2,000)."""
    d = WORK / f"pipelines{n}"
    d.mkdir(parents=True, exist_ok=True)
    (d / "k.comp").write_text("#version 450\nlayout(local_size_x = 1) in;\nvoid main() {}\n")
    tables = "".join(f'[[compute]]\nname = "k{i}"\nextends = "t"\n\n' for i in range(n))
    (d / "pipelines.toml").write_text('[layouts.s]\nbindings = []\n\n[templates.t]\nshader = "k.comp"\n'
                                      'layouts = ["s"]\n\n' + tables)
    return d


def pipelines_case(runs: int) -> dict[str, list[float]]:
    """``pipelines`` on PIPELINES pipelines: cold and cached wall and CPU seconds."""
    d = gen_pipelines(PIPELINES)
    out: dict[str, list[float]] = {"cold": [], "cold_cpu": [], "cached": [], "cached_cpu": []}
    for _ in range(runs):
        shutil.rmtree(d / "cache", ignore_errors=True)
        for kind in ("cold", "cached"):
            r = run_measured(HS + ["pipelines", "pipelines.toml", "--cache-dir", "cache", "-q"], d)
            if r["rc"] != 0:
                raise SystemExit(f"pipelines failed:\n{r['stderr']}")
            out[kind].append(r["wall"])
            out[kind + "_cpu"].append(r["cpu"])
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--no-peer", action="store_true")
    a = ap.parse_args()
    res: dict[str, dict] = {}
    for n in (2000, 10000):
        tree = gen(n)
        work = WORK / f"scale{n}"
        cold, noop = [], []
        for _ in range(a.runs):
            shutil.rmtree(work, ignore_errors=True)
            work.mkdir(parents=True)
            cmd = HS + ["build", str(tree), "-o", str(work / "out"), "--cache-dir", str(work / "cache"), "-q"]
            cold.append(run_measured(cmd, work))
            noop.append(run_measured(cmd, work))
        res[f"gen{n}"] = {"shaders": n, "cold": [r["wall"] for r in cold], "cold_cpu": [r["cpu"] for r in cold],
                          "cold_rss_mb": [r["rss_mb"] for r in cold], "noop": [r["wall"] for r in noop],
                          "noop_rss_mb": [r["rss_mb"] for r in noop], "rc": sorted({r["rc"] for r in cold + noop})}
        print(n, statistics.median(res[f"gen{n}"]["cold"]), statistics.median(res[f"gen{n}"]["noop"]), flush=True)
    res["pipelines10000"] = pipelines_case(a.runs)
    print("pipelines", statistics.median(res["pipelines10000"]["cold"]),
          statistics.median(res["pipelines10000"]["cached"]), flush=True)
    if not a.no_peer:
        tree = gen(2000).resolve()
        c = Ninja(tree, WORK / "scale-ninja", os.cpu_count() or 1, "glslc")
        c.clean()
        r = run_measured(c.command(), c.work)
        res["ninja_glslc_gen2000_cold"] = {"wall": r["wall"], "cpu": r["cpu"], "rc": r["rc"]}
    (REPO / "docs/benchmarks-scale.json").write_text(json.dumps({"machine": machine(), "runs": a.runs, **res}, indent=1))
    g2, g10 = res["gen2000"], res["gen10000"]
    m = statistics.median
    per2, per10 = m(g2["cold"]) / 2000, m(g10["cold"]) / 10000
    peak = max(g10["cold_rss_mb"] + g10["noop_rss_mb"])
    rows = [f"| {name} | {m(r['cold']):.2f} | {m(r['cold_cpu']):.1f} | {max(r['cold_rss_mb']):.0f} | "
            f"{m(r['noop']):.2f} | {max(r['noop_rss_mb']):.0f} |" for name, r in (("2,000", g2), ("10,000", g10))]
    peer = res.get("ninja_glslc_gen2000_cold")
    pl = res["pipelines10000"]
    md = "\n".join([
        "## scale: generated trees (himalaya-shaderc, in-process engine, -j 2)", "",
        machine_line(), f"Command: `.venv/bin/python bench/scale.py {' '.join(sys.argv[1:])}` (medians of {a.runs}; "
        "`gen_corpus.py --headers 200 --fan-in 8 --depth 5 --rt`: every shader includes about 27 headers).", "",
        "| shaders | cold s | cold CPU s | cold peak MB | no-op s | no-op peak MB |", "|---|---|---|---|---|---|",
        *rows, "",
        "| target | measured | met |", "|---|---|---|",
        f"| cold time per shader at 10,000 within x1.3 of that at 2,000 | {per10 * 1000:.2f} ms against "
        f"{per2 * 1000:.2f} ms: x{per10 / per2:.2f} | {'yes' if per10 <= 1.3 * per2 else 'no'} |",
        f"| peak memory under 300 MB at 10,000 | {peak:.0f} MB | {'yes' if peak < 300 else 'no'} |",
        f"| no-op under 2 s at 10,000 | {m(g10['noop']):.2f} s | {'yes' if m(g10['noop']) < 2 else 'no'} |",
        f"| `pipelines` on {PIPELINES:,} compute pipelines (lavapipe), cold / cached | {m(pl['cold']):.1f} s "
        f"({m(pl['cold_cpu']):.1f} s CPU) / {m(pl['cached']):.1f} s ({m(pl['cached_cpu']):.1f} s CPU) | |",
        *([f"| (peer) ninja + glslc cold on 2,000, one run | {peer['wall']:.1f} s against our "
           f"{m(g2['cold']):.1f} s: x{peer['wall'] / m(g2['cold']):.1f} | |"] if peer else []), ""])
    write_section("scale", md)
    print(md)


if __name__ == "__main__":
    main()
