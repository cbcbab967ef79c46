"""Fault plans for the writer (himalaya_shaderc.cache.files.FaultPlan), and a
driver that runs a himalaya-shaderc module under one:

    python tests/faults.py --kill-at-write N [--once FLAG] [--under DIR] -m MODULE ARGS...

runs ``python -m MODULE ARGS...`` in this process with every atomic write
going through KillMidWrite(N): the process SIGKILLs itself half-way through
its Nth write, after half the bytes reached the temp file. Forked children
(compile workers, the build server's builds) count their own writes from
where the fork found the count. With ``--once FLAG`` only the first process
to reach its Nth write dies (it removes the file FLAG); the others go on.
With ``--under DIR`` only writes into DIR count (a server's own writes at
start-up do not).
"""
from __future__ import annotations

import argparse
import os
import runpy
import signal
import sys
from pathlib import Path
from typing import BinaryIO

from himalaya_shaderc.cache import files

DRIVER = Path(__file__).resolve()


class KillMidWrite(files.FaultPlan):
    """SIGKILL this process half-way through its ``nth`` atomic write."""

    def __init__(self, nth: int, once: Path | None = None, under: Path | None = None) -> None:
        self.nth = nth
        self.once = once
        self.under = under
        self.writes = 0

    def write(self, f: BinaryIO, path: Path, data: bytes) -> None:
        if self.under is None or Path(path).resolve().is_relative_to(self.under.resolve()):
            self.writes += 1
        if self.writes == self.nth and self._armed():
            f.write(data[:len(data) // 2])
            f.flush()
            os.kill(os.getpid(), signal.SIGKILL)
        f.write(data)

    def _armed(self) -> bool:
        if self.once is None:
            return True
        try:
            os.unlink(self.once)        # one process wins the unlink
        except FileNotFoundError:
            return False
        return True


def killing_command(nth: int, *module_args: str, once: Path | None = None, under: Path | None = None) -> list[str]:
    """The command line of ``python -m MODULE ARGS...`` under KillMidWrite(nth)."""
    extra = (["--once", str(once)] if once is not None else []) + (["--under", str(under)] if under else [])
    return [sys.executable, str(DRIVER), "--kill-at-write", str(nth), *extra, "-m", *module_args]


def install(plan: files.FaultPlan) -> None:
    """Make every atomic write of this process go through ``plan``: the
    modules that import atomic_write after this call bind this one."""
    real = files.atomic_write

    def atomic_write(path: Path, data: bytes, faults: files.FaultPlan | None = None) -> None:
        real(path, data, faults or plan)

    files.atomic_write = atomic_write    # type: ignore[assignment]


def main() -> None:
    at = sys.argv.index("-m")         # what follows ``-m MODULE`` is the module's own
    parser = argparse.ArgumentParser()
    parser.add_argument("--kill-at-write", type=int, required=True)
    parser.add_argument("--once", type=Path)
    parser.add_argument("--under", type=Path)
    args = parser.parse_args(sys.argv[1:at])
    module, rest = sys.argv[at + 1], sys.argv[at + 2:]
    install(KillMidWrite(args.kill_at_write, args.once, args.under))
    sys.argv = [module, *rest]
    runpy.run_module(module, run_name="__main__", alter_sys=True)


if __name__ == "__main__":
    main()
