"""Lean by default: a command imports only what it needs. A no-op build
(everything up to date) must not load the glslang bindings, rich off a
terminal, the pipelines checker or the other commands' modules."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from support import cli, run_subprocess

# Modules (and their submodules) a no-op `build` must not import.
NOOP_DENY = ("cffi", "_cffi_backend", "himalaya_shaderc.compile._native",
             "rich", "vulkan", "watchfiles", "redis", "cryptography",
             "himalaya_shaderc.pipelines", "himalaya_shaderc.watch", "himalaya_shaderc.server", "socket",
             "himalaya_shaderc.cli.pipelines", "himalaya_shaderc.cli.watch", "himalaya_shaderc.cli.cache",
             "himalaya_shaderc.cli.server", "himalaya_shaderc.cli.reflect",
             # what only a build that compiles or writes needs
             "ctypes", "concurrent.futures", "multiprocessing", "subprocess", "tempfile", "shutil", "logging")

# Runs the console script's entry (python -m himalaya_shaderc) and writes
# every module it imported, one a line, to the file named by argv[1].
WRAPPER = """\
import atexit, runpy, sys
out = sys.argv[1]
atexit.register(lambda: open(out, "w").write("\\n".join(sorted(sys.modules))))
sys.argv = ["himalaya-shaderc", *sys.argv[2:]]
runpy.run_module("himalaya_shaderc", run_name="__main__")
"""


def imported(cwd: Path, tmp: Path, *args: str) -> tuple[set[str], subprocess.CompletedProcess[str]]:
    listing = tmp / "modules.txt"
    p = run_subprocess([sys.executable, "-c", WRAPPER, str(listing), *args], cwd=cwd, timeout=120)
    return set(listing.read_text().split()), p


def denied(modules: set[str]) -> list[str]:
    return sorted(m for m in modules if any(m == d or m.startswith(d + ".") for d in NOOP_DENY))


def test_noop_build_imports_nothing_on_the_deny_list(project: Path, tmp_path: Path) -> None:
    import time

    cli("build", "shaders", "-q", cwd=project, check_rc=0)
    # Outputs written within the build index's racy window (2 s) are re-hashed
    # by the next build, which rewrites the index; the builds after it only stat.
    time.sleep(2.1)
    cli("build", "shaders", "-q", cwd=project, check_rc=0)
    mods, p = imported(project, tmp_path, "build", "shaders")
    assert p.returncode == 0, p.stderr
    assert "0 compiled" in p.stderr, p.stderr          # it was a no-op
    assert "himalaya_shaderc.builder.runner" in mods      # and the listing is of a real build
    assert denied(mods) == []


def test_deny_list_catches_a_build_that_compiles(project: Path, tmp_path: Path) -> None:
    """The same listing for a cold build shows the bindings: the check above
    can fail."""
    mods, p = imported(project, tmp_path, "build", "shaders", "-j1")
    assert p.returncode == 0, p.stderr
    assert "_cffi_backend" in denied(mods)


def test_import_of_the_package_loads_no_submodule(tmp_path: Path) -> None:
    code = "import sys, himalaya_shaderc as h; print(sorted(m for m in sys.modules if m.startswith('himalaya'))); " \
           "print(h.ShaderStage.VERTEX.value, h.CompileOptions.__name__)"
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path, timeout=60)
    assert p.returncode == 0, p.stderr
    first, second = p.stdout.splitlines()
    assert first == "['himalaya_shaderc', 'himalaya_shaderc._lazy']"   # the loader of the names, nothing else
    assert second == "vert CompileOptions"


def test_neither_the_cli_nor_the_library_imports_the_server() -> None:
    """The build server (himalaya_shaderc/server/) sits above the CLI: no
    module outside it names it in an import, and `himalaya-shaderc` is the
    CLI itself."""
    import ast
    import tomllib

    from support import REPO

    pkg = REPO / "himalaya_shaderc"
    offenders = []
    for path in pkg.rglob("*.py"):
        rel = path.relative_to(pkg).parts
        if rel[0] == "server":
            continue
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.ImportFrom):
                base = list(("himalaya_shaderc",) + rel[:-1])[:len(rel) - node.level + 1] if node.level else []
                full = ".".join(base + ([node.module] if node.module else []))
                names = [full] + [f"{full}.{a.name}" for a in node.names]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            else:
                continue
            if any(n == "himalaya_shaderc.server" or n.startswith("himalaya_shaderc.server.") for n in names):
                offenders.append(f"{path.relative_to(REPO)}:{node.lineno}")
    assert offenders == []
    scripts = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["scripts"]
    assert scripts["himalaya-shaderc"] == "himalaya_shaderc.cli:run"


# Modules (and their submodules) `himalaya-shaderc --help` must not import:
# it prints cli/group_help.py's text (click renders it only for a narrower
# terminal, and then lists the commands from cli/group.py's COMMAND_HELP).
HELP_DENY = ("click", "himalaya_shaderc.cli.build", "himalaya_shaderc.cli.cache", "himalaya_shaderc.cli.pipelines",
             "himalaya_shaderc.cli.reflect", "himalaya_shaderc.cli.watch", "himalaya_shaderc.cli.noop",
             "himalaya_shaderc.compile", "himalaya_shaderc.builder", "himalaya_shaderc.cache",
             "himalaya_shaderc.config", "json", "subprocess", "dataclasses")


def test_help_imports_no_command_module(tmp_path: Path) -> None:
    mods, p = imported(tmp_path, tmp_path, "--help")
    assert p.returncode == 0, p.stderr
    assert "Compile every shader under SRC" in p.stdout
    assert sorted(m for m in mods if any(m == d or m.startswith(d + ".") for d in HELP_DENY)) == []


@pytest.mark.parametrize("columns", ["80", "200"])
def test_the_help_printed_without_click_is_clicks(columns: str, monkeypatch: pytest.MonkeyPatch) -> None:
    import importlib

    from himalaya_shaderc.cli import COMMANDS, group_help, main

    monkeypatch.setenv("COLUMNS", columns)
    for imported_commands in (False, True):     # listed from COMMAND_HELP, then from the commands themselves
        if imported_commands:
            for module in COMMANDS.values():
                importlib.import_module(f"himalaya_shaderc.cli.{module}")
        with main.make_context("himalaya-shaderc", [], resilient_parsing=True) as ctx:
            rendered = ctx.get_help() + "\n"
        assert rendered == group_help.text(), "cli/group_help.py no longer matches click's --help: update it"


def test_the_console_script_prints_that_help(tmp_path: Path) -> None:
    from himalaya_shaderc.cli import group_help

    script = Path(sys.executable).parent / "himalaya-shaderc"
    env = {k: v for k, v in os.environ.items() if k != "COLUMNS"}
    p = run_subprocess([str(script), "--help"], cwd=tmp_path, env=env, timeout=60)
    assert (p.returncode, p.stdout, p.stderr) == (0, group_help.text(), "")


@pytest.mark.parametrize("how", ["narrow terminal", "python -m"])
def test_other_layouts_of_the_help_are_clicks(tmp_path: Path, how: str) -> None:
    script = Path(sys.executable).parent / "himalaya-shaderc"
    env = {k: v for k, v in os.environ.items() if k != "COLUMNS"}
    if how == "narrow terminal":
        cmd, env["COLUMNS"] = [str(script), "--help"], "60"
        expected = "  A GLSL to SPIR-V build and cache tool for Vulkan\n  renderers.\n"
    else:
        cmd, expected = [sys.executable, "-m", "himalaya_shaderc", "--help"], "Usage: python -m himalaya_shaderc "
    p = run_subprocess(cmd, cwd=tmp_path, env=env, timeout=60)
    assert p.returncode == 0, p.stderr
    assert expected in p.stdout


def test_the_listed_help_is_each_commands_own() -> None:
    import importlib

    import click

    from himalaya_shaderc.cli import COMMANDS, main
    from himalaya_shaderc.cli.group import COMMAND_HELP

    assert set(COMMAND_HELP) == set(COMMANDS)
    for name, module in COMMANDS.items():
        importlib.import_module(f"himalaya_shaderc.cli.{module}")
        listed = click.Command(name, short_help=COMMAND_HELP[name])
        for limit in (30, 45, 70, 1000):
            assert listed.get_short_help_str(limit) == main.commands[name].get_short_help_str(limit), name
