"""What the tests share: the repository's folders, a file-tree writer, and
the one way to run the CLI.

``cli`` runs the command in this process through the console script's own
entry point (``himalaya_shaderc.cli.run``), so exit codes, ``--json`` usage
errors and stdout/stderr are the real ones without an interpreter start per
call. ``cli(..., real=True)`` runs it in a subprocess instead: each matrix
keeps one such end-to-end case, and anything that needs a process of its
own (a umask, a fault-injection hook read at import, signals) uses it.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
SHADERS = REPO / "shaders"
SHARED = REPO.parent / "shared"
CORPUS = SHARED / "corpus" / "saschawillems-vulkan-glsl"
DATA = Path(__file__).resolve().parent / "data"

# environment variables the library reads only at import, or that inject
# faults into this process: a command that sets one runs in a subprocess
SUBPROCESS_ONLY_ENV = "HIMALAYA_SHADERC_TEST_"
# commands that run until a signal stops them, and install handlers for it
SUBPROCESS_ONLY_COMMANDS = {"watch"}


def _count_shaders() -> int:
    from himalaya_shaderc.stages import stage_of

    return sum(1 for p in SHADERS.rglob("*") if p.is_file() and stage_of(p) is not None)


N_BUNDLED = _count_shaders()   # shaders in the bundled tree (no permutations outside the repo root)


def write(root: Path, files: dict[str, str | bytes]) -> Path:
    """Write ``files`` (path relative to ``root`` -> text or bytes) under ``root``; returns ``root``."""
    for rel, text in files.items():
        p = root / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(text, bytes):
            p.write_bytes(text)
        else:
            p.write_text(text)
    return root


def compute_shaders(n: int, folder: str = "s") -> dict[str, str]:
    """``n`` distinct small compute shaders under ``folder``, for ``write``:
    a tree large enough that a cold build forks its workers."""
    body = "#version 460\nlayout(local_size_x = 1) in;\nlayout(std430, binding = 0) buffer B { float v[]; };\n"
    return {f"{folder}/k{i}.comp": body + f"void main() {{ v[{i}] = sin(v[{i}]) * {i}.0; }}\n" for i in range(n)}


def wheel_glslang_validator() -> str | None:
    """The glslangValidator executable of the glslang wheel, if installed."""
    from himalaya_shaderc.compile.native_libs import cmeel_prefix

    prefix = cmeel_prefix()
    if prefix is None:
        return None
    b = prefix / "bin" / "glslangValidator"
    return str(b) if b.exists() else None


def _environment(env: dict[str, str] | None) -> dict[str, str]:
    e = dict(os.environ)
    e.pop("FORCE_COLOR", None)
    e["NO_COLOR"] = "1"
    e.update(env or {})
    return e


def run_subprocess(argv: list[str], *, cwd: Path, env: dict[str, str] | None = None,
                   timeout: float = 600, **kw: Any) -> subprocess.CompletedProcess[str]:
    """``argv`` in a subprocess with text output captured, colour off and
    ``env`` added to this environment. Extra keywords go to subprocess.run."""
    return subprocess.run(argv, cwd=cwd, capture_output=True, text=True, env=_environment(env),
                          timeout=timeout, **kw)


def _in_process(args: tuple[str, ...], cwd: Path, env: dict[str, str] | None) -> subprocess.CompletedProcess[str]:
    """The CLI's entry point run here, with this process's cwd, argv and
    environment set for the call and restored after it."""
    from click.testing import CliRunner

    from himalaya_shaderc.cli import run
    from himalaya_shaderc.paths import forget_paths

    environ: dict[str, str | None] = {"NO_COLOR": "1", "FORCE_COLOR": None, **(env or {})}
    old_cwd, old_argv = os.getcwd(), sys.argv
    handlers = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    code: Any = 0
    forget_paths()      # display() memoises real paths of folders; tmp folders come and go
    try:
        os.chdir(cwd)
        sys.argv = ["himalaya-shaderc", *args]
        with CliRunner().isolation(env=environ) as (out, err, _):
            try:
                run()
            except SystemExit as e:
                code = e.code
            finally:
                sys.stdout.flush()
                sys.stderr.flush()
            if isinstance(code, str):      # sys.exit("message"): printed, exit status 1
                sys.stderr.write(code + "\n")
                code = 1
            stdout, stderr = out.getvalue().decode(), err.getvalue().decode()
    finally:
        sys.argv = old_argv
        os.chdir(old_cwd)
        for sig, handler in handlers.items():
            signal.signal(sig, handler)
        forget_paths()
    return subprocess.CompletedProcess(["himalaya-shaderc", *args], int(code or 0), stdout, stderr)


def cli(*args: str, cwd: Path, env: dict[str, str] | None = None, check_rc: int | None = None,
        real: bool = False, umask: int | None = None) -> subprocess.CompletedProcess[str]:
    """Run ``himalaya-shaderc ARGS`` in ``cwd``: in this process, or in a
    subprocess when ``real`` (the end-to-end case), a ``umask`` is asked
    for, ``env`` sets a fault-injection hook, or the command is ``watch``.
    Asserts the exit status is ``check_rc`` when given, and that no
    traceback was printed."""
    if (real or umask is not None or args[:1] in [(c,) for c in SUBPROCESS_ONLY_COMMANDS]
            or any(k.startswith(SUBPROCESS_ONLY_ENV) for k in env or {})):
        extra = {} if umask is None else {"umask": umask}
        p = run_subprocess([sys.executable, "-m", "himalaya_shaderc", *args], cwd=cwd, env=env, **extra)
    else:
        p = _in_process(args, cwd, env)
    if check_rc is not None:
        assert p.returncode == check_rc, f"rc={p.returncode}\nstdout:\n{p.stdout}\nstderr:\n{p.stderr}"
    assert "Traceback" not in p.stderr, p.stderr
    return p


def cli_json(*args: str, cwd: Path, check_rc: int | None = None, real: bool = False) -> dict[str, Any]:
    """``himalaya-shaderc build --json ARGS``'s document."""
    p = cli("build", "--json", *args, cwd=cwd, check_rc=check_rc, real=real)
    doc: dict[str, Any] = json.loads(p.stdout)
    return doc


class WatchEvents:
    """A ``watch --json`` process in the background: ``events`` fills with
    its events as it prints them; ``stop`` is Ctrl-C, then (exit status,
    stderr)."""

    stop_timeout = 20.0

    def __init__(self, argv: list[str], cwd: Path, env: dict[str, str]) -> None:
        self.p = subprocess.Popen(argv, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        self.events: list[dict[str, Any]] = []
        self.t = threading.Thread(target=self._read, daemon=True)
        self.t.start()

    def _read(self) -> None:
        assert self.p.stdout is not None
        for line in self.p.stdout:
            self.events.append(json.loads(line))

    def stop(self) -> tuple[int, str]:
        if self.p.poll() is None:
            self.p.send_signal(signal.SIGINT)
        rc = self.p.wait(self.stop_timeout)
        return rc, self.p.stderr.read() if self.p.stderr else ""
