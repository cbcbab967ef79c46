"""Permutations that change nothing: variants of one source that compile to
byte-identical SPIR-V (a define the shader never reads).

A build reports them; the cache keeps one blob for them (the entries'
``.spv`` files become hard links of one file); with ``--scene`` the build
writes one output per group and the manifest maps the others to it
(``"same_as"``)."""
from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, Callable, TypeVar

from .plan import ShaderJob

if TYPE_CHECKING:
    from .outcome import ShaderOutcome

T = TypeVar("T")

from ..cache.files import temp_path
from ..cache.layout import CacheLayout, key_dir_lock


def identical_groups(items: list[T], digest: Callable[[T], str | None],
                     job: Callable[[T], ShaderJob]) -> list[list[T]]:
    """Groups (two or more) of successful variants of one source and stage
    whose SPIR-V digests are equal, each in output order, sorted by their
    first output. ``digest`` gives an item's SPIR-V digest (None: it
    failed) and ``job`` its ShaderJob."""
    by: dict[tuple[str, str, str], list[T]] = {}
    for r in items:
        d = digest(r)
        j = job(r)
        if d is None or not j.defines:
            continue
        by.setdefault((str(j.source), j.stage.value, d), []).append(r)
    groups = [sorted(g, key=lambda r: job(r).output_rel) for g in by.values() if len(g) > 1]
    return sorted(groups, key=lambda g: job(g[0]).output_rel)


def share_blobs(cache_dir: Path, groups: list[list["ShaderOutcome"]]) -> None:
    """Make the cache entries of each group share one ``.spv`` file (hard
    links; every cache write replaces a file, so a link is never written
    through). Best effort: a file system without hard links keeps copies."""
    for g in groups:
        if all(o.report.from_index for o in g):
            continue        # served by the build index: shared when they were compiled
        keys = [o.key for o in g if o.key]
        if len(keys) < 2:
            continue
        layout = CacheLayout(cache_dir)
        first = layout.spv(keys[0])
        try:
            st = os.stat(first)
        except OSError:
            continue
        for k in keys[1:]:
            other = layout.spv(k)
            tmp = temp_path(other)
            # under the lock of its folder, and only over the same bytes: another
            # build (another header state) may have just written a result there
            with key_dir_lock(other.parent) as locked:
                try:
                    ost = os.lstat(other)
                    if (not locked or (ost.st_dev, ost.st_ino) == (st.st_dev, st.st_ino) or ost.st_size != st.st_size
                            or other.read_bytes() != first.read_bytes()):
                        continue
                    os.link(first, tmp)
                    os.replace(tmp, other)
                except OSError:
                    try:
                        os.unlink(tmp)
                    except OSError:
                        pass
