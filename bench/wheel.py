#!/usr/bin/env python3
"""A wheel from `python -m build`, installed into a fresh venv, against the
scripts/setup.sh install: cold builds of the bundled tree, interleaved A/B
rounds, medians (issue #17: the wheel's cold time within x1.1).

The wheel is built without build isolation and the fresh venv borrows this
venv's third-party packages through a .pth, as tests/test_wheel.py does (no
network); the package itself, with its compiled bindings, comes from the
wheel alone.

usage: .venv/bin/python bench/wheel.py [--runs 11]
Writes docs/wheel.json and prints the result.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import sysconfig
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
WORK = Path(os.environ.get("BENCH_WORK", "/tmp/himalaya-bench")) / "wheel"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=11)
    a = ap.parse_args()
    shutil.rmtree(WORK, ignore_errors=True)
    src = WORK / "src"
    for rel in filter(None, subprocess.run(["git", "ls-files", "-z"], cwd=REPO, capture_output=True,
                                           text=True, check=True).stdout.split("\0")):
        if (REPO / rel).is_file():
            (src / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(REPO / rel, src / rel)
    py = sys.executable
    subprocess.run([py, "-m", "build", "--wheel", "--no-isolation", "--outdir", str(WORK / "dist"), str(src)],
                   check=True, capture_output=True)
    wheel = next((WORK / "dist").glob("*.whl"))
    venv = WORK / "venv"
    subprocess.run([py, "-m", "venv", "--without-pip", str(venv)], check=True)
    subprocess.run([py, "-m", "pip", "--python", str(venv / "bin/python"), "install", "-q",
                    "--disable-pip-version-check", "--no-deps", "--no-index", str(wheel)], check=True)
    site = subprocess.run([str(venv / "bin/python"), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
                          capture_output=True, text=True, check=True).stdout.strip()
    (Path(site) / "deps-of-the-repo-venv.pth").write_text(sysconfig.get_path("purelib") + "\n")
    installs = {"wheel (fresh venv)": venv / "bin/himalaya-shaderc",
                "scripts/setup.sh (editable, compat)": REPO / ".venv/bin/himalaya-shaderc"}
    walls: dict[str, list[float]] = {k: [] for k in installs}
    env = dict(os.environ, NO_COLOR="1")
    for r in range(a.runs):
        order = list(installs) if r % 2 == 0 else list(installs)[::-1]
        for name in order:
            d = WORK / name.split()[0].replace("/", "_")
            shutil.rmtree(d, ignore_errors=True)
            shutil.copytree(REPO / "shaders", d / "shaders")
            t0 = time.perf_counter()
            p = subprocess.run([str(installs[name]), "build", "shaders"], cwd=d, capture_output=True, text=True,
                               env=env)
            walls[name].append(time.perf_counter() - t0)
            if p.returncode != 0 or "warning:" in p.stderr:
                raise SystemExit(f"{name}: exit {p.returncode}\n{p.stderr}")
    med = {k: statistics.median(v) for k, v in walls.items()}
    ratio = med["wheel (fresh venv)"] / med["scripts/setup.sh (editable, compat)"]
    doc = {"command": "bench/wheel.py " + " ".join(sys.argv[1:]), "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
           "runs": a.runs, "wheel": wheel.name, "cold_median_s": med, "walls": walls, "ratio": ratio}
    (REPO / "docs/wheel.json").write_text(json.dumps(doc, indent=1))
    for k, v in med.items():
        print(f"{k}: cold bundled build {v:.3f} s (median of {a.runs})")
    print(f"wheel / setup.sh: x{ratio:.2f} (target at most x1.1: {'met' if ratio <= 1.1 else 'not met'})")


if __name__ == "__main__":
    main()
