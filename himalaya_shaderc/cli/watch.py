"""``himalaya-shaderc watch``."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

import click

from ..errors import EXIT_OK
from ..options import DEFAULT_DEVICE
from . import EXIT_TABLE, main, stop_signal
from .build import settings_from
from .options import common_build_options
from .output import diagnostic, error, fail_with, shared_failure, warn

CHANGED_ENV = "HIMALAYA_SHADERC_CHANGED"
REMOVED_ENV = "HIMALAYA_SHADERC_REMOVED"


@main.command(epilog=EXIT_TABLE, short_help="Build SRC, then rebuild what each change affects until Ctrl-C.")
@common_build_options
@click.option("--pipelines", "pipelines_file", type=click.Path(path_type=Path),
              help=f"also re-validate, on {DEFAULT_DEVICE}, the pipelines of this TOML whose shaders or description changed")
@click.option("--device", default=DEFAULT_DEVICE, show_default=True, help="device for --pipelines")
@click.option("--exec", "exec_cmd", metavar="CMD",
              help=f"run CMD (through the shell) after each batch that changed or removed outputs; ${CHANGED_ENV} "
                   f"holds the changed ones, ${REMOVED_ENV} the removed ones, one per line")
@click.option("--exec-on-start/--no-exec-on-start", default=True, show_default=True,
              help="whether the start-up build runs the --exec command too")
@click.option("--debounce", "debounce_ms", type=click.IntRange(min=1), metavar="MS",
              help="a batch starts once no change came for MS [8]; raise it for editors whose save-all takes longer")
def watch(as_json: bool, quiet: bool, verbose: bool, pipelines_file: Path | None, device: str, exec_cmd: str | None,
          exec_on_start: bool, debounce_ms: int | None, **given: Any) -> None:
    """Build SRC, then rebuild what each change affects until Ctrl-C.

    A failing edit prints its diagnostic and keeps the last good output;
    the fix rebuilds it. With --json, one JSON line per event."""
    from ..errors import HimalayaError
    from ..builder.runner import plan_jobs
    from ..paths import display
    from ..watch import QUIET_MS, Event, Watcher, batches

    try:
        settings = settings_from(given)
        plan_jobs(settings)      # a missing SRC, a clash or a bad scene: exit 2 now, as build does
        watcher = Watcher(settings, pipelines_file, device)
    except HimalayaError as e:
        if as_json:
            _print([Event("error", diagnostics=[{"severity": "error", "message": str(e)}])], True, quiet, verbose)
        fail_with(e)
        return
    stop = threading.Event()

    def on_term(signum: int, frame: Any) -> None:
        if not started:
            stop_signal(signum)     # the start-up build stops where it is, as on Ctrl-C
        stop.set()      # the watcher returns at its next step (or once the batch being built is done)

    signal.signal(signal.SIGTERM, on_term)
    exclude = [settings.out_dir, settings.cache_dir]
    started = False
    try:
        quiet_ms = debounce_ms or QUIET_MS
        source = batches(watcher.watched_paths(), stop, quiet_ms=quiet_ms, debounce_ms=max(1600, 20 * quiet_ms),
                         exclude=exclude)
        for n, events in enumerate(watcher.run(source)):
            started = True
            _print(events, as_json, quiet, verbose)
            if exec_cmd and (n > 0 or exec_on_start):
                _exec(exec_cmd, events, as_json)
            if not as_json and not quiet and events:
                click.echo(f"watching {', '.join(display(p) for p in watcher.watched_paths())} (Ctrl-C stops)", err=True)
    except KeyboardInterrupt:
        if not started:
            stop.set()
            raise       # the start-up build was cut short: exit 130 and say what was kept, as build does
    stop.set()
    sys.exit(EXIT_OK)


def _key(d: dict[str, Any]) -> tuple[Any, ...]:
    return (d.get("file"), d.get("line"), d["severity"], d["message"])


def _diagnostics(e: Any, printed: set[tuple[Any, ...]] | None = None) -> None:
    """A shader event's diagnostics, as ``build`` prints them (with the
    source line); with ``printed``, each only once per batch."""
    lines = e.source_lines or [None] * len(e.diagnostics)
    for d, line in zip(e.diagnostics, lines):
        if printed is not None:
            if _key(d) in printed:
                continue
            printed.add(_key(d))
        diagnostic(d.get("file"), d.get("line"), d["severity"], d["message"], d.get("included_from", []), line)


def _shared(failed: list[Any]) -> None:
    """As build says it: which shaders a diagnostic printed once failed."""
    by_key: dict[tuple[Any, ...], list[str]] = {}
    for e in failed:
        for d in e.diagnostics:
            by_key.setdefault(_key(d), []).append(e.source)
    for (file, line, severity, _), sources in by_key.items():
        if len(sources) > 1:
            where = (file + (f":{line}" if line else "")) if file else "(no file)"
            shared_failure(where, severity, sources)


def _print(events: list[Any], as_json: bool, quiet: bool, verbose: bool) -> None:
    if as_json:
        for e in events:
            sys.stdout.write(json.dumps(e.to_json()) + "\n")
        sys.stdout.flush()
        return
    built = [e for e in events if e.event == "built"]
    failed = [e for e in events if e.event == "failed"]
    printed: set[tuple[Any, ...]] = set()
    for e in events:
        if e.event == "failed":
            _diagnostics(e, printed)
            click.echo(f"failed    {e.source} (kept the last good {e.output})" if e.extra.get("kept_last_good")
                       else f"failed    {e.source}", err=True)
        elif e.event == "removed":
            click.echo(f"removed   {e.output}", err=True)
        elif e.event == "error":
            for d in e.diagnostics:
                (warn if d["severity"] == "warning" else error)(d["message"])
        elif e.event == "pipeline":
            line = f"pipeline  {e.source}: {e.extra['status']}"
            msgs = [d for d in e.diagnostics if d["severity"] == "error"]
            click.echo(line + (f" ({msgs[0].get('vuid') or ''} {msgs[0]['message']})" if msgs else ""), err=True)
        elif e.event == "batch" and verbose:
            click.echo(f"batch     {len(e.extra['rebuilt'])} rebuilt in {e.seconds * 1000:.0f} ms", err=True)
        elif e.event == "built":
            if verbose or (e.changed and not quiet):
                click.echo(f"built     {e.source} -> {e.output} ({e.seconds * 1000:.0f} ms)", err=True)
            if not quiet:
                _diagnostics(e)
    _shared(failed)
    if (built or failed) and not quiet:
        n = sum(1 for e in built if e.changed)
        click.echo(f"{len(built)} built ({n} changed)" + (f", {len(failed)} failed" if failed else ""), err=True)


def _exec(cmd: str, events: list[Any], as_json: bool) -> None:
    changed = [e.output for e in events if e.event == "built" and e.changed]
    removed = [e.output for e in events if e.event == "removed"]
    if not changed and not removed:
        return
    env = dict(os.environ)
    env[CHANGED_ENV] = "\n".join(changed)
    env[REMOVED_ENV] = "\n".join(removed)
    try:
        p = subprocess.run(cmd, shell=True, env=env, stdout=sys.stderr if as_json else None)
        if p.returncode != 0:
            warn(f"--exec command exited with {p.returncode}")
    except OSError as e:
        warn(f"--exec command could not run: {e}")
