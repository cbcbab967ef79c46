"""The one test driver for fault plans: a himalaya-shaderc module run under
a ``himalaya_shaderc.faults.FaultPlan``, so that tests crash, hang or
refuse workers and SIGKILL writers half-way without any hook in the package.

    python tests/faults.py PLAN -m MODULE ARGS...

runs ``python -m MODULE ARGS...`` in this process; PLAN is the plan as JSON
(``plan_json``): {"crash_at": [...], "hang_at": [...], "abort_on": TEXT, "refuse_start": bool,
"kill_at_write": N, "kill_once": FLAG, "kill_under": DIR, "stall_at_write": N}. The plan becomes
the default plan of every worker pool the process makes (compile workers,
Vulkan workers), of every compile of a miss (the seam just before the engine) and of every atomic write: the output writers (builder/,
pipelines/, the build index) take no plan, so ``atomic_write`` is swapped
for one that passes this plan, before the module imports it.

Tests call ``command(plan, MODULE, ARGS...)`` for a command line, or
``run(plan, ARGS..., cwd=...)`` to run ``himalaya-shaderc ARGS``.
"""
from __future__ import annotations

import json
import os
import runpy
import subprocess
import sys
from pathlib import Path
from typing import Any

from himalaya_shaderc.cache import files
from himalaya_shaderc.faults import FaultPlan

DRIVER = Path(__file__).resolve()


def plan_json(plan: FaultPlan) -> str:
    doc: dict[str, Any] = {"crash_at": sorted(plan.crash_at), "hang_at": sorted(plan.hang_at),
                           "abort_on": plan.abort_on.decode(),
                           "refuse_start": plan.refuse_start, "kill_at_write": plan.kill_at_write,
                           "kill_once": plan.kill_once and str(plan.kill_once),
                           "kill_under": plan.kill_under and str(plan.kill_under),
                           "stall_at_write": plan.stall_at_write}
    return json.dumps(doc)


def plan_of(text: str) -> FaultPlan:
    doc = json.loads(text)
    return FaultPlan(crash_at=frozenset(doc.get("crash_at", ())), hang_at=frozenset(doc.get("hang_at", ())),
                     abort_on=doc.get("abort_on", "").encode(),
                     refuse_start=bool(doc.get("refuse_start")), kill_at_write=int(doc.get("kill_at_write", 0)),
                     kill_once=Path(doc["kill_once"]) if doc.get("kill_once") else None,
                     kill_under=Path(doc["kill_under"]) if doc.get("kill_under") else None,
                     stall_at_write=int(doc.get("stall_at_write", 0)))


def command(plan: FaultPlan, *module_args: str) -> list[str]:
    """The command line of ``python -m MODULE ARGS...`` under ``plan``."""
    return [sys.executable, str(DRIVER), plan_json(plan), "-m", *module_args]


def run(plan: FaultPlan, *args: str, cwd: Path, check_rc: int | None = None,
        env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    """``himalaya-shaderc ARGS`` in a subprocess under ``plan``; no traceback
    on stderr, and with ``check_rc`` that exit status."""
    e = {k: v for k, v in os.environ.items() if k != "FORCE_COLOR"} | {"NO_COLOR": "1"} | (env or {})
    p = subprocess.run(command(plan, "himalaya_shaderc", *args), cwd=cwd, capture_output=True,
                       text=True, env=e, timeout=600)
    if check_rc is not None:
        assert p.returncode == check_rc, f"rc={p.returncode}\nstdout:\n{p.stdout}\nstderr:\n{p.stderr}"
    assert "Traceback" not in p.stderr, p.stderr
    return p


def install(plan: FaultPlan) -> None:
    """Make ``plan`` this process's default: of the pools, and of every
    atomic write (the modules that import atomic_write after this call
    bind the swapped one)."""
    real = files.atomic_write

    def atomic_write(path: Path, data: bytes, faults: FaultPlan | None = None, inside: Path | None = None) -> None:
        real(path, data, faults or plan, inside)

    files.atomic_write = atomic_write    # type: ignore[assignment]
    # imported after the swap: they import the writers
    from himalaya_shaderc.builder.workers import MissCompiler
    from himalaya_shaderc.cache.compiler import CachedShaderCompiler
    from himalaya_shaderc.pipelines.vulkan.pool import WorkerPool

    MissCompiler.faults = plan
    CachedShaderCompiler.compiles = plan
    WorkerPool.faults = plan


def main() -> None:
    if len(sys.argv) < 4 or sys.argv[2] != "-m":
        sys.exit(f"usage: {sys.argv[0]} PLAN -m MODULE ARGS...")
    plan, module, rest = plan_of(sys.argv[1]), sys.argv[3], sys.argv[4:]
    install(plan)
    sys.argv = [module, *rest]
    runpy.run_module(module, run_name="__main__", alter_sys=True)


if __name__ == "__main__":
    main()
