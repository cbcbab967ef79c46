"""Worker processes for pipeline creation, as Fossilize does: a driver
crash or hang takes down one worker and fails one pipeline by name; the
pool (procpool.py) starts a replacement and the run goes on. Workers are
forked (no re-import, which would cost more than most pipelines take to
create); the parent must have no running threads when the pool starts.
"""
from __future__ import annotations

import dataclasses
import time
from typing import Any, Iterator

from ...faults import NO_FAULTS, FaultPlan
from ...procpool import Failure, ProcessPool
from ..features import Needs


@dataclasses.dataclass
class Task:
    id: int
    name: str
    payload: tuple[Any, ...]   # (desc, spirv by variant, spec types)


class _Creates:
    """In a worker process: the instance and device pick when it is made
    (before the needs are known), the device once they arrive, then one
    pipeline at a time."""

    def __init__(self, device: str, validation: bool, faults: FaultPlan) -> None:
        from .driver import Driver

        self.drv = Driver(device, validation)
        self.faults = faults

    def start(self, needs: Needs) -> dict[str, Any]:
        drv = self.drv
        drv.open(needs)
        return {"ok": True, "info": drv.info, "unsupported": sorted(drv.unsupported), "enabled": drv.enabled,
                "messages": drv.device_messages}

    def run(self, payload: tuple[Any, ...]) -> dict[str, Any]:
        desc, spirv, spec_types = payload
        self.faults.reached(desc.name)
        t = time.perf_counter()
        try:
            res: dict[str, Any] = self.drv.create(desc, spirv, spec_types)
            res["ok"] = True
        except Exception as e:
            res = {"ok": False, "error": str(e), "messages": self.drv.messages.take()}
        res["wall"] = time.perf_counter() - t
        return res

    def close(self) -> None:
        self.drv.close()


def _start_error(why: Failure) -> str:
    if why.kind == "timeout":
        return f"the Vulkan driver did not start within {why.detail} s"
    if why.kind == "crash":
        return f"the Vulkan driver crashed while starting ({why.detail})"
    return why.detail


class WorkerPool:
    """Up to ``jobs`` worker processes on one device. ``prestart`` forks
    them before the needs are known (instance creation overlaps the
    parent's compile step); ``start`` hands them the needs and returns the
    first ready report. ``faults`` is given to the workers (tests)."""

    faults: FaultPlan = NO_FAULTS

    def __init__(self, device: str, jobs: int, timeout: float, validation: bool = True,
                 faults: FaultPlan | None = None) -> None:
        if faults is not None:
            self.faults = faults
        plan = self.faults
        self.pool = ProcessPool(lambda: _Creates(device, validation, plan), jobs, timeout, plan)
        self.timeout = timeout

    @property
    def restarts(self) -> int:
        return self.pool.restarts

    def prestart(self, count: int) -> None:
        self.pool.spawn(count)

    def start(self, needs: Needs, count: int) -> dict[str, Any]:
        """Give every worker ``needs`` (starting up to min(jobs, count)
        in all); returns the first ready report."""
        reports = [{"ok": False, "error": _start_error(r)} if isinstance(r, Failure) else r
                   for r in self.pool.start(needs, count)]
        return next((r for r in reports if r.get("ok")), reports[0])

    def run(self, tasks: list[Task]) -> Iterator[tuple[Task, dict[str, Any]]]:
        """Yield (task, result) as each finishes. A crash or timeout yields
        {"ok": False, "crash": reason} for that task only."""
        for t in tasks:
            self.pool.submit(t.id, t.payload)
        by_id = {t.id: t for t in tasks}
        for tid, res in self.pool.results():
            task = by_id[tid]
            if isinstance(res, Failure):
                yield task, {"ok": False, "crash": self._crash(res)}
            else:
                yield task, res

    def _crash(self, why: Failure) -> str:
        if why.kind == "crash":
            return f"the driver crashed while creating this pipeline ({why.detail})"
        if why.kind == "timeout":
            return f"pipeline creation did not finish within {self.timeout:g} s (worker killed)"
        if why.kind == "no_worker":
            return "no worker could start the Vulkan driver"
        return f"the pipeline worker failed:\n{why.detail}"

    def close(self) -> None:
        """Stop every worker. Nothing is left to tear down cleanly: the
        process exit releases the device, so workers are killed rather than
        made to wait for vkDestroyDevice, which the exit does not need."""
        self.pool.close(kill=True)
