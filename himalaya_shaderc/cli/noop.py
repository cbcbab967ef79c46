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
  environment but bash's ``$_``, the interpreter and its ``sys.path``, the tool version;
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
(cache.racy) does not stand for its content. Such a path is checked
by content when the build knows the XXH3 of the bytes it used or wrote
there (the outputs, their depfiles, the manifest and its depfile, the index); the output
folder and the manifest's lock, whose content no answer depends on, by
inode; any other (a source or header edited a moment before the build, a
folder a file was just added to) leaves no record. A replay that finds a
path it checked by content now old enough for its stat (taken before the
read) to stand for those bytes rewrites the record to check it by stat, as
git refreshes its index, so a settled replay reads no file.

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

    # the environment as a digest: the record holds no variable's value; bash's $_ (the
    # program it ran: /usr/bin/time for `time himalaya-shaderc`) is no input of a build
    env = _digest([w for k, v in sorted(os.environ.items()) if k != "_" for w in (k, v)])
    _invocation = (argv, cwd, env, sys.executable, sys.version, sys.path, __version__)
    if os.isatty(1) or os.isatty(2):
        return None
    try:
        path = _record_path(argv, cwd)
        if not _ours(path.parent):
            return None
        rec = marshal.loads(path.read_bytes())
        now = time.time_ns()
        if (rec["format"] != FORMAT or rec["invocation"] != _invocation or now >= rec["touch_due_ns"]
                or any(os.path.realpath(p) != r for p, r in rec["real"])
                or any(_stat(p) != s for p, s in rec["stat"]) or any(_ident(p) != s for p, s in rec["same"])):
            return None
        settled = _hashed(rec["hash"], now)
        if settled is None:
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
    if settled:
        _settle(path, rec, settled)
    return int(code)


def _hashed(entries: list[tuple[str, str]], now: int) -> list[tuple[str, Sig]] | None:
    """Whether every path checked by content still holds the bytes the
    build used: None if one does not, else the stat of each whose stat,
    taken before it was read, is now old enough to stand for that content."""
    from ..cache.racy import racy

    settled = []
    for p, d in entries:
        s = _stat(p)
        if s is None or _content(p) != d:
            return None
        if not (racy(s[1], now) or racy(s[2], now)):
            settled.append((p, s))
    return settled


def _settle(path: Path, rec: dict[str, Any], settled: list[tuple[str, Sig]]) -> None:
    """Rewrite the record with ``settled`` checked by stat from now on (git
    refreshing its index): the next replay reads none of them."""
    done = {p for p, _ in settled}
    rec = dict(rec, hash=[(p, d) for p, d in rec["hash"] if p not in done], stat=rec["stat"] + settled)
    tmp = path.with_name(f".{path.name}.hsc-{os.urandom(6).hex()}.tmp")    # cache.files.temp_path, without its imports
    try:
        tmp.write_bytes(marshal.dumps(rec))
        os.replace(tmp, path)
    except OSError:
        try:
            os.unlink(tmp)
        except OSError:
            pass


# -- recording (after a full build; the build modules are loaded by then): noop_record.py --

def record(settings: BuildSettings, report: BuildReport, started_ns: int,
           show: Callable[[BuildReport], None]) -> None:
    """Write the record of the no-op that would follow this build when the
    fast path may replay it, else remove the last one (only the last build
    of an invocation is replayed); ``show`` prints a report, its failures
    included, as the build prints it. Never raises."""
    if _invocation is None:
        return          # not the console script's run()
    try:
        from .noop_record import forecast_record, write

        rec = forecast_record(_invocation, settings, report, started_ns, show)
        if rec is not None:
            write(rec)
        else:
            os.unlink(_record_path(_invocation[0], _invocation[1]))
    except Exception:
        pass     # a record is an optimisation: without one the next no-op takes the normal path
