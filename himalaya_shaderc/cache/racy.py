"""When a file's stat stands for its content: git's racy-git rule, with
Mercurial's test for a timestamp from a coarse filesystem. Standard
library only and no imports at all: the no-op fast path (cli/noop.py)
applies it before anything else is loaded."""

RACY_NS = 2_000_000_000  # the window of a timestamp that may come from a coarse filesystem (FAT: 2 s)
FINE_NS = 50_000_000     # the window of a fine one: the kernel stamps files from a clock a tick behind


def racy(stamp_ns: int, since_ns: int) -> bool:
    """Whether a file's mtime or ctime ``stamp_ns`` is too close to
    ``since_ns`` (when it was stat'ed or read) to prove that the file was
    not written again afterwards with the same stat. A stamp with a
    sub-millisecond part is from a filesystem with fine timestamps, stamped
    from the kernel's clock of the last tick, so a write after ``since_ns``
    is stamped at most a tick before it; one without (Mercurial's ambiguous
    mtime) may be from a filesystem that keeps whole seconds or two, and
    gets the wide window."""
    return stamp_ns >= since_ns - (FINE_NS if stamp_ns % 1_000_000 else RACY_NS)
