"""Bounded inputs in the config file: a value that would crash, overflow or
exhaust the machine is a config error (exit 2) naming the file and key,
never a traceback, and a large but legal config is read in linear time.

Whatever could eat memory on the old code runs in a subprocess under a
small address-space limit and a timeout (``bounded``)."""
from __future__ import annotations

import resource
import subprocess
import sys
import time
from pathlib import Path

import pytest

from support import _environment, cli, write

SHADER = "#version 450\nlayout(local_size_x = 1) in;\nvoid main() {}\n"
MEMORY = 2_000_000_000        # bytes of address space a bounded run may map


def bounded(args: list[str], cwd: Path, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    """``himalaya-shaderc ARGS`` in a subprocess limited to MEMORY bytes of
    address space and ``timeout`` seconds."""
    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (MEMORY, MEMORY))

    return subprocess.run([sys.executable, "-m", "himalaya_shaderc", *args], cwd=cwd, capture_output=True,
                          text=True, env=_environment(None), timeout=timeout, preexec_fn=limit)


def project(tmp_path: Path, config: str) -> Path:
    return write(tmp_path, {"himalaya-shaderc.toml": config, "shaders/a.comp": SHADER})


def test_a_plan_over_max_variants_is_refused_before_it_is_expanded(tmp_path: Path) -> None:
    """30 two-value axes are 2^30 variants: refused by their count, in a
    process that could not hold a thousandth of them."""
    axes = ", ".join(f"A{i} = [0, 1]" for i in range(30))
    p = bounded(["build"], project(tmp_path, f'[permutations]\n"a.comp" = {{ {axes} }}\n'))
    assert p.returncode == 2, p.stderr
    assert "Traceback" not in p.stderr
    assert "himalaya-shaderc.toml" in p.stderr and "1,073,741,824 variants" in p.stderr, p.stderr
    assert "max_variants" in p.stderr and "shaders/a.comp" in p.stderr, p.stderr


def test_max_variants_is_the_configs_to_set(tmp_path: Path) -> None:
    """Under the limit a plan builds; the limit is a config key."""
    root = project(tmp_path, 'max_variants = 5\n[permutations]\n"a.comp" = { A = [0, 1], B = [0, 1, 2] }\n')
    p = cli("build", cwd=root, check_rc=2)
    assert "6 variants" in p.stderr and "max_variants (5)" in p.stderr, p.stderr
    (root / "himalaya-shaderc.toml").write_text('max_variants = 6\n[permutations]\n"a.comp" = { A = [0, 1], B = [0, 1, 2] }\n')
    cli("build", cwd=root, check_rc=0)
    assert len(list((root / "build/shaders").glob("a.comp.*.spv"))) == 6


@pytest.mark.parametrize("config,key,says", [
    ("remote_timeout = inf\n", "remote_timeout", "a positive number of seconds"),
    ("remote_timeout = 1e300\n", "remote_timeout", "at most 3600"),
    ('out = "build\\u0000x"\n', "out", "NUL"),
    (f'src = "{"x" * 5000}"\n', "src", "too long"),
    (f'include = ["{"y" * 300}/h"]\n', "include", "too long"),
    ("define = " + "[" * 3000 + "]" * 3000 + "\n", None, "nested too deeply"),
    ("max_variants = 0\n", "max_variants", "at least 1"),
])
def test_a_value_that_would_crash_is_a_config_error(tmp_path: Path, config: str, key: str | None,
                                                    says: str) -> None:
    p = cli("build", cwd=project(tmp_path, config), check_rc=2)
    assert "himalaya-shaderc.toml" in p.stderr and says in p.stderr, p.stderr
    if key is not None:
        assert f"'{key}'" in p.stderr, p.stderr


def test_twenty_thousand_file_rules_are_read_in_linear_time(tmp_path: Path) -> None:
    """Reading the rules, and finding each rule's line for its messages,
    must not scan the file once per rule."""
    rules = "".join(f'"gen/x{i}/*.glsl" = {{ stage = "comp" }}\n' for i in range(20_000))
    root = project(tmp_path, "[files]\n" + rules)
    start = time.monotonic()
    p = bounded(["build", "-q"], root, timeout=90)
    took = time.monotonic() - start
    assert p.returncode == 0, p.stderr
    assert took < 30, f"{took:.1f} s"


def test_a_build_leaves_the_recursion_limit_as_it_was(tmp_path: Path) -> None:
    """The nesting check above depends on the interpreter's recursion limit:
    no engine may raise it for the rest of the process."""
    import sys

    write(tmp_path, {"s/a.frag": '#version 450\n#include "h.glsl"\nvoid main() {}\n', "s/h.glsl": "\n"})
    before = sys.getrecursionlimit()
    cli("build", "s", "--engine", "glslangValidator", cwd=tmp_path, check_rc=0)
    assert sys.getrecursionlimit() == before
