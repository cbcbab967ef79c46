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

from . import EXIT_TABLE, main
from .build import common_build_options, settings_from
from .output import error, fail_with, warn

CHANGED_ENV = "HIMALAYA_SHADERC_CHANGED"


@main.command(epilog=EXIT_TABLE)
@common_build_options
@click.option("--pipelines", "pipelines_file", type=click.Path(path_type=Path),
              help="also re-validate, on lavapipe, the pipelines of this TOML whose shaders or description changed")
@click.option("--device", default="lavapipe", show_default=True, help="device for --pipelines")
@click.option("--exec", "exec_cmd", metavar="CMD",
              help=f"run CMD (through the shell) after each batch that changed outputs; ${CHANGED_ENV} holds "
                   "them, one per line")
def watch(src, out, cache_dir, include, define, profile, target_env, engine, jobs, keep_going,  # type: ignore[no-untyped-def]
          optimize, strip, depfile, stamp, remote, remote_read_only, scene, config_file, project_dir, as_json, quiet,
          verbose,
          pipelines_file, device,
          exec_cmd):
    """Build SRC, then rebuild what each change affects until Ctrl-C.

    A failing edit prints its diagnostic and keeps the last good output;
    the fix rebuilds it. With --json, one JSON line per event."""
    from ..errors import HimalayaError
    from ..build.runner import plan_jobs
    from ..watch import Event, Watcher, batches

    try:
        settings = settings_from(src, out, cache_dir, include, define, profile, target_env, engine, jobs,
                                 keep_going, optimize, strip, depfile, False, scene, remote, remote_read_only,
                                 config_file=config_file, project_dir=project_dir, stamp=stamp)
        plan_jobs(settings)      # a missing SRC, a clash or a bad scene: exit 2 now, as build does
        watcher = Watcher(settings, pipelines_file, device)
    except HimalayaError as e:
        if as_json:
            _print([Event("error", diagnostics=[{"severity": "error", "message": str(e)}])], True, quiet, verbose)
        fail_with(e)
        return
    stop = threading.Event()

    def on_term(signum: int, frame: Any) -> None:
        stop.set()
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, on_term)
    exclude = [settings.out_dir, settings.cache_dir]
    try:
        for events in watcher.run(batches(watcher.watched_paths(), stop, exclude=exclude)):
            _print(events, as_json, quiet, verbose)
            if exec_cmd:
                _exec(exec_cmd, events, as_json)
            if not as_json and not quiet and events:
                click.echo(f"watching {', '.join(str(p) for p in watcher.watched_paths())} (Ctrl-C stops)", err=True)
    except KeyboardInterrupt:
        pass
    stop.set()
    sys.exit(0)


def _print(events: list[Any], as_json: bool, quiet: bool, verbose: bool) -> None:
    if as_json:
        for e in events:
            sys.stdout.write(json.dumps(e.to_json()) + "\n")
        sys.stdout.flush()
        return
    built = [e for e in events if e.event == "built"]
    for e in events:
        if e.event == "failed":
            for d in e.diagnostics:
                where = f"{d['file']}:{d['line']}: " if d.get("file") and d.get("line") else (
                    f"{d['file']}: " if d.get("file") else "")
                error(f"{where}{d['message']}")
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
                for d in e.diagnostics:
                    warn(f"{d['file']}:{d['line']}: {d['message']}" if d.get("file") and d.get("line")
                         else d["message"])
    if built and not quiet:
        n = sum(1 for e in built if e.changed)
        click.echo(f"{len(built)} built ({n} changed)", err=True)


def _exec(cmd: str, events: list[Any], as_json: bool) -> None:
    changed = [e.output for e in events if (e.event == "built" and e.changed) or e.event == "removed"]
    if not changed:
        return
    env = dict(os.environ)
    env[CHANGED_ENV] = "\n".join(changed)
    try:
        p = subprocess.run(cmd, shell=True, env=env, stdout=sys.stderr if as_json else None)
        if p.returncode != 0:
            warn(f"--exec command exited with {p.returncode}")
    except OSError as e:
        warn(f"--exec command could not run: {e}")
