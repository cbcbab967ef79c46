"""``himalaya-shaderc cache stats|trim|clear|verify``."""
from __future__ import annotations

import contextlib
import datetime
import json
import sys
from pathlib import Path
from typing import Any

import click

from ..errors import EXIT_FAILED, EXIT_OK
from . import CACHE_EXIT_TABLE, CACHE_GROUP_EXIT_TABLE, VERIFY_EXIT_TABLE, main
from .output import fail_with

json_option = click.option("--json", "as_json", is_flag=True, help="one JSON document on stdout")
VERIFY_LISTED = 20      # bad entries `cache verify` names one by one

cache_dir_option = click.option("--cache-dir", type=click.Path(path_type=Path),
                                help="cache folder [as for build: config file, else cache/]")


@contextlib.contextmanager
def _clean_errors():  # type: ignore[no-untyped-def]
    """A config error, or a cache folder we may not change, is a message
    and exit 2, never a traceback."""
    from ..errors import EnvironmentError_, HimalayaError

    try:
        yield
    except HimalayaError as e:
        fail_with(e)
    except OSError as e:
        what = f"cannot remove {e.filename}" if e.filename else "cannot change the cache"
        fail_with(EnvironmentError_(f"{what}: {e.strerror or e}",
                                    hint="the cache folder must be writable by you (or pass --cache-dir)"))


def _dir(cache_dir: Path | None, adopt: bool = True) -> Path:
    """The cache folder of this command; exit 2 naming it when it is none
    (a typo, or a folder that holds other things). ``adopt``: tag an
    untagged cache made before the tag (not for ``stats``, which writes
    nothing)."""
    from ..cache.layout import not_a_cache
    from ..config import merged
    from ..errors import UsageError

    cfg, _ = merged({"cache_dir": str(cache_dir) if cache_dir else None}, Path.cwd())
    folder = Path(cfg["cache_dir"])
    why = not_a_cache(folder, adopt=adopt)
    if why is not None:
        raise UsageError(f"{folder}: {why}", hint="pass --cache-dir with the folder a build uses as its cache "
                                                  "(the config file's cache_dir, else cache/)")
    return folder


def _when(t: float | None) -> str:
    return datetime.datetime.fromtimestamp(t).strftime("%Y-%m-%d %H:%M:%S") if t else "-"


@main.group(epilog=CACHE_GROUP_EXIT_TABLE, short_help="Inspect and bound the shader cache.")
def cache() -> None:
    """Inspect and bound the shader cache."""


@cache.command(epilog=CACHE_EXIT_TABLE)
@cache_dir_option
@json_option
def stats(cache_dir: Path | None, as_json: bool) -> None:
    """Entries, bytes, hit rate of the last runs, oldest and newest entry."""
    from ..cache import manage

    with _clean_errors():
        d = _dir(cache_dir, adopt=False)
        s = manage.stats(d)
    if as_json:
        click.echo(json.dumps(s, indent=1))
        return
    rate = f"{100 * s['hit_rate']:.1f} %" if s["hit_rate"] is not None else "-"
    lines = [f"cache:     {d}", f"entries:   {s['entries']} (plus {s['records']} record{'' if s['records'] == 1 else 's'} of build "
             "indexes, pipeline verdicts and reflection)",
             f"bytes:     {s['bytes']} ({manage.human_size(s['bytes'])})",
             f"last runs: {s['runs']}: {s['index_hits'] + s['hits']} hits ({s['index_hits']} build index, "
             f"{s['hits'] - s['remote_hits']} disk, {s['remote_hits']} remote), {s['misses']} misses, hit rate {rate}, "
             f"{s['rejected']} rejected, {s['stored']} stored",
             f"oldest:    {_when(s['oldest'])}", f"newest:    {_when(s['newest'])}"]
    if s["remote_hits"] or s["remote_misses"] or s["remote_errors"] or s["remote_rejected"] or s["remote_stale"]:
        lines.append(f"remote:    {s['remote_hits']} hits, {s['remote_misses']} misses, {s['remote_errors']} errors, "
                     f"{s['remote_stale']} stale (other inputs), {s['remote_rejected']} rejected (did not check out), "
                     f"{s['remote_bytes_in']} bytes in, "
                     f"{s['remote_bytes_out']} bytes out")
    click.echo("\n".join(lines))


@cache.command(epilog=CACHE_EXIT_TABLE)
@cache_dir_option
@click.option("--max-size", required=True, metavar="SIZE", help="bytes, or with a K, M, G or T suffix (200K, 2G)")
@json_option
def trim(cache_dir: Path | None, max_size: str, as_json: bool) -> None:
    """Evict least recently used entries until the cache fits SIZE."""
    from ..cache import manage
    from ..config import parse_size

    with _clean_errors():
        limit = parse_size(max_size)
        got = manage.trim(_dir(cache_dir), limit)
    _out(got, as_json, f"removed {_removed(got)}, freed {manage.human_size(got['freed'])}; "
                       f"the cache now holds {manage.human_size(got['size'])}")


@cache.command(epilog=CACHE_EXIT_TABLE)
@cache_dir_option
@json_option
def clear(cache_dir: Path | None, as_json: bool) -> None:
    """Remove every cache entry."""
    from ..cache import manage

    with _clean_errors():
        got = manage.clear(_dir(cache_dir))
    _out(got, as_json, f"removed {_removed(got)}, freed {manage.human_size(got['freed'])}")


@cache.command(epilog=VERIFY_EXIT_TABLE)
@cache_dir_option
@json_option
def verify(cache_dir: Path | None, as_json: bool) -> None:
    """Check every entry's integrity; remove the bad ones. Exit 1 if any was bad."""
    from ..cache import manage

    with _clean_errors():
        got = manage.verify(_dir(cache_dir))
    shown = got["bad"][:VERIFY_LISTED]
    records = got["records"]
    lines = [f"checked {_count(got['checked'] - records, 'entry', 'entries')} and "
             f"{_count(records, 'record', 'records')}, removed {_count(got['removed'], 'bad entry', 'bad entries')}"]
    lines += [f"  {b['key']}" + (f" ({b['source']})" if b["source"] else "") + f": {b['reason']}" for b in shown]
    if len(got["bad"]) > len(shown):
        lines.append(f"  and {len(got['bad']) - len(shown)} more (--json lists them all); by reason:")
        lines += [f"  {n} x {r}" for r, n in sorted(got["reasons"].items())]
    foreign = got["not_cache_files"]
    if foreign:
        more = f" and {len(foreign) - VERIFY_LISTED} more" if len(foreign) > VERIFY_LISTED else ""
        lines.append(f"left alone, not cache files: {', '.join(foreign[:VERIFY_LISTED])}{more}")
    if got["removed"]:
        lines.append("the next build compiles their shaders again")
    _out(got, as_json, "\n".join(lines))
    sys.exit(EXIT_FAILED if got["removed"] else EXIT_OK)


def _removed(got: dict[str, Any]) -> str:
    """What trim or clear removed: "3 entries and 1 record"."""
    return f"{_count(got['removed'], 'entry', 'entries')} and {_count(got['records'], 'record', 'records')}"


def _count(n: int, one: str, many: str) -> str:
    """``n`` and the noun that goes with it: "1 entry", "3 entries"."""
    return f"{n} {one if n == 1 else many}"


def _out(got: dict[str, Any], as_json: bool, text: str) -> None:
    click.echo(json.dumps(got, indent=1) if as_json else text)
