"""``himalaya-shaderc build``."""
from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import click

from . import EXIT_TABLE, main
from .output import error, fail_with, fancy, json_lines, warn


def common_build_options(f):  # type: ignore[no-untyped-def]
    opts = [
        click.argument("src", nargs=-1, type=click.Path(path_type=Path)),
        click.option("-o", "--out", type=click.Path(path_type=Path), help="output folder [build/shaders]"),
        click.option("--cache-dir", type=click.Path(path_type=Path), help="cache folder [cache]"),
        click.option("-I", "include", multiple=True, type=click.Path(path_type=Path),
                     help="include root (repeatable; default: the source root)"),
        click.option("-D", "define", multiple=True, help="NAME[=VALUE] (repeatable)"),
        click.option("--profile", type=click.Choice(["debug", "release"]),
                     help="release: optimised, debug info stripped [default]; debug: unoptimised with debug info"),
        click.option("--target-env", type=click.Choice(["vulkan1.0", "vulkan1.1", "vulkan1.2", "vulkan1.3"]),
                     help="[vulkan1.3]"),
        click.option("--engine", type=click.Choice(["glslang", "glslangValidator"]),
                     help="glslang: in-process [default]; glslangValidator: the system binary"),
        click.option("-j", "--jobs", type=click.IntRange(min=1), help="worker threads [number of cores]"),
        click.option("--keep-going/--fail-fast", default=None, help="attempt every shader [keep-going]"),
        click.option("--optimize", type=click.Choice(["performance", "size", "none"]), help="override the profile"),
        click.option("--strip/--no-strip", default=None, help="strip debug info (override the profile)"),
        click.option("--depfile", is_flag=True, default=None, help="write OUT/<rel>.spv.d for make and ninja"),
        click.option("--remote", metavar="URL",
                     help="shared cache: redis://[user:password@]host:port/db, rediss:// (TLS) or file:///folder "
                          "[$HIMALAYA_SHADERC_REMOTE]"),
        click.option("--remote-read-only", is_flag=True, default=None, help="read the remote cache, never write it"),
        click.option("--scene", type=click.Path(path_type=Path),
                     help="a pipelines TOML: build exactly the shader variants its pipelines use"),
        click.option("--json", "as_json", is_flag=True, help="one JSON document on stdout, nothing else"),
        click.option("-q", "--quiet", is_flag=True, help="only errors and the summary"),
        click.option("-v", "--verbose", is_flag=True, help="every shader, and warnings"),
    ]
    for o in reversed(opts):
        f = o(f)
    return f


def settings_from(src, out, cache_dir, include, define, profile, target_env, engine, jobs, keep_going,  # type: ignore[no-untyped-def]
                  optimize, strip, depfile, check=False, scene=None, remote=None, remote_read_only=None):
    from ..build.runner import BuildSettings
    from ..compile.types import CompileOptions
    from ..config import merged, parse_define

    cwd = Path.cwd()
    cli = {"src": [str(s) for s in src], "out": str(out) if out else None,
           "cache_dir": str(cache_dir) if cache_dir else None, "include": [str(i) for i in include],
           "define": [parse_define(d) for d in define], "profile": profile, "target_env": target_env,
           "engine": engine, "jobs": jobs, "keep_going": keep_going, "optimize": optimize, "strip": strip,
           "depfile": depfile, "scene": str(scene) if scene else None, "remote": remote,
           "remote_read_only": remote_read_only}
    cfg, _ = merged(cli, cwd)
    from ..config import parse_size, permutation_axes

    scene_path = Path(cfg["scene"]) if cfg["scene"] else None
    sources = [Path(s) for s in cfg["src"]]
    if scene_path is not None and not src:
        sources = [scene_path.parent]
    roots = [Path(i).resolve() for i in cfg["include"]]
    for r in roots:
        if not r.is_dir():
            from ..errors import UsageError

            raise UsageError(f"-I {r}: not a folder")
    if not roots:
        roots = [s.resolve() if s.is_dir() else s.resolve().parent for s in sources]
    roots = list(dict.fromkeys(roots))   # files named one by one share their folder's root once
    options = CompileOptions(include_roots=tuple(roots), defines=tuple(cfg["define"]),
                             target_env=cfg["target_env"], profile=cfg["profile"], optimize=cfg["optimize"],
                             strip=cfg["strip"], project_dir=cwd.resolve())
    return BuildSettings(sources=sources, out_dir=Path(cfg["out"]), cache_dir=Path(cfg["cache_dir"]),
                         options=options, engine=cfg["engine"], jobs=cfg["jobs"],
                         keep_going=cfg["keep_going"], check=check, depfile=bool(cfg["depfile"]),
                         scene=scene_path, permutations=permutation_axes(cfg["permutations"]),
                         max_size=parse_size(cfg["max_size"]), remote=cfg["remote"] or None,
                         remote_read_only=bool(cfg["remote_read_only"]), remote_timeout=float(cfg["remote_timeout"]),
                         remote_namespace=cfg["remote_namespace"])


@main.command(epilog=EXIT_TABLE)
@common_build_options
@click.option("--check", is_flag=True, help="write nothing; exit 1 if any output or manifest entry would change")
@click.option("--no-server", is_flag=True,
              help="build in this process even when `himalaya-shaderc server` is running")
def build(src, out, cache_dir, include, define, profile, target_env, engine, jobs, keep_going,  # type: ignore[no-untyped-def]
          optimize, strip, depfile, remote, remote_read_only, scene, as_json, quiet, verbose, check, no_server):
    """Compile every shader under SRC (default shaders/) to SPIR-V."""
    from ..build.runner import display, run_build
    from ..errors import HimalayaError

    try:
        settings = settings_from(src, out, cache_dir, include, define, profile, target_env, engine, jobs,
                                 keep_going, optimize, strip, depfile, check, scene, remote, remote_read_only)
        progress = None
        bar = None
        if fancy() and not as_json and not quiet:
            from rich.progress import Progress

            bar = Progress(transient=True)
            bar.start()
            task = bar.add_task("compiling", total=None)
            progress = lambda r: bar.advance(task)  # noqa: E731
        try:
            report = run_build(settings, progress=progress)
        finally:
            if bar is not None:
                bar.stop()
    except HimalayaError as e:
        if as_json:
            click.echo(json.dumps({"error": str(e)}))
        fail_with(e)
        return
    if as_json:
        click.echo(json_lines(report.to_json()))
        for w in report.warnings:
            warn(w)
        sys.exit(report.return_code)
    print_report(report, quiet, verbose, check)
    sys.exit(report.return_code)


def print_report(report, quiet: bool, verbose: bool, check: bool) -> None:  # type: ignore[no-untyped-def]
    from ..build.plan import variant_tag
    from ..build.runner import display

    for w in report.warnings:
        warn(w)
    colour = fancy()
    for s in report.shaders:
        if s.status == "failed":
            for d in s.diagnostics:
                text = d.format()
                if d.file:
                    text = text.replace(d.file, display(d.file), 1)
                error(text) if colour else click.echo(text, err=True)
            if not s.diagnostics:
                click.echo(f"{display(s.job.source)}: error: failed", err=True)
        elif verbose:
            click.echo(f"{s.status:9} {display(s.job.source)} ({s.seconds * 1000:.1f} ms)", err=True)
            for d in s.diagnostics:
                click.echo(d.format(), err=True)
    for r in report.removed:
        if verbose or check:
            click.echo(f"{'would remove' if check else 'removed'} {r}", err=True)
    if check:
        for c in report.check_changes:
            click.echo(f"would change: {c}", err=True)
    summary = (f"{report.count('compiled')} compiled, {report.count('cached')} cached, "
               f"{report.failed} failed in {report.seconds:.2f} s")
    if report.bytes_saved is not None:
        base = report.bytes + report.bytes_saved
        pct = 100.0 * report.bytes_saved / base if base else 0.0
        summary += (f"; {report.bytes} bytes of SPIR-V, {report.bytes_saved} saved ({pct:.1f} %) against the "
                    "profile's default flags")
    if not quiet:
        slow = sorted((s for s in report.shaders if s.status == "compiled"), key=lambda s: -s.seconds)[:3]
        if slow:
            summary += "; slowest: " + ", ".join(
                f"{display(s.job.source)}{variant_tag(s.job.defines)} {s.seconds * 1000:.0f} ms" for s in slow)
    click.echo(summary, err=True)
    if report.identical:
        click.echo("identical SPIR-V: " + "; ".join(_identical(g, report.same_as) for g in report.identical),
                   err=True)


def _identical(group: list[str], same_as: dict[str, str]) -> str:
    """One group of outputs with the same SPIR-V, and what --scene made of it."""
    text = " = ".join(group)
    mapped = [o for o in group if o in same_as]
    if mapped:
        text += f" (--scene: one output, the manifest maps {', '.join(mapped)} to it)"
    return text
