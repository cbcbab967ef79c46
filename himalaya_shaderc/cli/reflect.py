"""``himalaya-shaderc reflect``."""
from __future__ import annotations

import json
import sys
from pathlib import Path

import click

from . import EXIT_TABLE, main
from .build import common_build_options
from .output import error, fail_with, json_lines, warn


@main.command(epilog=EXIT_TABLE)
@common_build_options
@click.option("--output-file", type=click.Path(path_type=Path, dir_okay=False),
              help="write the JSON document here (-o keeps its build meaning: the output folder named in it)")
def reflect(src, out, cache_dir, include, define, profile, target_env, engine, jobs, keep_going,  # type: ignore[no-untyped-def]
            optimize, strip, depfile, remote, remote_read_only, scene, as_json, quiet, verbose, output_file):
    """What every shader variant a build of SRC would compile needs: stage,
    descriptor bindings (used or only declared), push constants, vertex
    inputs, fragment outputs, specialization constants, capabilities and
    device features. Goes through the build cache, so a warm run compiles
    nothing. The JSON schema is in docs/reflect.md."""
    from ..errors import HimalayaError
    from ..reflection import reflect_build, write_document
    from .build import settings_from

    try:
        settings = settings_from(src, out, cache_dir, include, define, profile, target_env, engine, jobs,
                                 keep_going, optimize, strip, depfile, False, scene, remote, remote_read_only)
        report = reflect_build(settings)
    except HimalayaError as e:
        if as_json:
            click.echo(json.dumps({"error": str(e)}))
        fail_with(e)
        return
    doc = report.to_json()
    if output_file is not None:
        try:
            write_document(output_file, doc)
        except OSError as e:
            error(f"cannot write {output_file}: {e.strerror}")
            sys.exit(2)
    if as_json:
        click.echo(json_lines(doc))
    for w in report.warnings:
        warn(w)
    for e in report.errors:
        for d in e["diagnostics"]:
            where = d.get("file") or e["source"]
            if d.get("line"):
                where += f":{d['line']}"
            click.echo(f"{where}: {d.get('severity', 'error')}: {d['message']}", err=True)
    if not as_json:
        if not quiet:
            for s in report.shaders:
                _print_shader(s, verbose)
        where = f" -> {output_file}" if output_file is not None else ""
        click.echo(f"{len(report.shaders)} reflected, {len(report.errors)} failed{where}", err=True)
    sys.exit(report.return_code)


def _print_shader(s: dict, verbose: bool) -> None:  # type: ignore[type-arg]
    defines = "".join(f" -D{k}" + (f"={v}" if v is not None else "") for k, v in s["defines"].items())
    click.echo(f"{s['source']}{defines} ({s['stage']})")
    for b in s["bindings"]:
        if b["used"] or verbose:
            count = "[]" if b["runtime_array"] else (f"[{b['count']}]" if b["count"] != 1 else "")
            click.echo(f"  set {b['set']} binding {b['binding']}: {b['type']}{count} {b['name']}"
                       + ("" if b["used"] else " (declared, not used)"))
    pc = s["push_constants"]
    if pc:
        used = ", ".join(f"{a}..{b}" for a, b in pc["used_ranges"]) or "none"
        click.echo(f"  push constants: {pc['size']} bytes, used {used}")
    for v in s["inputs"] if s["stage"] == "vertex" else []:
        click.echo(f"  input {v['location']}: {v['type']} {v['name']} ({v.get('format') or 'no vertex format'})")
    for v in s["outputs"] if s["stage"] == "fragment" else []:
        click.echo(f"  output {v['location']}: {v['type']} {v['name']} ({v['format_class']})")
    if s["workgroup"]:
        click.echo("  workgroup: " + " x ".join(str(n) if n is not None else f"spec {i}"
                                                for n, i in zip(s["workgroup"]["size"], s["workgroup"]["spec_ids"])))
    if s["features"]["features"]:
        click.echo("  needs: " + ", ".join(s["features"]["features"]))
