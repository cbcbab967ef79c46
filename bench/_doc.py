"""Shared by the bench scripts: the machine description and the sections of
docs/benchmarks.md, each owned by one script and replaced in place."""
from __future__ import annotations

import os
import platform
import re
import subprocess
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
DOC = REPO / "docs" / "benchmarks.md"
HEAD = "# Benchmarks\n\nEach section below is written by one script in `bench/`, from one run of the command it names.\n"


def machine() -> dict[str, object]:
    cpu = next((line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                if line.startswith("model name")), platform.processor())
    return {"cores": os.cpu_count(), "cpu": cpu, "os": platform.freedesktop_os_release().get("PRETTY_NAME", ""),
            "python": platform.python_version()}


def machine_line() -> str:
    m = machine()
    return f"Machine: {m['cores']} cores, {m['cpu']}, {m['os']}, Python {m['python']}."


def version(cmd: list[str]) -> str:
    try:
        p = subprocess.run(cmd, capture_output=True, text=True)
        return (p.stdout or p.stderr).splitlines()[0].strip()
    except (OSError, IndexError):
        return "missing"


def write_section(name: str, markdown: str) -> None:
    """Replace (or append) the section ``name`` of docs/benchmarks.md."""
    DOC.parent.mkdir(parents=True, exist_ok=True)
    text = DOC.read_text() if DOC.exists() else HEAD
    if not text.startswith("# Benchmarks"):
        text = HEAD
    block = f"<!-- bench:{name} -->\n{markdown.rstrip()}\n<!-- /bench:{name} -->\n"
    pat = re.compile(rf"<!-- bench:{re.escape(name)} -->.*?<!-- /bench:{re.escape(name)} -->\n", re.S)
    text = pat.sub(lambda _: block, text) if pat.search(text) else text.rstrip() + "\n\n" + block
    DOC.write_text(text)
