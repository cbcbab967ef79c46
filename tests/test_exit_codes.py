"""One exit-code table: errors.EXIT_CODES is what --help prints and what the CLI exits with."""
from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

from click.testing import CliRunner

from himalaya_shaderc import errors
from himalaya_shaderc.builder.workers import FORK_AT
from himalaya_shaderc.cli import main


def test_help_prints_the_errors_exit_table() -> None:
    out = CliRunner().invoke(main, ["--help"]).output
    for code, text in errors.EXIT_CODES.items():
        assert f"  {code}  {text}" in out


def test_the_table_keeps_its_codes() -> None:
    assert list(errors.EXIT_CODES) == [0, 1, 2, 3, 129, 130, 143]
    assert errors.HimalayaError.exit_code == errors.EXIT_USAGE == 2
    assert errors.CompileError.exit_code == errors.SBTError.exit_code == errors.EXIT_FAILED == 1


def test_every_error_derives_from_the_root() -> None:
    from himalaya_shaderc.pipelines.sbt import SBTError

    assert SBTError is errors.SBTError
    assert issubclass(SBTError, errors.HimalayaError)


INTERRUPTED = re.compile(rf"interrupted after (\d+) of {4 * FORK_AT} shaders: outputs written so far are "
                         r"complete; the next build does the rest")      # interrupted()'s tree


def interrupted(tmp_path: Path, command: str, *args: str, after: int = 1) -> tuple[int, str, int]:
    """``himalaya-shaderc COMMAND s -o o -j 2 ARGS`` on 4 x FORK_AT shaders
    (forked workers, and enough left to do when the first outputs
    appear), sent SIGINT once ``after`` outputs are there: (exit status,
    stderr, shaders in the tree); stdout is kept in ``tmp_path/stdout``."""
    from support import _environment, compute_shaders, write

    n = 4 * FORK_AT
    write(tmp_path, compute_shaders(n))
    p = subprocess.Popen([sys.executable, "-m", "himalaya_shaderc", command, "s", "-o", "o", "-j", "2", *args],
                         cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         env=_environment(None))
    deadline = time.monotonic() + 60
    while len(list((tmp_path / "o").glob("*.spv"))) < after and time.monotonic() < deadline:
        time.sleep(0.01)
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=60)
    (tmp_path / "stdout").write_text(out)
    assert "Traceback" not in err and "Aborted!" not in err
    return p.returncode, err, n


def test_ctrl_c_mid_build_says_so_exits_130_and_leaves_nothing_half_written(tmp_path: Path) -> None:
    """SIGINT while shaders compile: exit 130 with a line that says what
    was kept; no temporary file stays, and the next build finishes the tree."""
    from support import cli_json

    # a worker's output is on disk before the parent has its report: with a few on disk, some are reported
    rc, err, n = interrupted(tmp_path, "build", after=FORK_AT // 2)
    assert rc == 130, err
    said = INTERRUPTED.fullmatch(err.removesuffix("\n"))    # no blank line first (a terminal gets one, past its "^C")
    assert said, err
    written = len(list((tmp_path / "o").glob("*.spv")))
    assert 0 < written < n
    assert [q.name for q in (tmp_path / "o").iterdir() if q.suffix == ".tmp" or q.name.endswith(".tmp")] == []
    # the manifest lists what the build finished, so a source deleted now has its output removed
    listed = json.loads((tmp_path / "o" / "manifest.json").read_text())["outputs"]
    assert listed and all((tmp_path / "o" / rel).is_file() for rel in listed)
    assert int(said.group(1)) == len(listed)           # the message counts what the manifest lists
    logged = json.loads((tmp_path / "cache" / "stats.log").read_text().splitlines()[-1])   # its cache counters
    # the counters are those of the reports that reached the build; the manifest also lists
    # the outputs a worker journaled but had not reported, so it may list more than were counted
    assert logged["interrupted"] is True and logged["stored"] <= len(listed)
    gone = sorted(listed)[0]
    (tmp_path / "s" / gone.removesuffix(".spv")).unlink()
    s = cli_json("s", "-o", "o", cwd=tmp_path, check_rc=0)["summary"]     # the next build, in this process
    assert s["compiled"] + s["cached"] == n - 1 and s["failed"] == 0
    assert not (tmp_path / "o" / gone).exists()


def test_ctrl_c_during_watchs_start_up_build_says_so_and_exits_130(tmp_path: Path) -> None:
    """watch stops quietly with 0 on Ctrl-C once it watches; stopped
    while its first build runs, it says what build says and exits 130."""
    rc, err, n = interrupted(tmp_path, "watch")
    assert rc == 130, err
    assert INTERRUPTED.fullmatch(err.splitlines()[-1]), err
    assert "watching" not in err
    assert 0 < len(list((tmp_path / "o").glob("*.spv"))) < n


def test_ctrl_c_while_workers_write_leaves_no_temp_file(tmp_path: Path) -> None:
    """The forked workers are each caught half-way through writing their
    first output when Ctrl-C comes: they are stopped so that their temp
    files go, not killed with the temp files left behind."""
    from faults import command
    from support import _environment, compute_shaders, write

    from himalaya_shaderc.faults import FaultPlan

    write(tmp_path, compute_shaders(4 * FORK_AT))
    plan = FaultPlan(stall_at_write=1, kill_under=tmp_path / "o")
    p = subprocess.Popen(command(plan, "himalaya_shaderc", "build", "s", "-o", "o", "-j", "2"), cwd=tmp_path,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_environment(None))
    deadline = time.monotonic() + 60
    while len(list((tmp_path / "o").glob(".*.tmp"))) < 2 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert len(list((tmp_path / "o").glob(".*.tmp"))) == 2, "both workers stall in their first output write"
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    assert list((tmp_path / "o").glob(".*.tmp")) == []


def test_an_interrupted_json_run_still_prints_its_json(tmp_path: Path) -> None:
    """build --json: one document, ``{"error": ...}``, as a usage error
    gives; watch --json: its stream ends with an error event."""
    rc, err, _ = interrupted(tmp_path / "b", "build", "--json")
    assert rc == 130, err
    doc = json.loads((tmp_path / "b" / "stdout").read_text())
    assert list(doc) == ["error"] and INTERRUPTED.fullmatch(doc["error"]), doc
    rc, err, _ = interrupted(tmp_path / "w", "watch", "--json")
    assert rc == 130, err
    last = json.loads((tmp_path / "w" / "stdout").read_text().splitlines()[-1])
    assert last["event"] == "error" and [d["severity"] for d in last["diagnostics"]] == ["error"]
    assert INTERRUPTED.fullmatch(last["diagnostics"][0]["message"]), last


def test_ctrl_c_while_the_cli_imports_exits_130_without_a_traceback(tmp_path) -> None:
    """An interrupt in the first milliseconds lands in an import."""
    from support import _environment

    code = ("import builtins, sys\n"
            "real = builtins.__import__\n"
            "def imp(name, *a, **k):\n"
            "    if name == 'click':\n"
            "        raise KeyboardInterrupt\n"
            "    return real(name, *a, **k)\n"
            "builtins.__import__ = imp\n"
            "sys.argv = ['himalaya-shaderc', 'build', 'nosuch']\n"
            "from himalaya_shaderc.cli import run\n"
            "run()\n")
    p = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True,
                       env=_environment(None), timeout=60)
    assert p.returncode == 130 and "Traceback" not in p.stderr, p.stderr
    assert p.stderr.splitlines()[-1].startswith("interrupted"), p.stderr
