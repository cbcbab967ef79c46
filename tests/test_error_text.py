"""What error and warning text says: a full disk is a full disk, glslang's
two-line warnings keep their second line, and bytes that are not UTF-8 are
written as ``\\xNN`` escapes, never raw and never as a traceback."""
from __future__ import annotations

import errno
import os
import subprocess
import sys
from pathlib import Path

import pytest

from support import cli, run_subprocess, write

FRAG = "#version 450\nlayout(location = 0) out vec4 o;\nvoid main() { o = vec4(1.0); }\n"


class _FullDisk:
    """A writer (the fault plan's seam) whose disk is full or over quota."""

    def __init__(self, code: int) -> None:
        self.code = code

    def write(self, f, path, data):
        raise OSError(self.code, os.strerror(self.code))


@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EDQUOT])
def test_a_full_cache_disk_says_it_is_full(tmp_path, code):
    from himalaya_shaderc.cache.disk import DiskCache

    disk = DiskCache(tmp_path / "cache", faults=_FullDisk(code))       # type: ignore[arg-type]
    disk.write("ab" * 16, b"\x03\x02\x23\x07", {"format": 1})
    assert not disk.writable
    (warning,) = disk.warnings
    assert "not writable" not in warning, warning
    assert f"cache folder {tmp_path / 'cache'}: its disk is full ({os.strerror(code)})" in warning, warning
    assert "cache trim" in warning and "max_size" in warning, warning


def test_an_unwritable_cache_still_says_not_writable(tmp_path):
    from himalaya_shaderc.cache.disk import DiskCache

    disk = DiskCache(tmp_path / "cache", faults=_FullDisk(errno.EACCES))       # type: ignore[arg-type]
    disk.write("ab" * 16, b"\x03\x02\x23\x07", {"format": 1})
    assert disk.warnings == [f"cache folder {tmp_path / 'cache'} is not writable ({os.strerror(errno.EACCES)}); "
                             "building without storing results"]


@pytest.fixture
def full_disk(tmp_path):
    """A 64 KiB tmpfs filled to the last byte, where the machine lets root mount one."""
    mnt = tmp_path / "full"
    mnt.mkdir()
    if os.geteuid() != 0 or subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(mnt)],
                                           capture_output=True).returncode != 0:
        pytest.skip("cannot mount a small tmpfs here")
    try:
        (mnt / "cache").mkdir()
        subprocess.run(["dd", "if=/dev/zero", f"of={mnt / 'fill'}", "bs=1k", "count=64"], capture_output=True)
        yield mnt
    finally:
        subprocess.run(["umount", str(mnt)], capture_output=True)


def test_a_build_whose_cache_disk_is_full(tmp_path, full_disk):
    write(tmp_path, {"s/a.frag": FRAG})
    p = cli("build", "s", "-o", "out", "--cache-dir", str(full_disk / "cache"), cwd=tmp_path, check_rc=0)
    assert f"its disk is full ({os.strerror(errno.ENOSPC)})" in p.stderr, p.stderr
    assert "not writable" not in p.stderr, p.stderr
    assert (tmp_path / "out/a.frag.spv").is_file()


PRECISION = ("#version 450\nprecision mediump float;\nlayout(location = 0) out vec4 o;\n"
             "void main() { lowp float x = 1.0; o = vec4(x); }\n")


@pytest.mark.parametrize("engine", ["glslang", "glslangValidator"])
def test_a_two_line_warning_keeps_its_second_line(tmp_path, engine):
    write(tmp_path, {"s/p.frag": PRECISION})
    p = cli("build", "s", "-o", "out", "--engine", engine, cwd=tmp_path, check_rc=0)
    assert ("s/p.frag:4: warning: '' : all default precisions are highp; use precision statements to quiet "
            'warning, e.g.: "precision mediump int; precision highp float;"\n') in p.stderr, p.stderr


def test_a_file_name_that_is_not_utf8_is_escaped(tmp_path):
    """The name's byte 0xff is written as \\xff on every stream (stderr
    wrote \\udcff, stdout the raw byte), and the in-process engine compiles
    such a file (it raised UnicodeEncodeError)."""
    root = os.fsencode(tmp_path)
    os.makedirs(root + b"/s")
    with open(root + b"/s/\xff.frag", "wb") as f:
        f.write(FRAG.replace("1.0)", "1.0) + x").encode())      # an error: the file is named on stderr
    with open(root + b"/s/ok\xfe.frag", "wb") as f:
        f.write(FRAG.encode())
    p = subprocess.run([sys.executable, "-m", "himalaya_shaderc", "build", "-v", "s", "-o", "out"], cwd=tmp_path,
                       capture_output=True, env=dict(os.environ, NO_COLOR="1"))
    assert p.returncode == 1, p.stderr
    assert b"Traceback" not in p.stderr, p.stderr.decode(errors="replace")
    both = p.stdout + p.stderr
    assert b"\xff" not in both and b"\xfe" not in both and b"\\udc" not in both, both
    assert b"s/\\xff.frag:3: error: 'x' : undeclared identifier" in p.stderr, p.stderr
    assert b"compiled  s/ok\\xfe.frag" in p.stderr, p.stderr


def test_a_define_that_is_not_utf8_is_a_usage_error(tmp_path):
    write(tmp_path, {"s/a.frag": FRAG})
    p = subprocess.run([sys.executable, "-m", "himalaya_shaderc", "build", "s", "-o", "out", "-D", b"A=1\xff"],
                       cwd=tmp_path, capture_output=True, env=dict(os.environ, NO_COLOR="1"))
    assert p.returncode == 2, p.stderr
    assert b"Traceback" not in p.stderr, p.stderr.decode(errors="replace")
    assert b"error: bad define 'A=1\\xff': not UTF-8" in p.stderr, p.stderr


def test_a_file_name_that_is_not_utf8_is_escaped_on_stdout(tmp_path):
    root = os.fsencode(tmp_path)
    os.makedirs(root + b"/s")
    with open(root + b"/s/\xfe.frag", "wb") as f:
        f.write(FRAG.encode())
    p = subprocess.run([sys.executable, "-m", "himalaya_shaderc", "reflect", "s"], cwd=tmp_path,
                       capture_output=True, env=dict(os.environ, NO_COLOR="1"))
    assert p.returncode == 0, p.stderr
    assert p.stdout.startswith(b"s/\\xfe.frag (fragment)\n"), p.stdout
