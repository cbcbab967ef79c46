"""Every command compiles in the crash-isolating pool, as ``build`` does: a
glslang that aborts on one shader fails only that shader (or the pipelines
using it), with a message naming it, and the command ends with its normal
failure code instead of dying by SIGABRT (rc 134)."""
from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any

import faults
from pipelines_support import project  # noqa: F401  (fixture: the bundled shaders, compiled in cache/)
from support import WatchEvents, write
from himalaya_shaderc.faults import FaultPlan

ABORT = b"// makes glslang abort"
PLAN = FaultPlan(abort_on=ABORT)
CRASHED = "the compiler crashed on this shader (its worker process died: signal SIGABRT)"


def poison(project: Path, rel: str = "shaders/gtao.comp") -> None:
    """A source glslang aborts on (a new comment: a cache miss)."""
    f = project / rel
    f.write_bytes(f.read_bytes() + b"\n" + ABORT + b"\n")


def test_pipelines_fails_only_the_pipeline_whose_shader_crashes_the_compiler(project: Path) -> None:
    poison(project)
    p = faults.run(PLAN, "pipelines", "shaders/pipelines.toml", "--json", "--only", "gtao", "--only", "forward",
                   cwd=project, check_rc=1)
    res = {r["name"]: r for r in json.loads(p.stdout)["pipelines"]}
    assert res["forward"]["status"] == "ok", res
    assert res["gtao"]["status"] == "failed", res
    [m] = res["gtao"]["messages"]
    assert m["message"].startswith(f"shaders/gtao.comp: error: {CRASHED}"), m
    assert m["pipeline"] == "gtao" and m["key"] == "shader", m


def test_reflect_puts_the_shader_that_crashes_the_compiler_in_errors(project: Path) -> None:
    poison(project)
    p = faults.run(PLAN, "reflect", "shaders", "--cache-dir", "cache", "--json", cwd=project, check_rc=1)
    doc = json.loads(p.stdout)
    assert [e["source"] for e in doc["errors"]] == ["shaders/gtao.comp"], doc["errors"]
    assert CRASHED in doc["errors"][0]["diagnostics"][0]["message"]
    reflected = {s["source"] for s in doc["shaders"]}
    assert "shaders/forward.frag" in reflected and "shaders/gtao.comp" not in reflected


def test_pipelines_init_names_the_shader_that_crashes_the_compiler(project: Path) -> None:
    poison(project)
    p = faults.run(PLAN, "pipelines", "init", "--compute", "g", "--shader", "shaders/gtao.comp", "--cache-dir",
                   "cache", cwd=project, check_rc=1)
    assert "shaders/gtao.comp does not compile" in p.stderr and CRASHED in p.stderr, p.stderr
    assert p.stdout == ""


def test_build_report_size_fails_only_the_shader_whose_baseline_crashes(tmp_path: Path) -> None:
    """The outputs are compiled (the cache holds them); the profile's own
    flags, --report-size's baseline, are a miss that glslang aborts on."""
    leaf = "#version 450\nlayout(location = 0) out vec4 o;\nvoid main() {{ o = vec4({v}); }}\n"
    write(tmp_path, {f"src/s{i}.frag": leaf.format(v=f"{i}.0") for i in range(3)})
    (tmp_path / "src/s1.frag").write_bytes(leaf.format(v="1.0").encode() + ABORT + b"\n")
    faults.run(FaultPlan(), "build", "src", "--optimize", "size", cwd=tmp_path, check_rc=0)
    p = faults.run(PLAN, "build", "src", "--optimize", "size", "--report-size", "--json", cwd=tmp_path, check_rc=1)
    shaders = {s["source"]: s for s in json.loads(p.stdout)["shaders"]}
    assert {k: s["status"] for k, s in shaders.items()} == {
        "src/s0.frag": "cached", "src/s1.frag": "failed", "src/s2.frag": "cached"}, shaders
    message = shaders["src/s1.frag"]["diagnostics"][0]["message"]     # build's workers have a memory limit
    assert message.startswith("the compiler crashed on this shader (signal SIGABRT)"), message
    assert "bytes_saved" in shaders["src/s0.frag"]


class Watch(WatchEvents):
    """`watch --json -j2 shaders --pipelines shaders/pipelines.toml` under PLAN."""

    stop_timeout = 30.0

    def __init__(self, cwd: Path) -> None:
        env = {k: v for k, v in os.environ.items() if k != "FORCE_COLOR"} | {"NO_COLOR": "1"}
        super().__init__(faults.command(PLAN, "himalaya_shaderc", "watch", "--json", "-j2", "shaders", "--pipelines",
                                        "shaders/pipelines.toml"), cwd, env)

    def pipeline(self, name: str, timeout: float = 90.0) -> dict[str, Any]:
        deadline = time.time() + timeout
        while time.time() < deadline and self.p.poll() is None:
            hits = [e for e in list(self.events) if e["event"] == "pipeline" and e["source"] == name]
            if hits:
                return hits[0]
            time.sleep(0.05)
        err = self.p.stderr.read() if self.p.poll() is not None and self.p.stderr else ""
        raise AssertionError(f"no pipeline event for {name}; rc={self.p.poll()} events={self.events}\n{err}")


def test_watch_pipelines_fails_only_the_pipeline_whose_shader_crashes_the_compiler(project: Path) -> None:
    poison(project)
    w = Watch(project)
    try:
        gtao = w.pipeline("gtao")
        assert gtao["status"] == "failed", gtao
        assert CRASHED in gtao["diagnostics"][0]["message"], gtao
        assert w.pipeline("forward")["status"] in ("ok", "cached")
        assert w.p.poll() is None
    finally:
        rc, err = w.stop()
    assert rc == 0, err
    assert "Traceback" not in err
