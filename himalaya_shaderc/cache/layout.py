"""Where everything lives inside a cache folder: the one owner of its layout.

::

    <cache>/<key[:2]>/<key>.spv, <key>.meta      a key's newest result
    <cache>/<key[:2]>/<key>.<n>.spv, .meta       its older results (n < SLOTS)
    <cache>/<key[:2]>/.<name>.hsc-<hex>.tmp      a write in progress (or a killed writer's debris)
    <cache>/CACHEDIR.TAG                         marks the folder as our cache (bford.info/cachedir)
    <cache>/stats.log                            one JSON line per build
    <cache>/builds/<16 hex>.json                 build indexes
    <cache>/pipelines/<key[:2]>/<key>.json       a pipeline's verdict
    <cache>/pipelines/device-<hex>.json, timings.json
    <cache>/reflect/...                          reflection records
    <cache>/remote/                              kept for the layout; the remote tier writes nothing here

The auxiliary folders hold small JSON records that ``cache trim`` ages out
with the entries and ``cache clear`` removes: exactly the names in
``RECORDS``; any other file there is someone else's and left alone.

A folder is a cache only when it holds our ``CACHEDIR.TAG`` (the Cache
Directory Tagging standard that ccache and cargo follow; backup tools skip
such folders). A build writes it into a folder it makes, and adopts a
folder without it that holds nothing but files of this layout (a cache
made before the tag), or nothing at all (the repository's ``cache/`` with
its ``.gitkeep``). Anything else, such as a
project folder given as ``--cache-dir`` by mistake, is refused before
anything in it is written or removed (``not_a_cache``).
"""
from __future__ import annotations

import contextlib
import fcntl
import os
import re
from pathlib import Path
from typing import Iterator

from .files import atomic_write, is_temp_name

SLOTS = 4   # results kept per key: one per include set, newest first (ccache's direct-mode manifest)
STATS_LOG = "stats.log"
TAG = "CACHEDIR.TAG"
TAG_SIGNATURE = b"Signature: 8a477f597d28d172789f06886806bc55"
TAG_OURS = b"created by himalaya-shaderc"
TAG_TEXT = (TAG_SIGNATURE + b"\n# This file is a cache directory tag " + TAG_OURS + b".\n"
            b"# cache trim, clear and verify change only folders that hold it.\n"
            b"# For information about cache directory tags, see https://bford.info/cachedir/\n")
PLACEHOLDERS = (".gitkeep", ".gitignore")   # what a version-controlled empty cache folder holds
ENTRY_SUFFIXES = ("meta", "spv")
AUX_DIRS = ("builds", "pipelines", "reflect", "remote")
DEFAULT_DIR = "cache"     # the cache folder's name inside a project, when none is given


def append_stats_line(path: str | Path, line: bytes) -> None:
    """Append one line to a stats log: one O_APPEND write, so concurrent
    builds never interleave within a line; never through a link (someone
    else's file in a shared cache); errors ignored (the log is a record,
    never a reason to fail a build)."""
    try:
        fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC, 0o666)
        try:
            os.write(fd, line)
        finally:
            os.close(fd)
    except OSError:
        pass


@contextlib.contextmanager
def key_dir_lock(key_dir: Path, shared: bool = False) -> Iterator[bool]:
    """Hold a lock on the folder of entries ``key_dir`` (flock on the folder
    itself, so no lock file joins the layout): exclusive for whoever changes
    a slot pair (a write with its shift down, a removal), ``shared`` for a
    reader that must see pairs whole. Yields False, holding nothing, when
    the folder is missing, is a link, or cannot be locked."""
    try:
        fd = os.open(key_dir, os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW | os.O_CLOEXEC)
    except OSError:
        yield False
        return
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_SH if shared else fcntl.LOCK_EX)
        except OSError:
            yield False
            return
        yield True
    finally:
        os.close(fd)     # closing the last descriptor releases the lock


def is_key_dir(name: str) -> bool:
    """Whether ``name`` is a folder of entries (the key's first two hex digits)."""
    return len(name) == 2 and all(c in "0123456789abcdef" for c in name)


# a slot's file, slot 0 unnumbered; keys of format 2 (XXH3-128) had 32 digits, and are
# still ours to judge and remove (cache verify removes them, trim ages them out)
_ENTRY_FILE = re.compile(rf"[0-9a-f]{{32}}(?:[0-9a-f]{{32}})?(\.[1-{SLOTS - 1}])?\.(spv|meta)")


def is_temp_file(name: str) -> bool:
    """Whether ``name`` is one of our writes in progress (or a killed
    writer's debris): exactly the names ``files.temp_path`` makes."""
    return is_temp_name(name)


def is_entry_file(key_dir: str, name: str) -> bool:
    """Whether ``name`` in the folder of entries ``key_dir`` is ours: a
    slot's ``.spv`` or ``.meta`` of a key that starts with ``key_dir``, or a
    temp file. Anything else there is left alone."""
    return is_temp_file(name) or (_ENTRY_FILE.fullmatch(name) is not None and name.startswith(key_dir))


# a content digest in a record's name: BLAKE3 (64 digits), or XXH3-128 (32) in a cache before format 3
_DIGEST = "[0-9a-f]{32}(?:[0-9a-f]{32})?"
# the records of each auxiliary folder, by path relative to it: exactly the names their writers make
RECORDS = {
    # builder/index.py: the XXH3-64 of the output folder
    "builds": re.compile(r"[0-9a-f]{16}\.json"),
    # pipelines/results.py: a verdict under its key's first two digits, a driver by environment
    # fingerprint (XXH3-128), the driver timings
    "pipelines": re.compile(r"(?P<d>[0-9a-f]{2})/(?P=d)[0-9a-f]{30}(?:[0-9a-f]{32})?\.json"
                            r"|device-[0-9a-f]{32}\.json|timings\.json"),
    # pipelines/reflect.py and reflection.py: by module digest; a variant's `reflect` entry under
    # the first 16 digits of its build's fingerprint, at its output's path (which ends in .spv)
    "reflect": re.compile(rf"{_DIGEST}\.json|{_DIGEST}\.cross\.json"
                          r"|entries/[0-9a-f]{16}/(?:[^/]+/)*[^/]+\.spv\.json"),
    # the remote tier keeps nothing on disk: no file there is ours
    "remote": re.compile(r"(?!)"),
}


def is_aux_file(kind: str, rel: str) -> bool:
    """Whether ``rel`` (a path with "/", relative to the auxiliary folder
    ``kind``) is ours: a record named as its writer names it, or a temp file."""
    return is_temp_file(rel.rsplit("/", 1)[-1]) or RECORDS[kind].fullmatch(rel) is not None


def is_cache_file(rel: str) -> bool:
    """Whether the file ``rel`` (a path with "/", relative to the cache
    folder) is one of the cache's own: the only files a cache command
    removes or counts."""
    top, _, rest = rel.partition("/")
    if not rest:
        return top in (STATS_LOG, TAG) or top in PLACEHOLDERS or is_temp_file(top)
    if is_key_dir(top):
        return "/" not in rest and is_entry_file(top, rest)
    return top in AUX_DIRS and is_aux_file(top, rest)


def foreign_files(root: Path) -> list[str]:
    """Files in the cache folder ``root`` that are not the cache's
    (relative, with "/"), sorted: no cache command removes them."""
    out: list[str] = []
    for folder, _, names in os.walk(root):
        rel = Path(folder).relative_to(root)
        out.extend(r for r in ((rel / n).as_posix() for n in names) if not is_cache_file(r))
    return sorted(out)


def _tag_of(root: Path) -> bytes | None:
    """The start of ``root``'s CACHEDIR.TAG (never through a link), None when there is none."""
    try:
        fd = os.open(root / TAG, os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC)
    except OSError:
        return None
    try:
        return os.read(fd, 4096)
    except OSError:
        return None
    finally:
        os.close(fd)


def _is_ours_at_top(name: str, is_dir: bool) -> bool:
    """Whether a top-level entry ``name`` of a cache folder is of our layout."""
    if is_dir:
        return is_key_dir(name) or name in AUX_DIRS
    return name in (STATS_LOG, TAG) or is_temp_file(name)


def not_a_cache(root: Path, adopt: bool = False) -> str | None:
    """Why ``root`` is no cache folder a command may use (None when it is
    one): it is missing or not a folder, its CACHEDIR.TAG is another
    tool's, or it has no tag and holds a name our layout does not make at
    its top (a cache made before the tag holds only those, or nothing but
    a placeholder such as ``.gitkeep``).
    ``adopt``: write our tag into a folder adopted so (a command that
    changes the cache; a failure to write it is left to the writes that
    follow)."""
    if not root.exists():
        return "no cache folder"
    if not root.is_dir():
        return "is not a folder"
    tag = _tag_of(root)
    if tag is not None:
        if tag.startswith(TAG_SIGNATURE) and TAG_OURS in tag:
            return None
        return (f"does not look like a himalaya-shaderc cache: its {TAG} is another tool's, not ours; "
                "this cache folder belongs to that tool")
    try:
        top = [(d.name, d.is_dir(follow_symlinks=False)) for d in os.scandir(root)]
    except OSError as e:
        return f"cannot be read ({e.strerror})"
    other = sorted(n for n, is_dir in top if n not in PLACEHOLDERS and not _is_ours_at_top(n, is_dir))
    if not other:   # a cache made before the tag holds only files this layout names
        other = foreign_files(root)
    if other:
        shown = ", ".join(other[:3]) + (" ..." if len(other) > 3 else "")
        return (f"does not look like a himalaya-shaderc cache (no {TAG} of ours, and it holds {shown}); "
                "only a folder tagged as our cache, or one that holds nothing else, is used as one")
    if adopt:
        write_tag(root)
    return None


def write_tag(root: Path) -> None:
    """Mark ``root`` as our cache: its CACHEDIR.TAG, written atomically (a
    build starting beside this one never reads half a tag). Errors are
    ignored: a folder we cannot write into is found out by the writes that
    follow."""
    try:
        atomic_write(root / TAG, TAG_TEXT, inside=root)
    except OSError:
        pass


def claim(root: Path) -> str | None:
    """Make the cache folder ``root`` ready for a build: made and tagged
    when missing, adopted when ``not_a_cache`` allows. Returns why it is no
    cache of ours, or None (also when it cannot be made or is a file: the
    build's writes then warn that the cache is not writable)."""
    if not root.exists():
        try:
            root.mkdir(parents=True, exist_ok=True)
        except OSError:
            return None
    if not root.is_dir():
        return None     # a file in its place: the writes warn that the cache is not writable, as for a read-only one
    return not_a_cache(root, adopt=True)


def slot_stem(key: str, slot: int = 0) -> str:
    """The file name, less its suffix, of ``key``'s result in ``slot``."""
    return key if slot == 0 else f"{key}.{slot}"


class CacheLayout:
    """The paths inside one cache folder ``root``."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)

    def key_dir(self, key: str) -> Path:
        return self.root / key[:2]

    def entry(self, key: str, slot: int = 0) -> tuple[Path, Path]:
        """The ``.spv`` and ``.meta`` of ``key``'s result in ``slot``."""
        d = self.key_dir(key)
        stem = slot_stem(key, slot)
        return d / f"{stem}.spv", d / f"{stem}.meta"

    def spv(self, key: str, slot: int = 0) -> Path:
        return self.entry(key, slot)[0]

    def meta(self, key: str, slot: int = 0) -> Path:
        return self.entry(key, slot)[1]

    @property
    def stats_log(self) -> Path:
        return self.root / STATS_LOG

    @property
    def builds(self) -> Path:
        """The folder of build indexes."""
        return self.root / "builds"

    @property
    def pipelines(self) -> Path:
        """The folder of pipeline verdicts, device fingerprints and timings."""
        return self.root / "pipelines"

    def pipeline_verdict(self, key: str) -> Path:
        """The recorded verdict of the pipeline whose key is ``key``."""
        return self.pipelines / key[:2] / f"{key}.json"

    @property
    def reflect(self) -> Path:
        """The folder of reflection records."""
        return self.root / "reflect"

    @property
    def remote(self) -> Path:
        """The folder of the remote tier's records."""
        return self.root / "remote"

    def aux_dirs(self) -> list[Path]:
        return [self.root / name for name in AUX_DIRS]


def default_cache_dir(project_dir: Path) -> Path:
    """The cache folder of a project that names none."""
    return Path(project_dir) / DEFAULT_DIR
