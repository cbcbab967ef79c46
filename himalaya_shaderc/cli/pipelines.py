"""``himalaya-shaderc pipelines``."""
from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import click

from ..errors import EXIT_USAGE
from ..options import DEFAULT_DEVICE
from . import EXIT_TABLE, main
from .options import table_options
from ..pipelines.report import where as placed
from .output import check_output_file, error, fail_with, fancy, warn


@main.command(epilog=EXIT_TABLE, short_help="Prove every pipeline of a TOML file builds on a Vulkan device.")
@click.argument("file", required=False, type=click.Path(path_type=Path))
@click.option("--device", default=DEFAULT_DEVICE, show_default=True,
              help=f"{DEFAULT_DEVICE}, auto (prefer a discrete GPU), or part of a device or driver name")
@click.option("-j", "--jobs", type=click.IntRange(min=1), help="worker processes [number of cores]")
@click.option("--only", multiple=True, metavar="NAME", help="validate only this pipeline (repeatable)")
@click.option("--json", "as_json", is_flag=True, help="one JSON document on stdout, nothing else")
@click.option("--junit", type=click.Path(path_type=Path), help="also write a JUnit XML report here")
@table_options("cache_dir", "profile", "target_env", "engine", profile="shader build profile [{default}]",
               engine="[{default}]")
@click.option("--timeout", type=click.FloatRange(min=0.1), default=120.0, show_default=True,
              help="seconds one pipeline may take before its worker is killed")
@click.option("--force", is_flag=True, help="ignore earlier passes: create every pipeline again")
@click.option("-q", "--quiet", is_flag=True, help="nothing on success; failures and the summary otherwise")
@click.option("-v", "--verbose", is_flag=True, help="layer warnings and enabled features too")
def pipelines(file: Path | None, device: str, jobs: int | None, only: tuple[str, ...], as_json: bool,
              junit: Path | None, cache_dir: Path | None, profile: str | None, target_env: str | None,
              engine: str | None, timeout: float, force: bool, quiet: bool, verbose: bool) -> None:
    """Prove that every pipeline of FILE (default shaders/pipelines.toml)
    builds on a Vulkan device, with the Khronos validation layer as judge.

    Results: ok, cached (passed before with the same description, SPIR-V,
    driver and tool), failed, unsupported (the device lacks a feature),
    skipped (the device lacks what the pipeline `requires`: not a failure).

    `pipelines init` writes a pipeline's TOML from its shaders (see
    `pipelines init --help`)."""
    from ..errors import HimalayaError, UsageError

    junit_ok = junit is None
    try:
        if junit is not None:           # a bad path is refused before any work, and no report written there
            if junit.is_dir():
                raise UsageError(f"--junit {junit}: is a folder", hint="name the report file, e.g. --junit report.xml")
            check_output_file(junit, "--junit")
            junit_ok = True
        report = _run(file or Path("shaders/pipelines.toml"), device, jobs, only, cache_dir, profile, target_env,
                      engine, timeout, force)
    except HimalayaError as e:
        if as_json:
            click.echo(json.dumps({"error": str(e)}))
        if junit is not None and junit_ok:
            from ..pipelines.junit import junit_error

            failed = _write_junit(junit, junit_error(file or Path("shaders/pipelines.toml"), str(e)))
            if failed:
                error(failed)
        fail_with(e)
        return
    junit_error = _write_junit(junit, report.junit()) if junit is not None else None
    if as_json:
        click.echo(json.dumps(report.to_json(), indent=1))
    else:
        _print(report, quiet, verbose)
    if junit_error:     # CI reads that report: its absence is an error, not a warning
        error(junit_error)
        sys.exit(EXIT_USAGE)
    sys.exit(report.return_code)


def _write_junit(path: Path, text: str) -> str | None:
    """Write the JUnit report; None, or why it could not be written."""
    from ..cache.files import atomic_write

    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(path, text.encode())
    except OSError as e:
        return f"cannot write the JUnit report {path}: {e.strerror}"
    return None


def _run(file: Path, device: str, jobs: int | None, only: tuple[str, ...], cache_dir: Path | None,
         profile: str | None, target_env: str | None, engine: str | None, timeout: float, force: bool) -> Any:
    from ..compile.types import CompileOptions
    from ..config import merged
    from ..pipelines import CheckSettings, check_pipelines, load_pipeline_file

    desc = load_pipeline_file(file)
    cwd = Path.cwd()
    # the description's target_env beats the config's; the command line beats both
    cfg, _ = merged({"cache_dir": str(cache_dir) if cache_dir else None, "profile": profile,
                     "target_env": target_env or desc.target_env, "engine": engine, "jobs": jobs}, cwd,
                    desc.path.parent)
    root = desc.path.parent
    options = CompileOptions.from_config(cfg, (root,), cfg["project_dir"])
    settings = CheckSettings(options, Path(cfg["cache_dir"]), cfg["engine"], device, cfg["jobs"], only, timeout,
                             use_cache=not force, rules=cfg["files"])
    return check_pipelines(desc, settings)


def _print(report: Any, quiet: bool, verbose: bool) -> None:
    """The table, each failure's messages and the summary; with ``quiet``
    nothing on success (as build -q), else only failed and unsupported rows."""
    for w in report.warnings:
        warn(w)
    if quiet and report.return_code == 0:
        return
    rows = []
    for r in report.results:
        if quiet and r.status in ("ok", "cached", "skipped"):
            continue
        rows.append((r.name, r.kind, r.status, f"{r.seconds:.3f}", r.reason))
    colours = {"ok": "green", "cached": "cyan", "failed": "bold red", "unsupported": "yellow", "skipped": "dim"}
    if fancy():
        from rich.console import Console
        from rich.table import Table

        t = Table(box=None, pad_edge=False)
        for col in ("pipeline", "kind", "result", "seconds", "reason"):
            t.add_column(col, overflow="fold", justify="right" if col == "seconds" else "left")
        for row in rows:
            t.add_row(row[0], row[1], f"[{colours[row[2]]}]{row[2]}[/]", row[3], row[4], )
        Console(stderr=True).print(t)
    else:
        w = max([len(r[0]) for r in rows] + [8])
        if rows:
            click.echo(f"{'pipeline':{w}}  {'kind':11}  {'result':11}  {'seconds':>7}  reason", err=True)
        for row in rows:
            click.echo(f"{row[0]:{w}}  {row[1]:11}  {row[2]:11}  {row[3]:>7}  {row[4]}", err=True)
    for r in report.results:
        # the first error is the table's reason; this tool's own warnings
        # (legal, but ignored by Vulkan) show without -v too
        errors = [m for m in r.messages if m["severity"] == "error"]
        ours = [m for m in r.messages if m["severity"] == "warning" and m.get("key") and not m["vuid"]]
        if verbose:
            shown = r.messages
        elif r.status in ("failed", "unsupported"):
            # the table's reason has no file:line: a message that names its key shows again below it
            shown = (errors[1:] if r.status == "failed" and not errors[0].get("key") else errors) + ours
        else:
            shown = [] if quiet else ours
        for m in shown:
            if m.get("key"):
                vuid = f"{m['vuid']}: " if m["vuid"] else ""
                click.echo(f"  {placed(m)}{m['severity']}: {vuid}{m['message']}", err=True)
                if m.get("spec"):
                    click.echo(f"      the spec: {m['spec']}", err=True)
                if verbose and m.get("raw"):
                    click.echo(f"      layer: {m['raw']}", err=True)
            else:
                click.echo(f"  {r.name}: {m['severity']}: {(m['vuid'] + ' ') if m['vuid'] else ''}{m['message']}",
                           err=True)
    if verbose and report.enabled:
        click.echo(f"enabled (Vulkan {report.enabled['vulkan']}): "
                   + (", ".join(report.enabled["extensions"] + report.enabled["features"]) or "none"), err=True)
        if report.enabled.get("note"):
            click.echo("note: " + report.enabled["note"], err=True)
    if report.device:
        where = f" on {report.device['device_name']} ({report.device['driver_name']})"
    else:
        # without a device, a failure is one found before creation
        why = [w for w, n in (("cached", len(report.results) - report.count("failed")),
                              ("failed before creation", report.count("failed"))) if n]
        where = f" no device needed (all {' or '.join(why)})" if why else ""
    parts = [f"{report.count(s)} {s}" for s in ("ok", "cached", "failed", "unsupported", "skipped") if report.count(s)]
    click.echo(f"{', '.join(parts) or 'no pipelines'} in {report.seconds:.2f} s{where}", err=True)
