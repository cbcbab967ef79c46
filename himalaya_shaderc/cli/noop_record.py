"""What the no-op record holds, written after a build (cli/noop.py replays
it): the forecast no-op's output rendered by build's own show(), and how
the replay checks each path it depends on. The build modules are loaded
by then; noop.py's replay side imports none of this."""
from __future__ import annotations

import marshal
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

from .noop import FORMAT, KEEP, Sig, _ours, _record_path, _stat, _state_dir

if TYPE_CHECKING:
    from ..builder.runner import BuildReport, BuildSettings

# Stand-ins for the build's seconds (and the log line's time) while its
# output is rendered for the record; two renderings must agree around them.
_MARKS = ({"s": 9876543.210123, "t": 8765432100.5}, {"s": 8765431.109876, "t": 7654321099.25})


def forecast_record(invocation: tuple[Any, ...], settings: BuildSettings, report: BuildReport, started_ns: int,
                    show: Callable[[BuildReport], None]) -> dict[str, Any] | None:
    """The record of the no-op the build's forecast (report.noop) says
    follows it, rendered by ``show``; None when it may not be replayed."""
    noop = report.noop
    if (noop is None or settings.remote or settings.engine != "glslang" or settings.scene is not None
            or os.isatty(1) or os.isatty(2)):
        return None
    import dataclasses

    # what the no-op prints; --check writes nothing, so its next run would say the same again
    then = dataclasses.replace(report, shaders=noop["shaders"], warnings=noop["warnings"])
    if not report.check:
        then = dataclasses.replace(then, removed=[], check_changes=[], manifest_changed=False)
    texts = [_rendered(then, marks, show) for marks in _MARKS]
    stdout = _template(texts[0][0], texts[1][0], {"s6": [repr(round(m["s"], 6)) for m in _MARKS]})
    stderr = _template(texts[0][1], texts[1][1], {"s2": [f"{m['s']:.2f}" for m in _MARKS]})
    log = None
    if noop["log"] is not None:
        import json

        from ..cache.layout import STATS_LOG

        lines = [json.dumps({"time": m["t"], **noop["log"], "seconds": round(m["s"], 4)}, sort_keys=True) + "\n"
                 for m in _MARKS]
        line = _template(lines[0], lines[1],
                         {"s4": [repr(round(m["s"], 4)) for m in _MARKS], "t": [repr(m["t"]) for m in _MARKS]})
        if line is None:
            return None
        log = (str(settings.cache_dir.resolve() / STATS_LOG), line)
    if stdout is None or stderr is None:
        return None
    checks = _checks(_depended_on(settings, then, noop["index"]), noop["digests"], started_ns,
                     settings.out_dir.resolve())
    if checks is None:
        return None
    code = then.return_code
    return {"format": FORMAT, "invocation": invocation, "touch_due_ns": noop["touch_due_ns"],
            "real": [(p, os.path.realpath(p)) for p in _given_paths(invocation[0], settings)], **checks,
            "stamp": str(settings.stamp) if settings.stamp is not None and code == 0 else None, "log": log,
            "stdout": stdout, "stderr": stderr, "code": code}


def _checks(stats: list[tuple[str, Sig | None]], digests: dict[str, str], started_ns: int,
            out_dir: Path) -> dict[str, list[Any]] | None:
    """How the replay checks each path: by its stat when that proves the
    content unchanged since the build began ("stat"), else by the XXH3 of
    the bytes the build used ("hash"), or by inode where no answer depends
    on the content ("same": the output folder, the manifest's lock); None
    when a path can be checked none of these ways."""
    from ..cache.racy import racy

    by_inode = {str(out_dir), str(out_dir / ".manifest.lock")}
    out: dict[str, list[Any]] = {"stat": [], "hash": [], "same": []}
    for p, s in stats:
        if s is None or not (racy(s[1], started_ns) or racy(s[2], started_ns)):
            out["stat"].append((p, s))
        elif p in digests:
            out["hash"].append((p, digests[p]))
        elif p in by_inode:
            out["same"].append((p, (s[3], s[4])))
        else:
            return None     # written a moment before the build, or while it ran: no stat stands for it
    return out


def _rendered(report: BuildReport, marks: dict[str, float], show: Callable[[BuildReport], None]) -> tuple[str, str]:
    """(stdout, stderr) of ``show`` for the report with the marked seconds."""
    import contextlib
    import dataclasses
    import io

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            show(dataclasses.replace(report, seconds=marks["s"]))
        except SystemExit:
            pass
    return out.getvalue(), err.getvalue()


def _template(a: str, b: str, slots: dict[str, list[str]]) -> list[Any] | None:
    """``a`` as text and slots, where ``b`` (the same output rendered with
    the other marks) differs only in the marks; None when they do not agree."""
    import re

    def split(text: str, i: int) -> list[Any]:
        marks = {v[i]: k for k, v in slots.items()}
        pattern = "|".join(re.escape(m) for m in sorted(marks, key=len, reverse=True))
        parts: list[Any] = []
        for j, piece in enumerate(re.split(f"({pattern})", text)):
            parts.append((marks[piece],) if j % 2 else piece)
        return parts

    one, two = split(a, 0), split(b, 1)
    return one if one == two else None


def _given_paths(argv: list[str], settings: BuildSettings) -> list[str]:
    """Every path as given (command line, config file, defaults), to
    compare its real path: the sources, output, cache and config, each
    non-option word of the command line and value of ``--option=value``, and
    the path keys of the config file."""
    given = [str(s) for s in settings.sources] + [str(settings.out_dir), str(settings.cache_dir)]
    for word in argv[1:]:
        if "=" in word and word.startswith("--"):
            given.append(word.split("=", 1)[1])
        elif not word.startswith("-"):
            given.append(word)
    config = settings.config_file
    if config is not None:
        import tomllib

        from ..options import PATH_KEYS

        table = tomllib.loads(config.read_text("utf-8"))
        if config.name == "pyproject.toml":
            table = table.get("tool", {}).get("himalaya-shaderc", {})
        for key in PATH_KEYS:
            values = table.get(key)
            for v in [values] if isinstance(values, str) else values if isinstance(values, list) else []:
                if isinstance(v, str):
                    given.append(os.path.join(config.parent, v))
    return [g for g in dict.fromkeys(given) if g]


def _depended_on(settings: BuildSettings, report: BuildReport, index: str) -> list[tuple[str, Sig | None]]:
    """The signature of every path the no-op's answer depends on."""
    from .. import __file__ as package_init
    from ..builder.outputs import MANIFEST
    from ..config import CONFIG_NAME, VCS_MARKERS
    from ..paths import lexical

    paths: list[str] = [index]
    folders: list[str] = []
    _walk(os.path.dirname(package_init), set(), folders, paths, files=True)
    paths += [p for p in sys.path if p]
    out_dir = settings.out_dir.resolve()
    cache_dir = settings.cache_dir.resolve()
    # where find_project looks for a config file or a VCS root
    # (as typed, and resolved)
    starts = [Path.cwd(), *(p for s in settings.sources for p in (lexical(s), s.resolve())),
              settings.options.project_dir, settings.options.project_dir.resolve()]
    if settings.config_file is not None:
        paths.append(str(settings.config_file))
        starts.append(settings.config_file.resolve().parent)
    for start in starts:
        for folder in [start, *start.parents]:
            paths += [str(folder / n) for n in (CONFIG_NAME, "pyproject.toml", *VCS_MARKERS)]
    for s in settings.sources:
        real = os.path.realpath(s)
        if os.path.isdir(real):
            _walk(real, {str(out_dir), str(cache_dir)}, folders, paths, files=False)
        else:
            paths.append(real)
    for r in report.shaders:
        paths += [str(r.job.source), str(r.output)] + ([str(r.output) + ".d"] if settings.depfile else [])
        paths += [str(p) for p in r.includes] + [str(p) for p in r.probes]
    # the manifest, its depfile, and its lock (a build creates it when it is missing)
    paths += [str(out_dir)] + [str(out_dir / n) for n in (MANIFEST, MANIFEST + ".d", ".manifest.lock")]
    return [(p, _stat(p)) for p in dict.fromkeys(folders + paths)]


def _walk(top: str, skip: set[str], folders: list[str], paths: list[str], files: bool) -> None:
    """Every folder under ``top`` but ``skip`` and ``__pycache__`` (into
    ``folders``), and every symlink and, with ``files``, every file (into ``paths``)."""
    stack = [top]
    while stack:
        folder = stack.pop()
        folders.append(folder)
        with os.scandir(folder) as it:
            for e in it:
                if e.is_symlink():
                    paths.append(e.path)
                elif e.is_dir():
                    if e.path not in skip and e.name != "__pycache__":
                        stack.append(e.path)
                elif files:
                    paths.append(e.path)


def write(rec: dict[str, Any]) -> None:
    """Store ``rec`` as its invocation's record; drop the oldest records past KEEP."""
    from ..cache.files import atomic_write

    folder = _state_dir()
    folder.parent.mkdir(mode=0o700, exist_ok=True)
    folder.mkdir(mode=0o700, exist_ok=True)
    if not _ours(folder):
        return
    argv, cwd = rec["invocation"][0], rec["invocation"][1]
    atomic_write(_record_path(argv, cwd), marshal.dumps(rec))
    names = os.listdir(folder)
    if len(names) > KEEP:
        old = sorted(names, key=lambda n: (_stat(str(folder / n)) or (0, 0))[1])
        for n in old[:len(names) - KEEP // 2]:
            try:
                os.unlink(folder / n)
            except OSError:
                pass
