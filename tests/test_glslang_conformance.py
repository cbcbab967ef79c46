"""glslang 13.1.1's own Vulkan tests: the in-process engine compiles what
glslang compiles.

Every Vulkan test that gtests/Spv.FromFile.cpp expects to compile goes
through the tool (in-process, no optimisation, no stripping) and through
the venv's glslangValidator -V, both for the fixture's target environment.
They must agree on success, give byte-identical SPIR-V, and name the same
file and line for the first error, except where
tests/data/glslang_conformance/known_differences.toml lists the
difference with the rule of the tool that accounts for it. (glslang's
gtests also map bindings and locations automatically; neither compiler
does here, so some tests fail in both, which is agreement too.)

The suite is read in place from ../shared/glslang-tests (its SOURCE.md);
where it is absent the module is skipped, where it is present nothing in
it is skipped.
"""
from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

import pytest

from glslang_suite import SPV_FROM_FILE, SUITE, TESTS, Job, Outcome, fixtures, instantiations, plain_env, \
    reference_outcomes, tool_outcome
from support import DATA
from himalaya_shaderc import CompileOptions, ShaderCompiler

KNOWN = DATA / "glslang_conformance" / "known_differences.toml"
RULES = {"include", "validate", "env"}
FIXTURE_KEYS = {"compiles", "rule", "as", "debug", "why"}
TEST_KEYS = {"differs", "rule", "why"}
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


def plan(known: dict[str, Any]) -> tuple[list[Job], list[str]]:
    """The jobs of every fixture expected to compile, and what the table
    fails to explain about the fixtures (a setting the tool cannot express
    with no row, a row for a fixture that needs none)."""
    text = SPV_FROM_FILE.read_text()
    rows = known.get("fixture", {})
    files = instantiations(text)
    jobs: set[Job] = set()
    problems = [f"fixture {name}: listed, but not a Vulkan fixture of Spv.FromFile.cpp"
                for name in set(rows) - set(fixtures(text))]
    for name, body in fixtures(text).items():
        row, env = rows.get(name), plain_env(body)
        if row is None and env is None:
            problems.append(f"fixture {name}: its setting is not a --target-env of the tool, and no row says why")
            continue
        if row is not None and env is not None:
            problems.append(f"fixture {name}: listed, but compiles for a --target-env of the tool ({env})")
        if row is not None and row.get("compiles") is False:
            continue
        assert files.get(name), f"fixture {name} has no test files"
        jobs.update(Job(f, row["as"] if row else env, row.get("debug", False) if row else False)  # type: ignore[arg-type]
                    for f in files[name])
    return sorted(jobs), problems


def differences(tool: Outcome, ref: Outcome) -> str | None:
    if tool.ok != ref.ok:
        return "success"
    if tool.ok and tool.digest != ref.digest:
        return "spirv"
    if not tool.ok and tool.first_error != ref.first_error:
        return "first_error"
    return None


@pytest.mark.slow
def test_vulkan_suite_agrees_with_glslang_validator() -> None:
    known = tomllib.loads(KNOWN.read_text())
    assert set(known) <= {"fixture", "test"}, known.keys()
    for name, row in known.get("fixture", {}).items():
        assert set(row) <= FIXTURE_KEYS and row.get("why") and (row.get("compiles") is False or (
            row.get("rule") in RULES and row.get("as"))), (name, row)
    for name, row in known.get("test", {}).items():
        assert set(row) <= TEST_KEYS and row.get("why") and row.get("rule") in RULES, (name, row)
        assert row.get("differs") in ("success", "spirv", "first_error"), (name, row)
    jobs, problems = plan(known)
    assert len({j.name for j in jobs}) == len(jobs), "a test file in two environments: key the table by both"
    reference = reference_outcomes(jobs)
    compilers: dict[tuple[str, bool], ShaderCompiler] = {}
    found: dict[str, tuple[str, Outcome, Outcome]] = {}
    for job in jobs:
        key = (job.env, job.debug)
        if key not in compilers:
            opts = CompileOptions(include_roots=(TESTS,), project_dir=TESTS, target_env=job.env, optimize="none",
                                  strip=False, profile="debug" if job.debug else "release")
            compilers[key] = ShaderCompiler(opts, engine="glslang", fallback=False)
        tool = tool_outcome(compilers[key].compile_from_file(TESTS / job.name))
        kind = differences(tool, reference[job])
        if kind:
            found[job.name] = (kind, tool, reference[job])
    listed = known.get("test", {})
    for name, (kind, tool, ref) in sorted(found.items()):
        if listed.get(name, {}).get("differs") != kind:
            problems.append(f"{name}: {kind} differs, unexplained (tool {tool}, glslangValidator {ref})")
    problems += [f"{name}: listed, but agrees now" for name in sorted(set(listed) - set(found))]
    assert not problems, "\n".join(problems)
    assert len(jobs) > 450 and len(found) == len(listed)
