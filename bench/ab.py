#!/usr/bin/env python3
"""Interleaved A/B timing of whole commands: each round runs every command
once, in an order that alternates between rounds, so that all of them see
the same drift of a shared machine; medians over the rounds.

usage: .venv/bin/python bench/ab.py [--runs 21] [--cwd DIR] [--before CMD] NAME=CMD [NAME=CMD ...]
CMD is a shell command; --before runs (untimed) before every timed one, e.g.
an edit. Prints one line per command: median, min, max, and the ratio to the
first command.
"""
from __future__ import annotations

import argparse
import statistics
import subprocess
import time


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=21)
    ap.add_argument("--cwd", default=".")
    ap.add_argument("--before", help="shell command run, untimed, before each timed one")
    ap.add_argument("commands", nargs="+", metavar="NAME=CMD")
    a = ap.parse_args()
    cmds = dict(c.split("=", 1) for c in a.commands)
    walls: dict[str, list[float]] = {n: [] for n in cmds}
    for r in range(a.runs):
        for name in (list(cmds) if r % 2 == 0 else list(cmds)[::-1]):
            if a.before:
                subprocess.run(a.before, shell=True, cwd=a.cwd, check=True)
            t0 = time.perf_counter()
            p = subprocess.run(cmds[name], shell=True, cwd=a.cwd, stdout=subprocess.DEVNULL,
                               stderr=subprocess.PIPE, text=True)
            walls[name].append(time.perf_counter() - t0)
            if p.returncode not in (0, 1):
                raise SystemExit(f"{name}: exit {p.returncode}\n{p.stderr}")
    first = statistics.median(walls[next(iter(cmds))])
    for name, w in walls.items():
        m = statistics.median(w)
        print(f"{name}: median {m * 1000:.1f} ms, min {min(w) * 1000:.1f}, max {max(w) * 1000:.1f} "
              f"(x{m / first:.2f} of the first; {a.runs} interleaved rounds)")


if __name__ == "__main__":
    main()
