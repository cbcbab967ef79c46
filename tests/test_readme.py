"""The README as a user reads it: short, and every example in it runs.

Each fenced block of README.md is claimed by one check here (a block the
check of another module runs is claimed by naming that test), so an example
added without a test fails ``test_every_block_is_claimed``."""
from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from support import REPO, SHADERS, cli, write

README = (REPO / "README.md").read_text()
BLOCKS: list[tuple[str, str]] = re.findall(r"^```(\w*)\n(.*?)^```", README, re.S | re.M)
BIN = Path(sys.executable).parent


def blocks(kind: str) -> list[str]:
    found = [text for lang, text in BLOCKS if claim(lang, text) == kind]
    assert found, f"the README has no {kind} block"
    return found


def claim(lang: str, text: str) -> str:
    """Which check runs this block."""
    if text.startswith("bash scripts/setup.sh"):
        return "setup"
    if lang == "python":
        return "test_first_day.py::test_the_readme_python_blocks_run"
    if lang == "bash" and "--check -q" in text:
        return "test_ci_output.py::test_readme_ci_script_as_written"
    if lang == "toml":
        if text.startswith("[tool.himalaya-shaderc]"):
            return "pyproject"
        return "pipelines-toml" if "[[graphics]]" in text else "config-toml"
    if lang in ("make", "ninja", "cmake"):
        return lang
    if text.startswith("$ himalaya-shaderc reflect"):
        return "reflect-example"
    if text.startswith("himalaya-shaderc watch shaders"):
        return "watch-hook"
    if text.startswith("himalaya-shaderc pipelines init --graphics"):
        return "pipelines-init"
    if text.startswith("himalaya-shaderc ") and "[" in text:
        return "synopsis"
    return "unclaimed"


def test_every_block_is_claimed_and_the_readme_is_short() -> None:
    assert [claim(lang, text) for lang, text in BLOCKS if claim(lang, text) == "unclaimed"] == []
    assert len(README.splitlines()) < 300


def test_the_test_command_is_what_ci_runs() -> None:
    setup, test = blocks("setup")[0].splitlines()
    ci = (REPO / ".ci" / "run").read_text().splitlines()[-1]
    assert ci == test, (ci, test)
    assert setup.startswith("bash scripts/setup.sh && ")


def test_the_main_job_runs(warm_project: Path) -> None:
    line = blocks("setup")[0].splitlines()[0]
    for command in line.split(" && ")[1:]:
        argv = command.split()
        assert argv[0] == ".venv/bin/himalaya-shaderc"
        cli(*argv[1:], cwd=warm_project, check_rc=0)


def test_each_synopsis_names_real_options() -> None:
    for text in blocks("synopsis"):
        for line in text.splitlines():
            words = line.split()
            if words[:1] != ["himalaya-shaderc"]:
                continue                               # a continuation line of the command above
            command = [w for w in words[1:3] if re.fullmatch(r"[a-z]+", w)]
            helptext = cli(*command, "--help", cwd=REPO, check_rc=0).stdout
            rest = text[text.index(line):].split("\nhimalaya-shaderc ")[0]
            for option in re.findall(r"(?<![\w-])(--?[a-zA-Z][\w-]*)", rest):
                assert option in helptext, (command, option)


def test_the_config_example_builds(project: Path) -> None:
    (project / "himalaya-shaderc.toml").write_text(blocks("config-toml")[0])
    cli("build", "-q", cwd=project, check_rc=0)
    assert (project / "build/shaders/forward.frag.spv").is_file()


def test_the_permutations_example_is_this_repository_s() -> None:
    import tomllib

    example = tomllib.loads(blocks("pyproject")[0])["tool"]["himalaya-shaderc"]
    ours = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["himalaya-shaderc"]
    assert example == {k: ours[k] for k in example}


def test_the_pipelines_example_passes_on_lavapipe(warm_project: Path) -> None:
    (warm_project / "shaders/readme.toml").write_text(blocks("pipelines-toml")[0])
    p = cli("pipelines", "shaders/readme.toml", "--device", "lavapipe", cwd=warm_project, check_rc=0)
    names = re.findall(r"^(\w+)\s+(?:graphics|compute)\s+ok\b", p.stderr, re.M)
    assert sorted(names) == sorted(re.findall(r'^name = "(\w+)"', blocks("pipelines-toml")[0], re.M)), p.stderr


def test_the_pipelines_init_example_passes(warm_project: Path) -> None:
    command = blocks("pipelines-init")[0].replace("\\\n", " ").split()
    cli(*command[1:], cwd=warm_project, check_rc=0)
    name = command[command.index("--graphics") + 1]
    cli("pipelines", "shaders/pipelines.toml", "--only", name, cwd=warm_project, check_rc=0)


def test_the_reflect_example_is_what_it_prints(project: Path) -> None:
    lines = blocks("reflect-example")[0].splitlines()
    argv = lines[0].removeprefix("$ ").split()
    p = cli(*argv[1:], cwd=project, env={"NO_COLOR": "1"}, check_rc=0)
    assert (p.stdout + p.stderr).splitlines() == lines[1:]


def test_make_and_ninja_rules_as_written(project: Path) -> None:
    env = dict(os.environ, PATH=f"{BIN}:{os.environ['PATH']}")
    for tool, name in (("make", "Makefile"), ("ninja", "build.ninja")):
        (project / name).write_text(blocks(tool)[0])
        first = subprocess.run([tool], cwd=project, env=env, capture_output=True, text=True)
        assert first.returncode == 0 and (project / "build/shaders/forward.frag.spv").is_file(), first.stdout + first.stderr
        manifest = (project / "build/shaders/manifest.json").stat().st_mtime_ns
        again = subprocess.run([tool], cwd=project, env=env, capture_output=True, text=True)
        # the tool runs on every build, and a no-op rewrites nothing
        assert again.returncode == 0 and "himalaya-shaderc build" in again.stdout, again.stdout
        assert (project / "build/shaders/manifest.json").stat().st_mtime_ns == manifest


@pytest.mark.slow
def test_the_cmake_snippet_as_written(tmp_path: Path) -> None:
    src = tmp_path / "renderer"
    shutil.copytree(SHADERS, src / "assets/shaders")
    (src / "assets/include").mkdir()
    (src / "external").mkdir()
    (src / "external/himalaya-shaderc").symlink_to(REPO)
    write(src, {"CMakeLists.txt": "cmake_minimum_required(VERSION 3.20)\nproject(renderer NONE)\n"
                                  + blocks("cmake")[0]})
    build = tmp_path / "build"
    for args in (["-S", str(src), "-B", str(build), "-G", "Ninja",
                  f"-DHIMALAYA_SHADERC_EXECUTABLE={BIN / 'himalaya-shaderc'}"], ["--build", str(build)]):
        p = subprocess.run([str(BIN / "cmake"), *args], capture_output=True, text=True, timeout=600)
        assert p.returncode == 0, p.stdout + p.stderr
    assert (build / "shaders/forward.frag.spv").is_file()


def test_the_watch_hook_as_written(project: Path) -> None:
    tools = write(project, {"bin/my-engine-reload": f"#!/bin/sh\ncat >> {project}/reloaded\n"}) / "bin"
    (tools / "my-engine-reload").chmod(0o755)
    argv = blocks("watch-hook")[0].replace("\\\n", " ")
    env = dict(os.environ, NO_COLOR="1", PATH=f"{tools}:{BIN}:{os.environ['PATH']}")
    p = subprocess.Popen(argv, shell=True, cwd=project, env=env, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        manifest = project / "build/shaders/manifest.json"
        deadline = time.time() + 30
        while not manifest.exists() and time.time() < deadline:
            time.sleep(0.05)
        time.sleep(0.5)
        frag = project / "shaders/skybox.frag"
        frag.write_text(frag.read_text().replace("pc.intensity, 1.0", "pc.intensity, 0.5"))
        log = project / "reloaded"
        while time.time() < deadline and "skybox.frag.spv" not in (log.read_text() if log.exists() else ""):
            time.sleep(0.05)
    finally:
        os.killpg(p.pid, signal.SIGINT)
        out, err = p.communicate(timeout=30)
    assert log.exists() and log.read_text().split() == ["build/shaders/skybox.frag.spv"], err


def anchor(heading: str) -> str:
    """GitHub's anchor of a Markdown heading."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return text.replace(" ", "-")


def test_every_link_of_the_readme_and_docs_resolves() -> None:
    for page in [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]:
        for target in re.findall(r"\]\(([^)\s]+)\)", page.read_text()):
            if "://" in target or target.startswith("mailto:"):
                continue
            path, _, frag = target.partition("#")
            doc = (page.parent / path).resolve() if path else page
            assert doc.exists(), (page.name, target)
            if frag and doc.suffix == ".md":
                headings = re.findall(r"^#+ (.+)$", doc.read_text(), re.M)
                assert frag in {anchor(h) for h in headings}, (page.name, target)


def test_the_reference_lists_every_config_key() -> None:
    from himalaya_shaderc.options import CONFIG_KEYS

    text = (REPO / "docs/reference.md").read_text()
    listed = text[text.index("Keys: `src`"):].split("An unknown key", 1)[0]
    assert set(re.findall(r"`(\w+)`", listed)) - {"NAME", "VALUE"} == set(CONFIG_KEYS)
