"""The no-op fast path, as ninja and make have one: a ``build`` leaves the
record of what a no-op of the same invocation would print right after it
(builder/forecast.py: every shader served from the build index, every
failure from the content-hash cache, which keeps failures as ccache
does), and the next run of exactly the same invocation checks what that
depended on and, when nothing changed, replays that output and exit code,
before click or any build module is imported.

One record per command line and working folder, a marshal file in
``$TMPDIR/himalaya-shaderc-<uid>/noop/`` (the user's state folder, beside
the build server's sockets; 0700 and ours, or no record is trusted):

- the invocation: argv, the working folder, a digest of the whole
  environment, the interpreter and its ``sys.path``, the tool version;
- the real path of every path given on the command line or in the config
  (a symlink pointed elsewhere changes what the build reads);
- the stat signature (size, mtime_ns, ctime_ns, inode, device), or that it
  is absent, of every path the build depended on: the package's own files
  and ``sys.path``; where a config file could be found; the config file;
  every folder discovery listed (an added or removed shader changes its
  folder) and every symlink in them; every source, include, include probe,
  output, depfile, the output folder, the manifest, its depfile and lock,
  and the build index;
- what the no-op would print (its seconds left as a slot), its exit code,
  the line it would append to the cache's stats.log, the stamp it touches
  (after a success), and when the cache's LRU touch falls due.

git's racy-git rule decides how a path is checked: a stat too close to the
build's start to prove the file unchanged since the build read it
(cache.files.racy) does not stand for its content. Such a path is checked
by content when the build knows the XXH3 of the bytes it used or wrote
there (the outputs, their depfiles, the manifest, the index); the output
folder and the manifest's lock, whose content no answer depends on, by
inode; any other (a source or header edited a moment before the build, a
folder a file was just added to) leaves no record.

Nothing is recorded for a remote cache (a network answer), another engine
than the in-process one, --scene, or a terminal (a progress bar), or when
the forecast cannot be known. Anything unreadable is a miss: the normal
path runs.
"""
from __future__ import annotations

import marshal
import os
import sys
import time
from pathlib import Path

TYPE_CHECKING = False     # not typing's: importing typing costs the fast path milliseconds
if TYPE_CHECKING:
    from typing import Any, Callable

    from ..builder.runner import BuildReport, BuildSettings

FORMAT = 2       # 2: paths checked by content ("hash") or by inode ("same")
KEEP = 200            # records kept; writing one more drops the oldest
Sig = tuple[int, int, int, int, int]

# Stand-ins for the build's seconds (and the log line's time) while its
# output is rendered for the record; two renderings must agree around them.
_MARKS = ({"s": 9876543.210123, "t": 8765432100.5}, {"s": 8765431.109876, "t": 7654321099.25})

_invocation: tuple[Any, ...] | None = None    # set when run() asked, so that record() knows the process is the CLI


def _stat(path: str) -> Sig | None:
    """The signature of ``path`` (following links), None when absent."""
    try:
        st = os.stat(path)
    except (FileNotFoundError, NotADirectoryError):
        return None
    return (st.st_size, st.st_mtime_ns, st.st_ctime_ns, st.st_ino, st.st_dev)


def _state_dir() -> Path:
    return Path(os.environ.get("TMPDIR") or "/tmp") / f"himalaya-shaderc-{os.getuid()}" / "noop"


def _ours(folder: Path) -> bool:
    """Whether ``folder`` and its parent are real folders of ours that only
    we can enter (the build server's rule for the parent, its socket folder)."""
    import stat

    for f in (folder, folder.parent):
        st = os.lstat(f)
        if not stat.S_ISDIR(st.st_mode) or st.st_uid != os.getuid() or st.st_mode & 0o077:
            return False
    return True


def _ident(path: str) -> tuple[int, int] | None:
    """The inode and device of ``path``, None when absent."""
    s = _stat(path)
    return None if s is None else (s[3], s[4])


def _content(path: str) -> str | None:
    """The XXH3 of ``path``'s bytes (cache.files.file_digest), None when it cannot be read."""
    import xxhash

    try:
        with open(path, "rb") as f:
            return xxhash.xxh3_64_hexdigest(f.read())
    except OSError:
        return None


def _digest(words: list[str]) -> str:
    try:
        from _blake2 import blake2b      # what hashlib wraps, without hashlib's imports
    except ImportError:
        from hashlib import blake2b
    return blake2b("\0".join(words).encode("utf-8", "surrogateescape"), digest_size=16).hexdigest()


def _record_path(argv: list[str], cwd: str) -> Path:
    return _state_dir() / (_digest([str(FORMAT), cwd, *argv]) + ".noop")


def _fill(template: list[Any], values: dict[str, str]) -> str:
    return "".join(p if isinstance(p, str) else values[p[0]] for p in template)


def replay() -> int | None:
    """Replay the recorded no-op of this command line and return its exit
    code, or None when the normal path must run."""
    global _invocation
    started = time.perf_counter()
    argv = sys.argv[1:]
    if argv[:1] != ["build"]:
        return None
    try:
        cwd = os.getcwd()
    except OSError:
        return None
    from .. import __version__

    # the environment as a digest: the record holds no variable's value
    env = _digest([w for k, v in sorted(os.environ.items()) for w in (k, v)])
    _invocation = (argv, cwd, env, sys.executable, sys.version, sys.path, __version__)
    if os.isatty(1) or os.isatty(2):
        return None
    try:
        path = _record_path(argv, cwd)
        if not _ours(path.parent):
            return None
        rec = marshal.loads(path.read_bytes())
        if (rec["format"] != FORMAT or rec["invocation"] != _invocation or time.time_ns() >= rec["touch_due_ns"]
                or any(os.path.realpath(p) != r for p, r in rec["real"])
                or any(_stat(p) != s for p, s in rec["stat"]) or any(_ident(p) != s for p, s in rec["same"])
                or any(_content(p) != d for p, d in rec["hash"])):
            return None
        if rec["stamp"] is not None:
            stamp = Path(rec["stamp"])
            stamp.parent.mkdir(parents=True, exist_ok=True)
            stamp.touch()
        seconds = time.perf_counter() - started
        values = {"s2": f"{seconds:.2f}", "s6": repr(round(seconds, 6)), "s4": repr(round(seconds, 4)),
                  "t": repr(time.time())}
        if rec["log"] is not None:
            from ..cache.layout import append_stats_line

            append_stats_line(rec["log"][0], _fill(rec["log"][1], values).encode())
        out, err = _fill(rec["stdout"], values), _fill(rec["stderr"], values)
        code = rec["code"]
    except Exception:        # a record we cannot read or act on: the normal path decides
        return None
    try:
        if out and sys.stdout is not None:
            sys.stdout.write(out)
            sys.stdout.flush()
        if err and sys.stderr is not None:
            sys.stderr.write(err)
            sys.stderr.flush()
    except BrokenPipeError:
        sys.stderr.close()
        return 1
    return int(code)


# -- recording (after a full build; the build modules are loaded by then) --

def record(settings: BuildSettings, report: BuildReport, started_ns: int,
           show: Callable[[BuildReport], None]) -> None:
    """Write the record of the no-op that would follow this build when the
    fast path may replay it, else remove the last one (only the last build
    of an invocation is replayed); ``show`` prints a report, its failures
    included, as the build prints it. Never raises."""
    if _invocation is None:
        return          # not the console script's run()
    try:
        rec = _record(settings, report, started_ns, show)
        if rec is not None:
            _write(rec)
        else:
            os.unlink(_record_path(_invocation[0], _invocation[1]))
    except Exception:
        pass     # a record is an optimisation: without one the next no-op takes the normal path


def _record(settings: BuildSettings, report: BuildReport, started_ns: int,
            show: Callable[[BuildReport], None]) -> dict[str, Any] | None:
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
    return {"format": FORMAT, "invocation": _invocation, "touch_due_ns": noop["touch_due_ns"],
            "real": [(p, os.path.realpath(p)) for p in _given_paths(settings)], **checks,
            "stamp": str(settings.stamp) if settings.stamp is not None and code == 0 else None, "log": log,
            "stdout": stdout, "stderr": stderr, "code": code}


def _checks(stats: list[tuple[str, Sig | None]], digests: dict[str, str], started_ns: int,
            out_dir: Path) -> dict[str, list[Any]] | None:
    """How the replay checks each path: by its stat when that proves the
    content unchanged since the build began ("stat"), else by the XXH3 of
    the bytes the build used ("hash"), or by inode where no answer depends
    on the content ("same": the output folder, the manifest's lock); None
    when a path can be checked none of these ways."""
    from ..cache.files import racy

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


def _given_paths(settings: BuildSettings) -> list[str]:
    """Every path as given (command line, config file, defaults), to
    compare its real path: the sources, output, cache and config, each
    non-option word of the command line and value of ``--option=value``, and
    the path keys of the config file."""
    assert _invocation is not None
    given = [str(s) for s in settings.sources] + [str(settings.out_dir), str(settings.cache_dir)]
    for word in _invocation[0][1:]:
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

    paths: list[str] = [index]
    folders: list[str] = []
    _walk(os.path.dirname(package_init), set(), folders, paths, files=True)
    paths += [p for p in sys.path if p]
    out_dir = settings.out_dir.resolve()
    cache_dir = settings.cache_dir.resolve()
    # where find_project looks for a config file or a VCS root
    starts = [Path.cwd(), *(s.resolve() for s in settings.sources), settings.options.project_dir.resolve()]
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


def _write(rec: dict[str, Any]) -> None:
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
