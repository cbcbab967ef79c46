"""A variant: one source compiled with a set of extra defines.

The one owner of the define order, of how defines of one name combine
(the last one wins, as with glslc's ``-D``), and of a variant's two names:

    output_tag  the part of an output file name that tells variants apart
                (``bloom.comp.glsl`` + ``.A-1.B`` + ``.spv``), rules in plan.py
    label       a name for people and pipeline files: ``bloom.comp.glsl[A=1,B]``

Defines are (name, value) pairs, value None for a define without one.
"""
from __future__ import annotations

import re
from typing import Iterable, Sequence

import xxhash

Define = tuple[str, str | None]
Defines = tuple[Define, ...]

PLAIN = re.compile(r"^[A-Za-z0-9_]*$")     # a value an output name may show as it is
MAX_TAG = 96                               # a longer readable tag becomes a digest


def define_key(define: Sequence[str | None]) -> tuple[str, str]:
    """The sort key of one define, ``(name, value)`` or ``[name, value]``:
    by name, then value, no value first."""
    return (define[0] or "", define[1] or "")


def ordered(defines: Iterable[Define]) -> Defines:
    """``defines`` in the one order every key, name and record uses."""
    return tuple(sorted(defines, key=define_key))


def last_wins(defines: Iterable[Define]) -> Defines:
    """``defines`` with one value per name, the last given, in define order:
    ``-D A=0 -D A=1`` is ``A=1``, as glslc takes it. Layers concatenated
    from weakest to strongest therefore combine by precedence."""
    return ordered(dict(defines).items())


def output_tag(defines: Defines) -> str:
    """The part of an output name that tells variants apart ('' for none):
    ``.NAME-VALUE`` per define (``.NAME`` without a value), in define order,
    or ``.v-<16 hex>`` when a value holds anything but letters, digits and
    ``_`` or the readable tag would pass MAX_TAG characters."""
    if not defines:
        return ""
    defs = ordered(defines)
    if all(v is None or PLAIN.match(v) for _, v in defs):
        tag = ".".join(n if v is None else f"{n}-{v}" for n, v in defs)
        if len(tag) <= MAX_TAG:
            return "." + tag
    blob = "\0".join(f"{n}={'' if v is None else v}" for n, v in defs).encode()
    return ".v-" + xxhash.xxh3_64_hexdigest(blob)


def label(rel: str, defines: Defines) -> str:
    """A stable name for a source + defines combination: ``rel`` alone, or
    ``rel[A=1,B]`` with the defines in define order."""
    if not defines:
        return rel
    return rel + "[" + ",".join(n if v is None else f"{n}={v}" for n, v in ordered(defines)) + "]"
