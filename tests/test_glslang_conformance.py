"""glslang 13.1.1's own Vulkan tests: the in-process engine compiles what
glslang compiles.

The suite is read in place from ../shared/glslang-tests (its SOURCE.md);
where it is absent the module is skipped, where it is present nothing in
it is skipped.
"""
from __future__ import annotations

from pathlib import Path

import pytest

from support import SHARED
from himalaya_shaderc import CompileOptions, ShaderCompiler

SUITE = SHARED / "glslang-tests"
TESTS = SUITE / "Test"
pytestmark = pytest.mark.skipif(not TESTS.is_dir(), reason=f"{SUITE} is absent (the shared glslang suite)")

OP_DECORATE, OP_MEMBER_DECORATE = 71, 72
DECORATION_INVARIANT = 18


def compile_test(name: str, target_env: str = "vulkan1.0") -> object:
    opts = CompileOptions(include_roots=(TESTS,), project_dir=TESTS, target_env=target_env, optimize="none",
                          strip=False)
    return ShaderCompiler(opts, engine="glslang", fallback=False).compile_from_file(TESTS / name)


def decorations(words: list[int], decoration: int) -> int:
    """How many OpDecorate and OpMemberDecorate instructions of the module
    carry ``decoration``."""
    n, i = 0, 5
    while i < len(words):
        count, op = words[i] >> 16, words[i] & 0xFFFF
        if op in (OP_DECORATE, OP_MEMBER_DECORATE) and words[i + op - OP_DECORATE + 2] == decoration:
            n += 1
        i += max(count, 1)
    return n


def test_pragma_invariant_all_decorates_every_output() -> None:
    """``#pragma STDGL invariant(all)`` reaches the parser as written: the
    output of spv.invariantAll.vert and the four members of gl_PerVertex
    are Invariant."""
    r = compile_test("spv.invariantAll.vert")
    assert r.ok, [d.format() for d in r.diagnostics]
    assert decorations(r.words, DECORATION_INVARIANT) == 5


def test_string_escapes_are_lexed_once() -> None:
    r = compile_test("spv.debugPrintf.frag")
    assert r.ok, [d.format() for d in r.diagnostics]


def test_first_error_is_where_glslang_reports_it() -> None:
    """A preprocessor error does not hide the parser's earlier one."""
    r = compile_test("spv.16bitstorage_Error.frag")
    errors = [d for d in r.diagnostics if d.severity == "error"]
    assert (Path(errors[0].file).name, errors[0].line) == ("spv.16bitstorage_Error.frag", 12)


@pytest.mark.parametrize("name", ["spv.WorkgroupMemoryExplicitLayout.scalar.comp", "spv.nv.dmm-allops.rgen",
                                  "spv.nv.dmm-allops.rchit", "spv.nv.dmm-allops.rahit", "spv.nv.dmm-allops.mesh",
                                  "spv.nv.dmm-allops.comp"])
def test_validated_by_the_newest_spirv_tools(name: str) -> None:
    """One SPIRV-Tools validates, the newest (it knows
    SPV_NV_displacement_micromap), with workgroup scalar block layout where
    scalar block layout is allowed."""
    r = compile_test(name, "vulkan1.2")
    assert r.ok, [d.format() for d in r.diagnostics]
