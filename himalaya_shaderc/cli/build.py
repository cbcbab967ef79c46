"""``himalaya-shaderc build``."""
from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path
from typing import Any

import click

from ..options import BUILD_CLI, REMOTE_KEY_OPTIONS
from ..stages import ShaderStage
from . import EXIT_TABLE, main
from .options import common_build_options
from .output import diagnostic, fail_with, fancy, json_lines, printable, shared_failure, warn


def settings_from(given: dict[str, Any], check: bool = False, werror: bool = False) -> Any:
    """The BuildSettings of a build, watch or reflect command line: ``given``
    holds the command's values of the option table's rows (None or empty
    when not passed), merged over the config file and the defaults."""
    from ..builder.runner import BuildSettings
    from ..compile.types import CompileOptions
    from ..config import merged, parse_define, parse_size, permutation_axes

    cwd = Path.cwd()
    src = given["src"]
    cli = {o.key: _as_config(given.get(o.key)) for o in BUILD_CLI if o.in_config}
    cli["define"] = [parse_define(d) for d in given["define"]]
    start = Path(src[0]) if src else cwd
    cfg, config_path = merged(cli, cwd, start if start.is_dir() else start.parent, given["config_file"],
                              given["project_dir"])
    scene_path = Path(cfg["scene"]) if cfg["scene"] else None
    sources = [Path(s) for s in cfg["src"]]
    if scene_path is not None and not src:
        sources = [scene_path.parent]
    from ..paths import lexical

    roots = [lexical(i) for i in cfg["include"]]
    for n, r in enumerate(roots):
        if not r.is_dir():
            from ..config import config_error
            from ..errors import UsageError

            raise (config_error(cfg, "include", lambda v: f"{v if isinstance(v, str) else v[n]}: not a folder")
                   or UsageError(f"-I {r}: not a folder"))
    # glslc's order: a shader's own source root, then each -I in order; the
    # build-wide roots (every SRC's, then -I) serve callers without a job
    from ..builder.plan import arrange_sources

    sources, tree_roots, arranged = arrange_sources(sources, [Path(t) for t in cfg["trees"]])
    src_roots = [tree_roots.get(s) or (lexical(s) if s.is_dir() else lexical(s).parent) for s in sources]
    options = dataclasses.replace(CompileOptions.from_config(cfg, dict.fromkeys(src_roots + roots), cfg["project_dir"]),
                                  extra_roots=tuple(roots))     # each job's own roots: plan.job_options
    stage = given["stage"]
    return BuildSettings(sources=sources, out_dir=Path(cfg["out"]), cache_dir=Path(cfg["cache_dir"]),
                         options=options, engine=cfg["engine"], jobs=cfg["jobs"],
                         keep_going=cfg["keep_going"], check=check, depfile=bool(cfg["depfile"]),
                         scene=scene_path, permutations=permutation_axes(cfg["permutations"]),
                         max_variants=cfg["max_variants"], compile_timeout=float(cfg["compile_timeout"]),
                         compile_memory=parse_size(cfg["compile_memory"]),
                         max_size=parse_size(cfg["max_size"]), remote=cfg["remote"] or None,
                         remote_read_only=bool(cfg["remote_read_only"]), remote_timeout=float(cfg["remote_timeout"]),
                         remote_budget=float(cfg["remote_budget"]),
                         remote_namespace=cfg["remote_namespace"],
                         remote_keys={k: Path(cfg[k]) for k in REMOTE_KEY_OPTIONS if cfg[k]},
                         werror=werror,
                         depfile_absolute=bool(src) and all(Path(s).is_absolute() for s in src),
                         stamp=given["stamp"], config_file=config_path, rules=cfg["files"],
                         stage=ShaderStage(stage) if stage else None, output_names=cfg["output_names"],
                         report_size=bool(given["report_size"]), notes=cfg["notes"] + arranged,
                         tree_roots=tree_roots, trees=[lexical(t) for t in cfg["trees"]],
                         allow_outside_sources=bool(cfg["allow_outside_sources"]))


def _as_config(value: Any) -> Any:
    """A click value as config.merged takes the command line's: paths as
    text, repeated options as lists."""
    if isinstance(value, tuple):
        return [_as_config(v) for v in value]
    return str(value) if isinstance(value, Path) else value


@main.command(epilog=EXIT_TABLE, short_help="Compile every shader under SRC (default shaders/) to SPIR-V.")
@common_build_options
@click.option("--check", is_flag=True,
              help="write nothing; exit 1 if any output or manifest entry would change or be removed, 3 if a "
                   "shader fails")
@click.option("--Werror", "werror", is_flag=True,
              help="a shader with a warning fails (exit 1) and keeps its last good output")
def build(as_json: bool, quiet: bool, verbose: bool, check: bool, werror: bool, **given: Any) -> None:
    """Compile every shader under SRC (default shaders/) to SPIR-V."""
    from ..builder.runner import display, run_build
    from ..errors import HimalayaError

    started_ns = time.time_ns()      # what the no-op record trusts is older than this by the racy window
    try:
        settings = settings_from(given, check, werror)
        bar = _bar() if fancy() and not as_json and not quiet else None
        task = bar.add_task("compiling", total=None, rate="") if bar is not None else None
        started = time.perf_counter()
        printed: set[tuple[object, ...]] = set()

        def progress(r, done: int, total: int) -> None:  # type: ignore[no-untyped-def]
            if r.status == "failed" and not as_json:
                _print_failure(r, printed)   # as it happens, not with the summary
            if bar is not None:
                rate = done / max(time.perf_counter() - started, 1e-6)
                bar.update(task, completed=done, total=total, rate=f"{rate:.0f} shaders/s")

        from . import output

        if bar is not None:
            bar.start()
            output.live_console = bar.console
        try:
            report = run_build(settings, progress=progress)
        finally:
            if bar is not None:
                bar.stop()
                output.live_console = None
    except HimalayaError as e:
        if as_json:
            click.echo(json.dumps({"error": str(e)}))
        fail_with(e)
        return

    def show(report, failures: bool = False) -> None:  # type: ignore[no-untyped-def]
        """The report as a build prints it; ``failures``: with each
        failure, which a build prints as it happens, in job order."""
        if as_json:
            click.echo(json_lines(report.to_json()))
            for w in report.warnings:
                warn(w)
        else:
            if failures:
                shown: set[tuple[object, ...]] = set()
                for s in report.shaders:
                    if s.status == "failed":
                        _print_failure(s, shown)
            print_report(report, quiet, verbose, check)

    show(report)
    from .noop import record

    record(settings, report, started_ns, lambda r: show(r, failures=True))
    sys.exit(report.return_code)


def _bar():  # type: ignore[no-untyped-def]
    """The terminal's progress bar: done/total, rate and time left."""
    from .output import progress_bar

    return progress_bar()


def _diagnostic_key(d) -> tuple[object, ...]:  # type: ignore[no-untyped-def]
    return (d.file, d.line, d.severity, d.message)


def _print_failure(s, printed: set[tuple[object, ...]]) -> None:  # type: ignore[no-untyped-def]
    """A failed shader's diagnostics, each printed once per build: a typo
    in a header that several shaders include is one report (print_report
    lists the shaders it failed)."""
    from ..builder.runner import display

    new = [d for d in s.diagnostics if _diagnostic_key(d) not in printed]
    for d in new:
        printed.add(_diagnostic_key(d))
        diagnostic(d.file, d.line, d.severity, d.message, d.chain, d.source_line)
    if not s.diagnostics:
        diagnostic(str(s.job.source), None, "error", "failed", [])
    if s.job.defines and (new or not s.diagnostics):     # a variant: which defines it was built with
        defines = " ".join(n if v is None else f"{n}={json.dumps(v) if not v or v.split() != [v] else v}"
                           for n, v in s.job.defines)
        click.echo(printable(f"  in the variant {defines} of {display(s.job.source)}"), err=True)


def print_report(report, quiet: bool, verbose: bool, check: bool) -> None:  # type: ignore[no-untyped-def]
    """The end of a build (each failure was printed when it happened)."""
    from ..builder.plan import variant_tag
    from ..builder.runner import display

    for w in report.warnings:
        warn(w)
    # One error, one report: a diagnostic that several shaders share was
    # printed once, when it happened; say which shaders it failed.
    shared: dict[tuple[object, ...], list[object]] = {}
    for s in report.shaders:
        if s.status == "failed":
            for d in s.diagnostics:
                shared.setdefault(_diagnostic_key(d), []).append(s)
    for (file, line, severity, _), failed in shared.items():
        if len(failed) > 1:
            names = [display(x.job.source) + variant_tag(x.job.defines) for x in failed]  # type: ignore[attr-defined]
            where = display(file) + (f":{line}" if line else "") if file else "(no file)"
            shared_failure(where, str(severity), names)
    for s in report.shaders:
        failed = s.status in ("failed", "skipped")     # their diagnostics were printed when they failed
        if verbose:
            click.echo(f"{s.status:9} {display(s.job.source)}{variant_tag(s.job.defines)}"
                       + ("" if failed else f" ({s.seconds * 1000:.1f} ms)"), err=True)
        if failed:
            continue
        if not quiet:       # warnings, as every compiler shows them
            for d in s.diagnostics:
                diagnostic(d.file, d.line, d.severity, d.message, d.chain, d.source_line)
    for r in report.removed:
        if check:
            click.echo(f"would remove: {report.output_shown(r)}", err=True)
        elif verbose:
            click.echo(f"{'removed':9} {report.output_shown(r)}", err=True)
    if check:
        for c in report.check_changes:
            click.echo(f"would change: {report.output_shown(c)}", err=True)
    if quiet and report.return_code == 0:
        return      # -q: nothing on success
    # every warning printed above: the tool's own, then the compiler's
    # (a failed shader's were printed when it failed; the others' unless -q)
    n = len(report.warnings) + sum(1 for s in report.shaders for d in s.diagnostics if d.severity == "warning"
                                   and (s.status == "failed" or not quiet))
    summary = (f"{report.count('compiled')} compiled, {report.count('cached')} cached, "
               f"{report.failed} failed, " + (f"{report.count('skipped')} skipped (--fail-fast), "
                                               if report.count("skipped") else "")
               + (f"{len(report.removed)} {'would be removed' if check else 'removed'}, " if report.removed else "")
               + f"{n} warning{'' if n == 1 else 's'} in {report.seconds:.2f} s")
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
