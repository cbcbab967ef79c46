"""``himalaya-shaderc reflect``."""
from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import click

from ..errors import EXIT_USAGE
from . import EXIT_TABLE, main
from .options import common_build_options, table_options
from .output import check_output_file, error, fail_with, json_lines, warn


@main.command(epilog=EXIT_TABLE, short_help="Bindings, push constants, inputs and outputs of every shader.")
@common_build_options
@click.option("--output-file", type=click.Path(path_type=Path, dir_okay=False),
              help="write the JSON document here (-o keeps its build meaning: the output folder named in it)")
def reflect(as_json: bool, quiet: bool, verbose: bool, output_file: Path | None, **given: Any) -> None:
    """What every shader variant a build of SRC would compile needs: stage,
    descriptor bindings (used or only declared), push constants, vertex
    inputs, fragment outputs, specialization constants, capabilities and
    device features. Goes through the build cache, so a warm run compiles
    nothing. The JSON schema is in docs/reflect.md."""
    from ..errors import HimalayaError
    from ..reflection import reflect_build, write_document
    from .build import settings_from

    try:
        if output_file is not None:
            check_output_file(output_file)
        # a reflection writes no outputs: --stamp and --report-size mean nothing here
        settings = settings_from({**given, "stamp": None, "report_size": None})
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
            message = f"cannot write {output_file}: {e.strerror}"
            if as_json:
                click.echo(json.dumps({"error": message}))
            error(message)
            sys.exit(EXIT_USAGE)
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
        if not quiet and output_file is None:     # the summary only when the document goes nowhere else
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


@click.command("init", epilog=EXIT_TABLE)
@click.option("--graphics", metavar="NAME",
              help="a graphics pipeline named NAME (with --vertex, --tess-control, --tess-evaluation, --geometry, "
                   "--fragment; or --task, --mesh, --fragment)")
@click.option("--compute", metavar="NAME", help="a compute pipeline named NAME (with --shader)")
@click.option("--ray-tracing", metavar="NAME",
              help="a ray tracing pipeline named NAME (with --raygen, --miss, --closest-hit, --any-hit, --intersection, "
                   "--callable)")
@click.option("--vertex", type=click.Path(path_type=Path), help="vertex shader")
@click.option("--tess-control", type=click.Path(path_type=Path), help="tessellation control shader")
@click.option("--tess-evaluation", type=click.Path(path_type=Path), help="tessellation evaluation shader")
@click.option("--geometry", type=click.Path(path_type=Path), help="geometry shader")
@click.option("--task", type=click.Path(path_type=Path), help="task shader (with --mesh)")
@click.option("--mesh", type=click.Path(path_type=Path), help="mesh shader (instead of --vertex)")
@click.option("--fragment", type=click.Path(path_type=Path), help="fragment shader")
@click.option("--shader", type=click.Path(path_type=Path), help="compute shader")
@click.option("--raygen", type=click.Path(path_type=Path), help="ray generation shader")
@click.option("--miss", multiple=True, type=click.Path(path_type=Path), help="miss shader (repeatable, in order)")
@click.option("--closest-hit", type=click.Path(path_type=Path), help="closest-hit shader of the hit group")
@click.option("--any-hit", type=click.Path(path_type=Path), help="any-hit shader of the hit group")
@click.option("--intersection", type=click.Path(path_type=Path), help="intersection shader of the hit group")
@click.option("--callable", "callables", multiple=True, type=click.Path(path_type=Path),
              help="callable shader (repeatable, in order)")
@click.option("--output-file", type=click.Path(path_type=Path, dir_okay=False),
              help="append to this pipelines TOML (created if absent), reusing its layouts where they fit; "
                   "shader paths are written relative to its folder [stdout, paths relative to here]")
@click.option("-D", "define", multiple=True, metavar="NAME[=VALUE]",
              help="a define of this pipeline's shaders (repeatable), written into the TOML")
@click.option("--root", type=click.Path(path_type=Path, file_okay=False, exists=True),
              help="the folder of the pipelines file the text is for: shader paths are written relative to it "
                   "and includes are found from it, as `pipelines` does [the --output-file's folder, else here]")
@table_options("cache_dir", "profile", "target_env", "engine", profile="shader build profile [{default}]",
               engine="[{default}]")
def pipelines_init(graphics, compute, ray_tracing, vertex, tess_control, tess_evaluation, geometry, task, mesh,
                   fragment, shader, raygen, miss, closest_hit,  # type: ignore[no-untyped-def]
                   any_hit, intersection, callables, output_file, define, root, cache_dir, profile, target_env, engine):
    """Write the pipelines.toml entry of one pipeline from its shaders:
    layouts merged across stages (a file's layout reused only at its set
    number), one push-constant range for the stages that read the block,
    packed vertex attributes, one colour attachment per fragment output,
    the ray recursion depth. Every guessed value is marked `# guess: ...`.

    \b
    himalaya-shaderc pipelines init --graphics forward \\
        --vertex shaders/forward.vert --fragment shaders/forward.frag \\
        --output-file shaders/pipelines.toml"""
    from ..errors import HimalayaError, UsageError

    try:
        kinds = [(k, n) for k, n in (("graphics", graphics), ("compute", compute), ("ray_tracing", ray_tracing)) if n]
        if len(kinds) != 1:
            raise UsageError("name exactly one pipeline: --graphics NAME, --compute NAME or --ray-tracing NAME")
        kind, name = kinds[0]
        given = {"task": task, "mesh": mesh, "vertex": vertex, "tess_control": tess_control,
                 "tess_evaluation": tess_evaluation, "geometry": geometry, "fragment": fragment, "shader": shader,
                 "raygen": raygen,
                 "closest_hit": closest_hit, "any_hit": any_hit, "intersection": intersection}
        shaders = ([(role, p) for role, p in given.items() if p is not None] + [("miss", m) for m in miss]
                   + [("callable", c) for c in callables])
        from ..pipelines.init import ROLES

        wrong = sorted({role for role, _ in shaders} - set(ROLES[kind]))
        if wrong:
            raise UsageError(f"a {kind.replace('_', ' ')} pipeline takes no --{wrong[0].replace('_', '-')}; "
                             f"its shaders: {', '.join('--' + r.replace('_', '-') for r in ROLES[kind])}")
        required = {"graphics": "mesh" if mesh or task else "vertex", "compute": "shader",
                    "ray_tracing": "raygen"}[kind]
        if given[required] is None:
            raise UsageError(f"a {kind.replace('_', ' ')} pipeline needs --{required}"
                             + (" (or --mesh, with --task)" if required == "vertex" else ""))
        if mesh or task:
            both = [r for r in ("vertex", "tess_control", "tess_evaluation", "geometry") if given[r] is not None]
            if both:
                raise UsageError(f"a mesh pipeline takes no --{both[0].replace('_', '-')}: the mesh shader replaces "
                                 "the vertex, tessellation and geometry stages")
        if (tess_control is None) != (tess_evaluation is None):
            raise UsageError("tessellation takes both --tess-control and --tess-evaluation")
        if output_file is not None:
            check_output_file(output_file)
        if root is not None and output_file is not None and root.resolve() != output_file.parent.resolve():
            raise UsageError(f"--root {root} is not the folder of --output-file {output_file}",
                             hint="leave --root out: the output file's folder is the root")
        from ..config import parse_define
        from ..variant import last_wins

        defines = last_wins(parse_define(d) for d in define)     # a name once, its last value, as build takes it
        print_or_append(kind, name, shaders, output_file, root, defines, cache_dir, profile, target_env, engine)
    except HimalayaError as e:
        fail_with(e)


def print_or_append(kind, name, shaders, output_file, root, defines, cache_dir, profile, target_env,  # type: ignore[no-untyped-def]
                    engine) -> None:  # type: ignore[no-untyped-def]
    from ..compile.types import CompileOptions
    from ..config import merged
    from ..pipelines.init import append_to, init_pipeline

    cwd = Path.cwd()
    cfg, _ = merged({"cache_dir": str(cache_dir) if cache_dir else None, "profile": profile,
                     "target_env": target_env, "engine": engine}, cwd)
    base = (output_file.parent if output_file is not None else root or cwd).resolve()
    # the options `pipelines` compiles a file in `base` with, so its check hits the same cache entries
    options = CompileOptions.from_config(cfg, (base,), cwd.resolve())
    existing = output_file if output_file is not None and output_file.exists() else None
    text = init_pipeline(kind, name, shaders, options, Path(cfg["cache_dir"]), cfg["engine"], base, existing, defines)
    if output_file is None:
        click.echo(text, nl=False)
        return
    try:
        append_to(output_file, text)
    except OSError as e:
        from ..errors import EnvironmentError_

        raise EnvironmentError_(f"cannot write {output_file}: {e.strerror}") from e
    click.echo(f"{'added' if existing else 'wrote'} {kind.replace('_', ' ')} pipeline '{name}' to {output_file}; "
               "check the values marked '# guess'", err=True)
