"""watch compiles in one crash-isolating pool kept for the whole session:
a compiler that aborts fails only its shader and watching goes on; the
workers read the files as they are at compile time; nothing forks while a
thread runs."""
from __future__ import annotations

import dataclasses
import os
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

import faults
from support import WatchEvents, write
from himalaya_shaderc.faults import FaultPlan

LEAF = "#version 450\nlayout(location = 0) out vec4 o;\nvoid main() {{ o = vec4({v}); }}\n"
USER = "#version 450\n#include \"lib.glsl\"\nlayout(location = 0) out vec4 o;\nvoid main() {{ o = vec4(f() + {i}.0); }}\n"
ABORT = b"// makes glslang abort"


def tree(root: Path) -> Path:
    return write(root, {"shaders/lib.glsl": "float f() { return 1.0; }\n",
                        **{f"shaders/s{i}.frag": USER.format(i=i) for i in range(3)},
                        **{f"shaders/leaf{i}.frag": LEAF.format(v=f"{i}.0") for i in range(3)}})


class Live(WatchEvents):
    """`himalaya-shaderc watch --json shaders` under a fault plan, reading its events."""

    def __init__(self, cwd: Path, plan: FaultPlan) -> None:
        env = {k: v for k, v in os.environ.items() if k != "FORCE_COLOR"} | {"NO_COLOR": "1"}
        super().__init__(faults.command(plan, "himalaya_shaderc", "watch", "--json", "-j2", "shaders"), cwd, env)

    def batch(self, after: int, timeout: float = 30.0) -> list[dict[str, Any]]:
        """The events of the first batch that ends after event ``after``."""
        deadline = time.time() + timeout
        while time.time() < deadline:
            evs = list(self.events)
            ends = [n for n, e in enumerate(evs) if e["event"] == "batch" and n >= after]
            if ends:
                return evs[after:ends[0] + 1]
            if self.p.poll() is not None:
                break
            time.sleep(0.02)
        err = self.p.stderr.read() if self.p.poll() is not None and self.p.stderr else ""
        raise AssertionError(f"no batch after event {after}; rc={self.p.poll()} events={self.events}\n{err}")


def test_a_compiler_abort_fails_only_its_shader_and_watch_goes_on(tmp_path: Path) -> None:
    tree(tmp_path)
    live = Live(tmp_path, FaultPlan(abort_on=ABORT))
    try:
        start = live.batch(0)
        assert sorted(e["source"] for e in start if e["event"] == "built") == sorted(
            [f"shaders/s{i}.frag" for i in range(3)] + [f"shaders/leaf{i}.frag" for i in range(3)])
        out = tmp_path / "build/shaders/leaf1.frag.spv"
        good = out.read_bytes()
        time.sleep(0.3)
        # an edit glslang aborts on: that shader fails, its last good output stays, watch lives
        leaf = tmp_path / "shaders/leaf1.frag"
        n = len(live.events)
        leaf.write_bytes(LEAF.format(v="0.5").encode() + ABORT + b"\n")
        ev = live.batch(n)
        failed = [e for e in ev if e["event"] == "failed"]
        assert [e["source"] for e in failed] == ["shaders/leaf1.frag"], ev
        message = failed[0]["diagnostics"][0]["message"]
        assert "compiler crashed" in message and "SIGABRT" in message, message
        assert failed[0]["diagnostics"][0]["file"] == "shaders/leaf1.frag"
        assert failed[0]["kept_last_good"] is True and out.read_bytes() == good
        assert live.p.poll() is None
        # another shader's edit builds on the workers left and the replacement
        n = len(live.events)
        (tmp_path / "shaders/leaf0.frag").write_text(LEAF.format(v="0.25"))
        ev = live.batch(n)
        assert [e["source"] for e in ev if e["event"] == "built"] == ["shaders/leaf0.frag"], ev
        # the fix rebuilds the shader that crashed
        n = len(live.events)
        leaf.write_text(LEAF.format(v="0.5"))
        ev = live.batch(n)
        assert [e["source"] for e in ev if e["event"] == "built"] == ["shaders/leaf1.frag"], ev
        assert out.read_bytes() != good
    finally:
        rc, err = live.stop()
    assert rc == 0, err
    assert "Traceback" not in err


def test_a_header_edited_after_start_up_is_compiled_as_it_is_now(tmp_path: Path) -> None:
    """The workers are forked at start-up; they read each file when they
    compile, so the batch of a header edit builds with the new header: the
    outputs equal a fresh build's of the edited tree."""
    from himalaya_shaderc.builder.runner import run_build
    from himalaya_shaderc.watch import Watcher

    from test_watch import settings_for

    write(tmp_path, {"src/lib.glsl": "float f() { return 1.0; }\n",
                     **{f"src/s{i}.frag": USER.format(i=i) for i in range(4)}})
    w = Watcher(settings_for(tmp_path))
    try:
        before = {e.output: e for e in w.start() if e.event == "built"}
        assert len(before) == 4
        (tmp_path / "src/lib.glsl").write_text("float f() { return 7.0; }\n")
        ev = w.apply({tmp_path / "src/lib.glsl"})
        assert sorted(Path(e.source or "").name for e in ev if e.event == "built" and e.changed) == \
            [f"s{i}.frag" for i in range(4)]
    finally:
        w.close()
    ref = run_build(dataclasses.replace(settings_for(tmp_path), out_dir=tmp_path / "ref",
                                        cache_dir=tmp_path / "ref-cache"))
    assert not [r for r in ref.shaders if r.status == "failed"]
    for i in range(4):
        assert (tmp_path / f"out/s{i}.frag.spv").read_bytes() == (tmp_path / f"ref/s{i}.frag.spv").read_bytes()


def test_watch_forks_only_while_no_thread_runs(tmp_path: Path, monkeypatch: Any) -> None:
    """Every fork of a watch session (its workers, and the replacement of
    one that died while watchfiles' thread runs) goes through forking.py's
    one fork function; each logs how many threads ran in the process that
    forked: always one."""
    from himalaya_shaderc import forking
    from himalaya_shaderc.watch import Watcher, batches

    from test_watch import settings_for

    write(tmp_path, {"src/lib.glsl": "float f() { return 1.0; }\n",
                     **{f"src/s{i}.frag": USER.format(i=i) for i in range(3)}})
    log = tmp_path / "forks.log"
    real = forking.fork

    def fork() -> int:
        threads = threading.active_count()
        pid = real()
        if pid:
            with log.open("a") as f:
                f.write(f"{os.getpid()} {threads} {pid}\n")
        return pid

    monkeypatch.setattr(forking, "fork", fork)
    w = Watcher(settings_for(tmp_path))
    stop = threading.Event()
    try:
        session = w.run(batches(w.watched_paths(), stop))
        next(session)
        first = log.read_text().splitlines()
        assert first, "the start-up build forked nothing"
        # a worker dies between batches: the next batch has it replaced, with watchfiles' thread running
        assert w.workers is not None
        os.kill(w.workers.pool.worker_pids()[0], signal.SIGKILL)
        # the edit comes once watchfiles' thread runs (next() starts it); whatever threads run
        # here, only the process that forks counts, and the fork server runs none
        edit = threading.Timer(0.5, lambda: (tmp_path / "src/s1.frag").write_text(USER.format(i=11)))
        edit.start()
        ev = next(session)
        edit.join()
        assert [Path(e.source or "").name for e in ev if e.event == "built"] == ["s1.frag"], ev
        assert any(t.name == "watchfiles" for t in threading.enumerate())
    finally:
        stop.set()
        w.close()
    lines = [line.split() for line in log.read_text().splitlines()]
    assert len(lines) > len(first), "the dead worker was not replaced"
    assert all(threads == "1" for _, threads, _ in lines), lines
