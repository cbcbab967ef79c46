#!/usr/bin/env python3
"""What checking a remote hit costs, on the shared corpus: a fresh local
preprocess of the shader (its includes and probes) and spirv-val, per hit.

A writer fills a ``file://`` remote; then a reader with an empty local
cache builds the corpus from it, A (the checks) and B (the checks left
out, for the comparison only) interleaved, ``--runs`` times each. Each
check is also timed where it runs, per hit.

usage: .venv/bin/python bench/remote_checks.py [--runs 5]
"""
from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
CORPUS = REPO.parent / "shared/corpus/saschawillems-vulkan-glsl"


def build(tmp: Path, cache: str, remote: Path) -> None:
    from himalaya_shaderc.cli.group import main

    args = ["build", str(CORPUS), "--project-dir", str(CORPUS), "-o", str(tmp / "out"), "--cache-dir", str(tmp / cache),
            "--remote", f"file://{remote}", "-q", "-j", "1"]
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        try:
            main(args, standalone_mode=False)
        except SystemExit:
            pass


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=5)
    a = ap.parse_args()
    from himalaya_shaderc.cache.compiler import CachedShaderCompiler
    from himalaya_shaderc.compile import ShaderCompiler
    from himalaya_shaderc.compile.spirv_tools import SpirvTools

    per: dict[str, list[float]] = {"preprocess": [], "spirv-val": []}
    real_problem = CachedShaderCompiler._foreign_problem
    real_deps, real_val = ShaderCompiler.dependencies, SpirvTools.validate

    def timed(name: str, fn: Any) -> Any:
        def wrapper(*args: Any, **kw: Any) -> Any:
            t = time.perf_counter()
            try:
                return fn(*args, **kw)
            finally:
                per[name].append(time.perf_counter() - t)
        return wrapper

    with tempfile.TemporaryDirectory(prefix="himalaya-checks-") as t:
        tmp = Path(t)
        remote = tmp / "remote"
        os.chdir(tmp)
        build(tmp, "writer-cache", remote)
        walls: dict[str, list[float]] = {"A": [], "B": []}
        hits = 0
        for i in range(a.runs):
            for side in ("A", "B"):
                shutil.rmtree(tmp / "reader-cache", ignore_errors=True)
                shutil.rmtree(tmp / "out", ignore_errors=True)
                if side == "A":
                    ShaderCompiler.dependencies = timed("preprocess", real_deps)   # type: ignore[method-assign]
                    SpirvTools.validate = timed("spirv-val", real_val)             # type: ignore[method-assign]
                    CachedShaderCompiler._foreign_problem = real_problem           # type: ignore[method-assign]
                    before = len(per["preprocess"])
                else:
                    CachedShaderCompiler._foreign_problem = lambda *x: None        # type: ignore[method-assign]
                t0 = time.perf_counter()
                build(tmp, "reader-cache", remote)
                walls[side].append(time.perf_counter() - t0)
                if side == "A":
                    hits = len(per["preprocess"]) - before
                    stats = json.loads((tmp / "reader-cache" / "stats.log").read_text().splitlines()[-1])
                    assert stats["remote_rejected"] == 0 and stats["remote_hits"] == hits, stats
                ShaderCompiler.dependencies, SpirvTools.validate = real_deps, real_val  # type: ignore[method-assign]
    print(f"{hits} remote hits a build; {a.runs} runs each, A/B interleaved")
    for name, xs in per.items():
        print(f"  {name}: median {statistics.median(xs) * 1e3:.2f} ms, mean {statistics.mean(xs) * 1e3:.2f} ms "
              f"per hit ({len(xs)} timed)")
    ma, mb = statistics.median(walls["A"]), statistics.median(walls["B"])
    print(f"  build from the remote: {ma:.2f} s with the checks, {mb:.2f} s without (median), "
          f"{(ma - mb) / max(hits, 1) * 1e3:.2f} ms per hit")


if __name__ == "__main__":
    main()
