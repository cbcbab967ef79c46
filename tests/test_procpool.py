"""The crash-isolating process pool (himalaya_shaderc/procpool.py), with toy
workers: a worker dying by a signal or overrunning the timeout fails only
its task and the pool carries on; faults come from the plan passed in;
workers die with their parent."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from typing import Any

from himalaya_shaderc import forking
from himalaya_shaderc.faults import FaultPlan
from himalaya_shaderc.procpool import Failure, ProcessPool


class Echo:
    """Returns each payload with the worker's pid; the fault plan sees each payload as a name."""

    def __init__(self, faults: FaultPlan) -> None:
        import faulthandler

        faulthandler.disable()       # pytest's, inherited: a worker's SIGSEGV is expected here
        self.faults = faults

    def start(self, arg: Any) -> dict[str, Any]:
        if arg == "refuse":
            raise RuntimeError("no device here")
        return {"pid": os.getpid(), "arg": arg}

    def run(self, payload: str) -> tuple[str, int]:
        self.faults.reached(payload)
        if payload == "raise":
            raise ValueError("bad payload")
        if payload == "burn":        # CPU time for the rusage test
            end = time.process_time() + 0.2
            while time.process_time() < end:
                pass
        return payload, os.getpid()

    def close(self) -> None:
        pass


def pool(size: int, faults: FaultPlan = FaultPlan(), timeout: float | None = None, ahead: int = 0) -> ProcessPool:
    return ProcessPool(lambda: Echo(faults), size, timeout=timeout, faults=faults, ahead=ahead)


def run_all(p: ProcessPool, names: list[str]) -> dict[Any, Any]:
    for n in names:
        p.submit(n, n)
    return dict(p.results())


def test_a_fork_server_pool_forks_its_workers_and_replaces_a_crashed_one_there() -> None:
    """fork_server=True: every worker, the replacement of one that crashed
    too, is the fork server's child, not this process's; the crash is
    reported as it is without the server, and close ends the server."""
    p = ProcessPool(lambda: Echo(FaultPlan(crash_at=frozenset({"t3"}))), 2, faults=FaultPlan(crash_at=frozenset({"t3"})),
                    fork_server=True)
    assert p.server is not None
    server = p.server.pid
    reports = p.start("go", 2)
    try:
        got = run_all(p, [f"t{i}" for i in range(10)])
        pids = {v[1] for k, v in got.items() if k != "t3"} | {r["pid"] for r in reports}
        parents = set()
        for pid in pids | set(p.worker_pids()):
            try:
                parents.add(int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1]))
            except FileNotFoundError:       # the crashed worker, reaped by the server
                pass
    finally:
        p.close()
    assert got["t3"] == Failure("crash", "signal SIGSEGV")
    assert all(got[f"t{i}"][0] == f"t{i}" for i in range(10) if i != 3)
    assert p.restarts == 1 and parents == {server}
    assert p.server is None and not Path(f"/proc/{server}").exists()


def test_every_task_runs_once_in_the_workers() -> None:
    p = pool(2)
    reports = p.start("go", 2)
    try:
        got = run_all(p, [f"t{i}" for i in range(20)])
    finally:
        p.close()
    assert [r["arg"] for r in reports] == ["go", "go"]
    assert {k: v[0] for k, v in got.items()} == {f"t{i}": f"t{i}" for i in range(20)}
    assert {v[1] for v in got.values()} <= {r["pid"] for r in reports} and os.getpid() not in {v[1] for v in got.values()}
    assert p.procs == [] and p.restarts == 0


def test_a_worker_killed_by_a_signal_fails_only_its_task_and_is_replaced() -> None:
    p = pool(2, FaultPlan(crash_at=frozenset({"t3"})))
    p.begin(None, 2)
    try:
        got = run_all(p, [f"t{i}" for i in range(10)])
    finally:
        p.close()
    assert got["t3"] == Failure("crash", "signal SIGSEGV")
    assert all(got[f"t{i}"][0] == f"t{i}" for i in range(10) if i != 3)
    assert p.restarts == 1


def test_tasks_sent_ahead_to_a_worker_that_dies_run_on_its_replacement() -> None:
    p = pool(1, FaultPlan(crash_at=frozenset({"t1"})), ahead=2)
    p.start(None, 1)
    try:
        got = run_all(p, [f"t{i}" for i in range(6)])
    finally:
        p.close()
    assert got["t1"] == Failure("crash", "signal SIGSEGV")
    assert all(got[f"t{i}"][0] == f"t{i}" for i in range(6) if i != 1)
    assert got["t0"][1] != got["t2"][1]          # t2 was sent ahead to the worker that died, and ran on the next
    assert p.restarts == 1


def test_only_small_tasks_are_sent_ahead() -> None:
    p = pool(1, ahead=2)
    p.start(None, 1)
    try:
        for i in range(3):
            p.submit(i, "x" * (100 << 10))
        assert len(p.procs[0].tasks) == 1 and len(p.queue) == 2
        assert [k for k, _ in p.results()] == [0, 1, 2]
        for i in range(3):
            p.submit(i, "small")
        assert len(p.procs[0].tasks) == 3
        assert len(dict(p.results())) == 3
    finally:
        p.close()


def test_a_hung_worker_is_killed_at_the_timeout() -> None:
    p = pool(1, FaultPlan(hang_at=frozenset({"slow"})), timeout=0.5)
    p.begin(None, 1)
    start = time.monotonic()
    try:
        got = run_all(p, ["a", "slow", "b"])
    finally:
        p.close()
    assert got["slow"] == Failure("timeout", "0.5")
    assert got["a"][0] == "a" and got["b"][0] == "b"
    assert time.monotonic() - start < 10 and p.restarts == 1


def test_an_exception_in_a_task_is_its_result_not_a_lost_worker() -> None:
    p = pool(1)
    p.begin(None, 1)
    try:
        got = run_all(p, ["raise", "after"])
    finally:
        p.close()
    assert isinstance(got["raise"], Failure) and got["raise"].kind == "raised"
    assert "ValueError: bad payload" in got["raise"].detail
    assert got["after"][0] == "after" and p.restarts == 0


def test_workers_that_cannot_start_fail_the_tasks_with_the_reason() -> None:
    p = pool(2)
    assert p.start("refuse", 2) == [Failure("refused", "no device here")] * 2
    got = run_all(p, ["a"])
    p.close()
    assert got == {"a": Failure("no_worker", "no device here")}
    refused = pool(1, FaultPlan(refuse_start=True))
    assert refused.start(None, 1) == [Failure("refused", "fault plan: a worker process was started")]
    refused.close()


def test_prestarted_workers_get_the_start_argument_later_and_extras_end() -> None:
    p = pool(3)
    p.spawn(3)
    assert len(p.procs) == 3
    reports = p.start("late", 2)
    try:
        assert len(p.procs) == 2 and [r["arg"] for r in reports] == ["late", "late"]
        assert run_all(p, ["x"])["x"][0] == "x"
    finally:
        p.close(kill=True)


def test_cancel_drops_only_the_queued_tasks() -> None:
    p = pool(1)
    p.start(None, 1)
    for n in ("a", "b", "c"):
        p.submit(n, n)
    dropped = p.cancel()
    rest = dict(p.results())
    p.close()
    assert dropped == ["b", "c"] and list(rest) == ["a"] and p.procs == []


def test_workers_die_with_a_parent_killed_by_sigkill(tmp_path: Path) -> None:
    script = textwrap.dedent("""
        import os, sys, time
        sys.path.insert(0, sys.argv[1])
        from test_procpool import pool
        p = pool(2)
        p.start(None, 2)
        print(" ".join(str(w.pid) for w in p.procs), flush=True)
        time.sleep(60)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script, str(Path(__file__).parent)], stdout=subprocess.PIPE,
                            text=True)
    pids = [int(x) for x in proc.stdout.readline().split()]     # type: ignore[union-attr]
    assert len(pids) == 2
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    end = time.monotonic() + 5
    alive = pids
    while alive and time.monotonic() < end:
        alive = [pid for pid in pids if _alive(pid)]
        time.sleep(0.02)
    assert alive == [], "a worker outlived its parent"


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_close_does_not_wait_for_exiting_workers_and_a_later_pool_reaps_them() -> None:
    import himalaya_shaderc.procpool as procpool

    first = pool(2)
    first.start(None, 2)
    pids = [w.pid for w in first.procs]
    first.close()            # they closed their sockets: exiting, reaped once they have ended
    assert first.procs == [] and set(forking.EXITING) <= set(pids)
    end = time.monotonic() + 5
    while any(_alive(pid) for pid in pids) and time.monotonic() < end:
        time.sleep(0.01)
    second = pool(1)
    second.start(None, 1)    # a fork reaps the ended ones
    second.close()
    assert not set(forking.EXITING) & set(pids)
    for pid in pids:
        assert not Path(f"/proc/{pid}").exists(), "a closed pool's worker was never reaped"


def test_workers_closed_before_exit_are_reaped_at_exit_so_their_cpu_counts(tmp_path: Path) -> None:
    script = textwrap.dedent("""
        import sys, time
        sys.path.insert(0, sys.argv[1])
        from test_procpool import pool
        p = pool(2)
        p.start(None, 2)
        for k in range(2):
            p.submit(k, "burn")
        dict(p.results())
        p.close()
    """)
    proc = subprocess.Popen([sys.executable, "-c", script, str(Path(__file__).parent)])
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    assert proc.returncode == 0
    assert usage.ru_utime + usage.ru_stime >= 0.3, "the workers' CPU time is not among the parent's"
