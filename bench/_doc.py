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


ORDER = ("build", "scale", "pipelines", "watch", "remote")
SECTION = re.compile(r"<!-- bench:([\w-]+) -->\n(.*?)<!-- /bench:\1 -->\n", re.S)


def write_section(name: str, markdown: str) -> None:
    """Replace (or add) the section ``name`` of docs/benchmarks.md; the file
    is the head plus every section, in ORDER, nothing else."""
    DOC.parent.mkdir(parents=True, exist_ok=True)
    text = DOC.read_text() if DOC.exists() else ""
    sections = {m.group(1): m.group(2) for m in SECTION.finditer(text)}
    sections[name] = markdown.rstrip() + "\n"
    names = [n for n in ORDER if n in sections] + sorted(n for n in sections if n not in ORDER)
    DOC.write_text(HEAD + "".join(f"\n<!-- bench:{n} -->\n{sections[n]}<!-- /bench:{n} -->\n" for n in names))
