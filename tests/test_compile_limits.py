"""Compiles have a time and a memory limit (compile_timeout,
compile_memory): a shader that runs past either fails alone, with a
message that names the limit, and the rest of the build goes on.

The build runs in a subprocess under a small address-space limit and a
timeout, so that a shader the limits miss cannot eat the machine."""
from __future__ import annotations

import json
import resource
import subprocess
import sys
from pathlib import Path

from support import _environment, compute_shaders, write

from himalaya_shaderc.builder.workers import FORK_AT

MEMORY = 2_000_000_000
NESTED = "#version 450\n#define F(x) x\nlayout(local_size_x = 1) in;\nvoid main() { int a = " + \
    "F(" * 100_000 + "1" + ")" * 100_000 + "; }\n"
# 2^40 empty expansions: no memory, and hours of the preprocessor's time
BOMB = "#version 450\n#define A0\n" + "".join(f"#define A{i + 1} A{i} A{i}\n" for i in range(40)) + \
    "layout(local_size_x = 1) in;\nvoid main() { A40 }\n"


def test_a_shader_past_its_time_or_memory_limit_fails_alone(tmp_path: Path) -> None:
    write(tmp_path, {**compute_shaders(FORK_AT), "s/nested.comp": NESTED, "s/bomb.comp": BOMB,
                     "himalaya-shaderc.toml": 'compile_timeout = 4\ncompile_memory = "256M"\n'})

    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (MEMORY, MEMORY))

    p = subprocess.run([sys.executable, "-m", "himalaya_shaderc", "build", "s", "-o", "o", "-j", "2", "--json"],
                       cwd=tmp_path, capture_output=True, text=True, env=_environment(None), timeout=120,
                       preexec_fn=limit)
    assert p.returncode == 1, p.stderr
    doc = json.loads(p.stdout)
    assert (doc["summary"]["compiled"], doc["summary"]["failed"]) == (FORK_AT, 2), doc["summary"]
    said = {Path(s["source"]).name: " ".join(d["message"] for d in s["diagnostics"])
            for s in doc["shaders"] if s["status"] == "failed"}
    assert "ran past its time limit of 4 s" in said["bomb.comp"] and "compile_timeout" in said["bomb.comp"], said
    assert "memory limit (256 MiB" in said["nested.comp"] and "compile_memory" in said["nested.comp"], said
