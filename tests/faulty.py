"""A test-only entry point: the real CLI with a fault plan given to every
worker pool (the compile workers of a build, the Vulkan workers of
``pipelines``), so that tests crash, hang or refuse workers without any
hook in the package.

``python tests/faulty.py PLAN ARGS...`` runs ``himalaya-shaderc ARGS``;
PLAN is JSON: {"crash_at": [...], "hang_at": [...], "refuse_start": bool}.
Tests call ``run(plan, ARGS..., cwd=...)``.
"""
from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

from himalaya_shaderc.faults import FaultPlan


def run(plan: FaultPlan, *args: str, cwd: Path, check_rc: int | None = None,
        env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    """``himalaya-shaderc ARGS`` in a subprocess, its pools given ``plan``."""
    doc = {k: sorted(v) if isinstance(v, frozenset) else v for k, v in dataclasses.asdict(plan).items()}
    e = {k: v for k, v in os.environ.items() if k != "FORCE_COLOR"} | {"NO_COLOR": "1"} | (env or {})
    p = subprocess.run([sys.executable, __file__, json.dumps(doc), *args], cwd=cwd, capture_output=True,
                       text=True, env=e, timeout=600)
    if check_rc is not None:
        assert p.returncode == check_rc, f"rc={p.returncode}\nstdout:\n{p.stdout}\nstderr:\n{p.stderr}"
    assert "Traceback" not in p.stderr, p.stderr
    return p


def main() -> None:
    doc = json.loads(sys.argv[1])
    plan = FaultPlan(frozenset(doc.get("crash_at", ())), frozenset(doc.get("hang_at", ())),
                     bool(doc.get("refuse_start")))
    # the pools' default plan, for every pool this process makes
    from himalaya_shaderc.builder.workers import MissCompiler
    from himalaya_shaderc.pipelines.vulkan.pool import WorkerPool

    MissCompiler.faults = plan
    WorkerPool.faults = plan
    sys.argv = ["himalaya-shaderc", *sys.argv[2:]]
    from himalaya_shaderc.cli import run as cli

    cli()


if __name__ == "__main__":
    main()
