"""Worker processes for pipeline creation, as Fossilize does: a driver
crash or hang takes down one worker and fails one pipeline by name; the
pool starts a replacement and the run goes on.

concurrent.futures.ProcessPoolExecutor is not used on purpose: one dead
worker breaks that whole pool (BrokenProcessPool). Workers are forked (no
re-import, which would cost more than most pipelines take to create); the
parent must have no running threads when the pool starts.

Test hooks (environment): HIMALAYA_SHADERC_TEST_CRASH=<pipeline> kills the
worker with SIGSEGV when it reaches that pipeline; HIMALAYA_SHADERC_TEST_HANG
=<pipeline> makes it hang; HIMALAYA_SHADERC_TEST_NO_DEVICE=1 makes every
worker refuse to start (a run that must not touch the driver fails).
"""
from __future__ import annotations

import dataclasses
import multiprocessing
import multiprocessing.connection
import os
import signal
import time
from typing import Any, Iterator

from ..features import Needs

CRASH_HOOK = "HIMALAYA_SHADERC_TEST_CRASH"
HANG_HOOK = "HIMALAYA_SHADERC_TEST_HANG"
NO_DEVICE_HOOK = "HIMALAYA_SHADERC_TEST_NO_DEVICE"


@dataclasses.dataclass
class Task:
    id: int
    name: str
    payload: tuple[Any, ...]   # (desc, spirv by variant, spec types)


def _worker_main(conn: Any, device: str, needs: Needs | None, validation: bool) -> None:
    """Instance and device pick first (reported), then the device once the
    needs arrive (they may come with the start), then one job at a time."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)   # the parent handles Ctrl-C and stops us
    if os.environ.get(NO_DEVICE_HOOK):
        conn.send({"ok": False, "error": "test hook: the device was opened"})
        return
    try:
        from .driver import Driver

        drv = Driver(device, validation)
    except Exception as e:  # reported to the parent as an environment error
        conn.send({"ok": False, "error": str(e)})
        return
    try:
        if needs is None:
            needs = conn.recv()
            if needs is None:
                drv.close()
                return
        drv.open(needs)
    except EOFError:
        return
    except Exception as e:
        conn.send({"ok": False, "error": str(e)})
        return
    conn.send({"ok": True, "info": drv.info, "unsupported": sorted(drv.unsupported), "enabled": drv.enabled,
               "messages": drv.device_messages})
    while True:
        try:
            msg = conn.recv()
        except EOFError:
            break
        if msg is None:
            break
        tid, desc, spirv, spec_types = msg
        if os.environ.get(CRASH_HOOK) == desc.name:
            os.kill(os.getpid(), signal.SIGSEGV)
        if os.environ.get(HANG_HOOK) == desc.name:
            time.sleep(3600)
        t = time.perf_counter()
        try:
            res = drv.create(desc, spirv, spec_types)
            res["ok"] = True
        except Exception as e:
            res = {"ok": False, "error": str(e), "messages": drv.messages.take()}
        res["wall"] = time.perf_counter() - t
        conn.send((tid, res))
    drv.close()


class _Worker:
    def __init__(self, ctx: Any, device: str, needs: Needs | None, validation: bool) -> None:
        parent, child = ctx.Pipe()
        self.conn = parent
        self.proc = ctx.Process(target=_worker_main, args=(child, device, needs, validation), daemon=True)
        self.proc.start()
        child.close()
        self.task: Task | None = None
        self.deadline = 0.0
        self.ready: dict[str, Any] | None = None

    def kill(self) -> None:
        if self.proc.is_alive():
            self.proc.kill()
        self.proc.join(5)
        self.conn.close()


def _death(proc: Any) -> str:
    proc.join(1)
    code = proc.exitcode
    if code is not None and code < 0:
        try:
            return f"signal {signal.Signals(-code).name}"
        except ValueError:
            return f"signal {-code}"
    return f"exit code {code}"


class WorkerPool:
    """Up to ``jobs`` worker processes on one device. ``prestart`` forks
    them before the needs are known (instance creation overlaps the
    parent's compile step); ``start`` hands them the needs and returns the
    first ready report."""

    def __init__(self, device: str, jobs: int, timeout: float, validation: bool = True) -> None:
        self.device = device
        self.needs: Needs | None = None
        self.jobs = max(1, jobs)
        self.timeout = timeout
        self.validation = validation
        self.ctx = multiprocessing.get_context("fork")
        self.workers: list[_Worker] = []
        self.restarts = 0

    def _spawn(self) -> _Worker:
        w = _Worker(self.ctx, self.device, self.needs, self.validation)
        self.workers.append(w)
        return w

    def prestart(self, count: int) -> None:
        while len(self.workers) < min(self.jobs, max(1, count)):
            self._spawn()

    def _await_ready(self, w: _Worker) -> dict[str, Any]:
        if not w.conn.poll(60):
            w.kill()
            return {"ok": False, "error": "the Vulkan driver did not start within 60 s"}
        try:
            msg = w.conn.recv()
        except EOFError:
            return {"ok": False, "error": f"the Vulkan driver crashed while starting ({_death(w.proc)})"}
        w.ready = msg
        return msg  # type: ignore[no-any-return]

    def start(self, needs: Needs, count: int) -> dict[str, Any]:
        """Give every worker ``needs`` (starting up to min(jobs, count)
        in all); returns the first ready report."""
        early = list(self.workers)
        self.needs = needs
        for w in early:
            try:
                w.conn.send(needs)
            except (OSError, BrokenPipeError):
                pass
        while len(self.workers) < min(self.jobs, max(1, count)):
            self._spawn()
        for w in self.workers[min(self.jobs, max(1, count)):]:
            w.conn.send(None)   # started early but not needed
            self.workers.remove(w)
            w.proc.join(5)
            w.kill()
        first: dict[str, Any] | None = None
        for w in list(self.workers):
            msg = self._await_ready(w)
            if first is None or (not first.get("ok") and msg.get("ok")):
                first = msg
            if not msg.get("ok"):
                self.workers.remove(w)
                w.kill()
        assert first is not None
        return first

    def run(self, tasks: list[Task]) -> Iterator[tuple[Task, dict[str, Any]]]:
        """Yield (task, result) as each finishes. A crash or timeout yields
        {"ok": False, "crash": reason} for that task only."""
        queue = list(tasks)
        while queue or any(w.task for w in self.workers):
            for w in self.workers:
                if w.task is None and queue:
                    t = queue.pop(0)
                    w.task = t
                    w.deadline = time.monotonic() + self.timeout
                    w.conn.send((t.id, *t.payload))
            busy = [w for w in self.workers if w.task is not None]
            if not busy:
                if queue and not self.workers:
                    for t in queue:
                        yield t, {"ok": False, "crash": "no worker could start the Vulkan driver"}
                return
            wait_for = max(0.0, min(w.deadline for w in busy) - time.monotonic())
            ready = multiprocessing.connection.wait([w.conn for w in busy] + [w.proc.sentinel for w in busy],
                                                    timeout=wait_for)
            for w in busy:
                task = w.task
                assert task is not None
                if w.conn in ready or w.proc.sentinel in ready:
                    try:
                        tid, res = w.conn.recv()
                        w.task = None
                        yield task, res
                        continue
                    except (EOFError, OSError):
                        reason = f"the driver crashed while creating this pipeline ({_death(w.proc)})"
                elif time.monotonic() >= w.deadline:
                    reason = f"pipeline creation did not finish within {self.timeout:g} s (worker killed)"
                else:
                    continue
                w.kill()
                self.workers.remove(w)
                self.restarts += 1
                yield task, {"ok": False, "crash": reason}
                if queue:
                    nw = self._spawn()
                    if not self._await_ready(nw).get("ok"):
                        self.workers.remove(nw)
                        nw.kill()

    def close(self) -> None:
        """Stop every worker. Nothing is left to tear down cleanly: the
        process exit releases the device, so workers are killed, not joined
        through vkDestroyDevice (about 10 ms each)."""
        for w in self.workers:
            w.kill()
        self.workers.clear()
