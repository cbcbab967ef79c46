"""SIGTERM and SIGHUP stop a build as Ctrl-C does: a line that says what
was kept, the manifest of what was finished, and exit 128 + the signal
(143, 129). watch's start-up build stops the same way."""
from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from support import _environment, compute_shaders, write

from himalaya_shaderc.builder.workers import FORK_AT

N = 4 * FORK_AT


def stopped(tmp_path: Path, command: str, sig: signal.Signals) -> tuple[int, str]:
    """``himalaya-shaderc COMMAND s -o o -j 2`` on N shaders, sent ``sig``
    once a few outputs are there: (exit status, stderr)."""
    write(tmp_path, compute_shaders(N))
    p = subprocess.Popen([sys.executable, "-m", "himalaya_shaderc", command, "s", "-o", "o", "-j", "2"],
                         cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         env=_environment(None))
    deadline = time.monotonic() + 60
    while len(list((tmp_path / "o").glob("*.spv"))) < FORK_AT // 2 and time.monotonic() < deadline:
        time.sleep(0.01)
    p.send_signal(sig)
    _, err = p.communicate(timeout=60)
    assert "Traceback" not in err
    return p.returncode, err


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP])
def test_sigterm_and_sighup_stop_a_build_as_ctrl_c_does(tmp_path: Path, sig: signal.Signals) -> None:
    rc, err = stopped(tmp_path, "build", sig)
    assert rc == 128 + sig, err
    said = re.fullmatch(rf"interrupted by {sig.name} after (\d+) of {N} shaders: outputs written so far are "
                        r"complete; the next build does the rest", err.removesuffix("\n"))
    assert said, err
    listed = json.loads((tmp_path / "o" / "manifest.json").read_text())["outputs"]
    assert 0 < len(listed) < N and all((tmp_path / "o" / rel).is_file() for rel in listed)
    assert [q.name for q in (tmp_path / "o").iterdir() if q.name.endswith(".tmp")] == []


def test_sigterm_stops_watchs_start_up_build(tmp_path: Path) -> None:
    rc, err = stopped(tmp_path, "watch", signal.SIGTERM)
    assert rc == 143, err
    assert err.splitlines()[-1].startswith("interrupted by SIGTERM after "), err
    assert "watching" not in err
    assert 0 < len(list((tmp_path / "o").glob("*.spv"))) < N


# A worker compiling: glslang calls back into Python for each include (and to
# free it), and the stop signal's handler runs in whichever Python code runs
# first, here one of those callbacks.
IN_CALLBACK = r"""
import os, signal, sys
from pathlib import Path
from himalaya_shaderc.compile import glslang_include
from himalaya_shaderc.compile.glslang_lib import GlslangLibEngine
from himalaya_shaderc.compile.includer import FileIncluder
from himalaya_shaderc.compile.types import CompileOptions
from himalaya_shaderc.procworker import unwind
from himalaya_shaderc.stages import ShaderStage

where, sig = sys.argv[1], signal.Signals[sys.argv[2]]
calls = []

def stop_here(*args):
    calls.append(where)
    if len(calls) == 1:
        os.kill(os.getpid(), sig)

if where == "include":
    real = FileIncluder.resolve
    FileIncluder.resolve = lambda self, *a: (stop_here(), real(self, *a))[1]
else:
    real_release = glslang_include.IncludeContext.release
    glslang_include.IncludeContext.release = lambda self, *a: (stop_here(), real_release(self, *a))[1]
signal.signal(signal.SIGTERM, unwind)
src = Path("s/a.comp")
engine = GlslangLibEngine()
try:
    engine.compile(src.resolve(), src.read_bytes(), ShaderStage.COMPUTE, CompileOptions(),
                   FileIncluder([Path("s").resolve()]))
except BaseException as e:
    print("unwound by", type(e).__name__, "after", len(calls), "callbacks")
else:
    print("compiled on after", len(calls), "callbacks")
"""


@pytest.mark.parametrize("where", ["include", "free_result"])
@pytest.mark.parametrize("sig", ["SIGTERM", "SIGINT"])
def test_a_stop_inside_an_include_callback_unwinds_when_glslang_returns(tmp_path: Path, where: str,
                                                                        sig: str) -> None:
    """SIGTERM (a worker's stop) or SIGINT (Ctrl-C in a build compiling in
    its own process) landing in a cffi callback: cffi would print
    "Exception ignored" and drop the exception, and the compile would go on;
    it must end the compile as soon as glslang returns, with nothing on
    stderr."""
    headers = {f"s/h{i}.glsl": f"#define H{i} {i}\n" for i in range(8)}
    includes = "".join(f'#include "h{i}.glsl"\n' for i in range(8))
    write(tmp_path, {**headers, "s/a.comp": "#version 450\n#extension GL_GOOGLE_include_directive : require\n"
                     + includes + "layout(local_size_x = 1) in;\nvoid main() {}\n"})
    p = subprocess.run([sys.executable, "-c", IN_CALLBACK, where, sig], cwd=tmp_path, capture_output=True,
                       text=True, timeout=60, env=_environment(None))
    if sig == "SIGTERM":        # a worker's stop: its temp files removed, it exits there and then
        assert (p.returncode, p.stdout, p.stderr) == (1, "", ""), p
    else:
        assert (p.returncode, p.stderr) == (0, ""), p.stderr
        assert p.stdout.startswith("unwound by KeyboardInterrupt after "), p.stdout


IN_FINALIZER = r"""
import gc, os, signal, weakref
from himalaya_shaderc.procworker import unwind

class Thing:
    pass

signal.signal(signal.SIGTERM, unwind)
t = Thing()
weakref.finalize(t, os.kill, os.getpid(), signal.SIGTERM)
del t
gc.collect()
print("went on")
"""


def test_a_workers_stop_inside_a_finalizer_ends_it_at_once(tmp_path: Path) -> None:
    """A stop landing where Python swallows exceptions (a weakref finalizer,
    as a garbage collection runs them anywhere): no "Exception ignored", and
    the worker does not go on."""
    p = subprocess.run([sys.executable, "-c", IN_FINALIZER], cwd=tmp_path, capture_output=True, text=True,
                       timeout=60, env=_environment(None))
    assert (p.returncode, p.stdout, p.stderr) == (1, "", ""), p
