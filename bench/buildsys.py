#!/usr/bin/env python3
"""No-op cost of the build-system integrations on the bundled tree.

Contenders, interleaved round by round so that a load change on the
machine hits each alike:
- CMake + Ninja with cmake/HimalayaShaderc.cmake (the tool runs on every
  build: an always-run custom target);
- CMake + Ninja with the module it replaced (a custom command on a stamp
  and OUT/manifest.json.d), from git at --old-rev;
- ninja + glslc -MD, one edge per shader (bench/run.py's rule);
and, for scale, the always-run target's own command run directly, and a
bare `python -I -c pass` (the interpreter's start, which that command pays).
Each is built, left 2.5 s (so every file is older than the build index's
racy window, as a tree is long after its last edit) and run twice before
the timed rounds; each timed run of a build is `ninja -C <build folder>`, and each
must leave every output's bytes and mtime as they were.

usage: .venv/bin/python bench/buildsys.py [--rounds 20] [--old-rev 6cfafc1]
Writes its section of docs/benchmarks.md.
"""
from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _doc import REPO, machine_line, version, write_section  # noqa: E402

sys.path.insert(0, str(REPO))
from himalaya_shaderc.stages import stage_of  # noqa: E402

WORK = Path(os.environ.get("BENCH_WORK", "/tmp/himalaya-bench")) / "buildsys"
BIN = REPO / ".venv/bin"
TREE = REPO / "shaders"
CMAKELISTS = """cmake_minimum_required(VERSION 3.20)
project(renderer NONE)
list(APPEND CMAKE_MODULE_PATH "{module}")
include(HimalayaShaderc)
himalaya_add_shaders(shaders ALL SRC {tree} OUT shaders CACHE_DIR shader-cache)
"""
GLSLC_RULE = ("rule cc\n  command = glslc --target-env=vulkan1.3 -O -I {root} -MD -MF $out.d $in -o $out\n"
              "  depfile = $out.d\n  deps = gcc\n")


def cmake_project(name: str, module: Path) -> Path:
    src, build = WORK / name / "src", WORK / name / "build"
    src.mkdir(parents=True)
    (src / "CMakeLists.txt").write_text(CMAKELISTS.format(module=module, tree=TREE))
    subprocess.run([str(BIN / "cmake"), "-S", str(src), "-B", str(build), "-G", "Ninja",
                    f"-DHIMALAYA_SHADERC_EXECUTABLE={BIN / 'himalaya-shaderc'}"], check=True, capture_output=True)
    return build


def glslc_project() -> Path:
    build = WORK / "ninja-glslc"
    build.mkdir(parents=True)
    lines = [GLSLC_RULE.format(root=TREE)]
    for f in sorted(TREE.rglob("*")):
        if f.is_file() and stage_of(f):
            lines.append(f"build {build}/out/{f.relative_to(TREE).as_posix()}.spv: cc {f}\n")
    (build / "build.ninja").write_text("".join(lines))
    return build


def snapshot(build: Path) -> dict[str, tuple[int, bytes]]:
    return {str(p): (p.stat().st_mtime_ns, p.read_bytes()) for p in sorted(build.rglob("*.spv"))}


def timed(argv: list[str], cwd: Path = WORK) -> float:
    t0 = time.perf_counter()
    p = subprocess.run(argv, cwd=cwd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        raise SystemExit(f"{' '.join(argv)} failed:\n{p.stdout}{p.stderr}")
    return wall


def ninja(build: Path) -> list[str]:
    return ["ninja", "-C", str(build)]


def custom_command(build: Path) -> list[str]:
    """The always-run target's command as build.ninja holds it (CMake wraps it in a `cd`). Run it
    from ``build``, as ninja does: the shell's `cd` then leaves the environment (OLDPWD) as under
    ninja, and the tool's no-op record of that command line stays the one ninja's runs replay."""
    text = (build / "build.ninja").read_text()
    line = next(ln for ln in text.splitlines() if "himalaya-shaderc build" in ln and "COMMAND = " in ln)
    return ["/bin/sh", "-c", line.split("COMMAND = ", 1)[1]]


def main() -> None:
    # A private $TMPDIR keeps the no-op records (cli/noop.py keeps the newest 200 per user) of
    # this run from being pushed out by other work of the same user on the machine.
    os.environ["TMPDIR"] = str(WORK.parent / "buildsys-tmp")
    Path(os.environ["TMPDIR"]).mkdir(parents=True, exist_ok=True)
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=20)
    ap.add_argument("--old-rev", default="6cfafc1", help="a commit with the stamp-and-depfile module")
    a = ap.parse_args()
    shutil.rmtree(WORK, ignore_errors=True)
    old_module = WORK / "old-module"
    old_module.mkdir(parents=True)
    (old_module / "HimalayaShaderc.cmake").write_bytes(subprocess.run(
        ["git", "-C", str(REPO), "show", f"{a.old_rev}:cmake/HimalayaShaderc.cmake"],
        check=True, capture_output=True).stdout)
    always = cmake_project("always", REPO / "cmake")
    builds = {"CMake + Ninja, always-run target (this module)": always,
              f"CMake + Ninja, stamp + depfile (the module at {a.old_rev})": cmake_project("stamp", old_module),
              "ninja + glslc": glslc_project()}
    commands = {name: (ninja(build), WORK) for name, build in builds.items()}
    commands["the always-run target's command alone"] = (custom_command(always), always)
    commands["`python -I -c pass`"] = ([sys.executable, "-I", "-c", "pass"], WORK)
    for build in builds.values():
        timed(ninja(build))
    time.sleep(2.5)
    for argv, cwd in commands.values():
        timed(argv, cwd)
        timed(argv, cwd)
    before = {name: snapshot(build) for name, build in builds.items()}
    times: dict[str, list[float]] = {name: [] for name in commands}
    for _ in range(a.rounds):
        for name, (argv, cwd) in commands.items():
            times[name].append(timed(argv, cwd))
    for name, build in builds.items():
        if snapshot(build) != before[name]:
            raise SystemExit(f"{name}: a no-op changed an output")
    n = len([f for f in TREE.rglob("*") if f.is_file() and stage_of(f)])
    rows = ["| no-op | median s | min s | max s |", "|---|---|---|---|"]
    for name, ts in times.items():
        rows.append(f"| {name} | {statistics.median(ts):.3f} | {min(ts):.3f} | {max(ts):.3f} |")
    doc = ["## build systems: no-op of the integrations on the bundled tree", "",
           machine_line(),
           f"Tools: {version([str(BIN / 'cmake'), '--version'])}; ninja {version(['ninja', '--version'])}; "
           f"{version(['glslc', '--version'])}.", "",
           f"From `bench/buildsys.py --rounds {a.rounds} --old-rev {a.old_rev}`, "
           f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}: the bundled tree ({n} shader files, "
           "with its permutations), each contender built, left 2.5 s and run twice, then "
           f"{a.rounds} rounds of `ninja -C <build folder>` (and of the two commands below them), all "
           "interleaved in each round: the machine was shared with other work while it ran, so compare "
           "the rows with each other, not with other sections. No run changed an output. $TMPDIR "
           "is the run's own, so that no other work of the same user pushes the tool's no-op records "
           "out (it keeps the newest 200). The "
           "always-run target's cost is the tool's no-op (the row of its command alone), whose floor is "
           "the interpreter's start (the last row).",
           "", *rows, ""]
    write_section("buildsys", "\n".join(doc))


if __name__ == "__main__":
    main()
