"""The no-op fast path (cli/noop.py): a no-op right after a build is
replayed without importing click, and nothing it depended on can change
without the normal path running instead. Every replay, and every run that
must not replay, is the real CLI in a process of its own, as the console
script runs it (``run()``, the working folder not on sys.path).

Which path ran is read from ``python -X importtime``: the replay imports no
click. The projects are all made first and built twice: the first build
leaves the record unless a file it read was written too short a moment
before it (cache.racy.FINE_NS), the second then does.

The builds that only come before a replay, or stand for what the normal
path prints, run in this process (``build_here``): they leave the record
the real CLI leaves."""
from __future__ import annotations

import ast
import functools
import json
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from himalaya_shaderc.cache.racy import FINE_NS
from support import cli

# the settled projects are built once, by the worker that runs this module
pytestmark = pytest.mark.xdist_group("noop")

FINE_WAIT_S = FINE_NS / 1e9 + 0.02     # an edit this long before a build is trusted by its stat

# A hook for the tests that change a file while the record is written:
# ``<project>.tamper`` beside the project, when there, is run (and removed)
# just before the record stats what the build depended on; then the console script.
HOOK = """
import pathlib, sys
from himalaya_shaderc.cli import noop_record as noop
stat_all = noop._depended_on
def tampered(*a):
    t = pathlib.Path.cwd().parent / (pathlib.Path.cwd().name + ".tamper")
    if t.exists():
        code = t.read_text()
        t.unlink()
        exec(code, {"Path": pathlib.Path})
    return stat_all(*a)
noop._depended_on = tampered
"""
CLI = HOOK + "from himalaya_shaderc.cli import run\nrun()\n"
# The console script's first step alone: whether it replays (exit 4) or goes on to the normal path (exit 3).
DECIDE = "import sys\nfrom himalaya_shaderc.cli.noop import replay\nsys.exit(3 if replay() is None else 4)\n"

A_FRAG = '#version 450\n#include "common.glsl"\nlayout(location = 0) out vec4 c;\nvoid main() { c = tint(); }\n'
B_VERT = "#version 450\nvoid main() { gl_Position = vec4(0.0); }\n"
COMMON = "vec4 tint() { return vec4(1.0); }\n"
C_COMP = "#version 450\nlayout(local_size_x = 1) in;\nvoid main() {}\n"
CONFIG = 'src = "src"\ninclude = ["inc"]\ncache_dir = "../cache"\n'

# case -> the build arguments its project is settled with
CASES = {"replay": ["build", "--cache-dir", "cache"], "json": ["build", "--json"],
         "stamp": ["build", "--stamp", "out.stamp"],
         "edit_source": ["build"], "same_size_and_mtime": ["build"], "edit_header": ["build"],
         "include_probe": ["build"], "add_shader": ["build"], "delete_shader": ["build"],
         "delete_output": ["build"], "modify_output": ["build"], "config": ["build"], "environment": ["build"],
         "argv": ["build"], "shell_underscore": ["build"], "racy": ["build"], "swap_folders": ["build"], "symlink": ["build", "shaders"],
         "depfile": ["build", "--depfile"]}


def run(project: Path, args: list[str], env: dict[str, str]) -> tuple[subprocess.CompletedProcess[str], bool]:
    """The real CLI in ``project``: (the result with the import log taken
    out of stderr, whether it imported click, i.e. took the normal path)."""
    p = subprocess.run([sys.executable, "-X", "importtime", "-c", CLI, *args], cwd=project,
                       capture_output=True, text=True, env=env, timeout=300)
    lines = p.stderr.splitlines(keepends=True)
    normal = any(re.match(r"import time:.*\| +click$", line.rstrip()) for line in lines)
    p.stderr = "".join(line for line in lines if not line.startswith("import time:"))
    assert "Traceback" not in p.stderr, p.stderr
    return p, normal


@functools.cache
def _cli_sys_path(python_env: tuple[tuple[str, str], ...]) -> list[str]:
    """The sys.path of ``run``'s interpreter (``-c``: '' first) under the
    PYTHON* variables and HOME of its environment."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTHON") and k != "HOME"}
    p = subprocess.run([sys.executable, "-c", "import sys; print(repr(sys.path))"], capture_output=True,
                       text=True, env=dict(env, **dict(python_env)), check=True)
    path: list[str] = ast.literal_eval(p.stdout)
    return path


def build_here(project: Path, args: list[str], env: dict[str, str]) -> tuple[subprocess.CompletedProcess[str], bool]:
    """``run``'s command in this process (support.cli), with ``run``'s
    environment, sys.path, tamper hook and non-terminal output, so that the
    record it leaves is the one ``run`` leaves (the record holds the
    invocation: argv, folder, a digest of the environment, sys.path):
    (the result, whether it took the normal path, i.e. did not replay)."""
    import himalaya_shaderc.cli.noop as noop
    import himalaya_shaderc.cli.noop_record as noop_record

    real_replay, depended_on = noop.replay, noop_record._depended_on
    replayed: list[bool] = []

    def replay() -> int | None:
        code = real_replay()
        replayed.append(code is not None)
        return code

    cli_path = _cli_sys_path(tuple(sorted((k, v) for k, v in env.items() if k.startswith("PYTHON") or k == "HOME")))
    environ, path = dict(os.environ), sys.path[:]
    devnull, fds = os.open(os.devnull, os.O_WRONLY), (os.dup(1), os.dup(2))
    try:
        os.environ.clear()
        os.environ.update(env)
        sys.path[:] = cli_path
        exec(HOOK, {})
        noop.replay = replay
        for fd in (1, 2):           # no terminal, as run()'s pipes: a terminal gets no record
            os.dup2(devnull, fd)
        p = cli(*args, cwd=project)
    finally:
        for fd, saved in zip((1, 2), fds):
            os.dup2(saved, fd)
            os.close(saved)
        os.close(devnull)
        noop.replay, noop_record._depended_on = real_replay, depended_on
        sys.path[:] = path
        os.environ.clear()
        os.environ.update(environ)
    assert replayed, p.stderr
    return p, not replayed[0]


def _project(root: Path, name: str) -> Path:
    project = root / name
    (project / "src").mkdir(parents=True)
    (project / "inc").mkdir()
    (project / "src" / "a.frag").write_text(A_FRAG)
    (project / "src" / "b.vert").write_text(B_VERT)
    (project / "inc" / "common.glsl").write_text(COMMON)
    (project / "himalaya-shaderc.toml").write_text(CONFIG)
    if name == "swap_folders":  # inc_b/common.glsl: another content, the same size, mtime and (mostly) ctime
        (project / "inc_b").mkdir()
        twins = (project / "inc" / "common.glsl", project / "inc_b" / "common.glsl")
        for _ in range(100):
            twins[1].write_text(COMMON.replace("1.0", "0.3"))   # a content no other case compiles
            for t in twins:
                os.utime(t, ns=(10**18, 10**18))
            if twins[0].stat().st_ctime_ns == twins[1].stat().st_ctime_ns:
                break
    if name == "symlink":       # SRC is a link to one of two trees
        shutil.copytree(project / "src", project / "src_b")
        (project / "src_b" / "b.vert").write_text(B_VERT.replace("0.0", "1.0"))
        (project / "src").rename(project / "src_a")
        (project / "shaders").symlink_to("src_a")
    return project


@pytest.fixture(scope="module")
def settled(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict[str, Path], dict[str, str]]:
    """A project per case, built twice: cold, then a no-op (a replay, or
    the normal path when the cold build could leave no record)."""
    root = tmp_path_factory.mktemp("noop")
    env = dict(os.environ, NO_COLOR="1", TMPDIR=str(root))      # the records go under TMPDIR
    env.pop("FORCE_COLOR", None)
    env.pop("HIMALAYA_SHADERC_REMOTE", None)
    projects = {name: _project(root, name) for name in CASES}
    for round_ in range(2):
        for name in CASES:
            p, normal = build_here(projects[name], CASES[name], env)
            assert p.returncode == 0 and (normal or round_), p.stderr
    return projects, env


@pytest.fixture
def case(request: pytest.FixtureRequest,
         settled: tuple[dict[str, Path], dict[str, str]]) -> tuple[Path, dict[str, str]]:
    """The project of the calling test (test_<case>), its no-op replayed once."""
    projects, env = settled
    name = request.node.name.removeprefix("test_")
    p, normal = run(projects[name], CASES[name], env)
    assert p.returncode == 0 and not normal, f"no replay before the change:\n{p.stderr}"
    return projects[name], env


def seconds_out(text: str) -> str:
    return re.sub(r"in \d+\.\d\d s", "in N s", text)


def test_replay(case: tuple[Path, dict[str, str]]) -> None:
    """The replay prints what the normal no-op prints, exits as it does and
    logs its run in stats.log as it does."""
    project, env = case
    log = project / "cache" / "stats.log"
    p, normal = run(project, CASES["replay"], env)
    assert not normal and p.returncode == 0 and p.stdout == ""
    assert seconds_out(p.stderr) == "0 compiled, 2 cached, 0 failed, 0 warnings in N s\n"
    os.utime(project / "src")            # a folder changed: the normal path runs
    q, normal = build_here(project, CASES["replay"], env)
    assert normal and seconds_out(q.stderr) == seconds_out(p.stderr)
    # cold, the second build, the fixture's replay and this one, then the normal no-op
    *_, first, replayed, reference = [json.loads(line) for line in log.read_text().splitlines()]
    for r in (first, replayed):
        assert {k: v for k, v in r.items() if k not in ("time", "seconds")} == \
            {k: v for k, v in reference.items() if k not in ("time", "seconds")}
    assert first["time"] < replayed["time"] < reference["time"]


def test_the_record_folder_is_one_the_build_server_accepts(settled: tuple[dict[str, Path], dict[str, str]]) -> None:
    """Beside the server's sockets, in a folder only we can enter (the server refuses any other)."""
    projects, env = settled
    folder = Path(env["TMPDIR"]) / f"himalaya-shaderc-{os.getuid()}"
    for f in (folder, folder / "noop"):
        assert f.stat().st_mode & 0o777 == 0o700, oct(f.stat().st_mode)


def test_json(case: tuple[Path, dict[str, str]]) -> None:
    project, env = case
    p, normal = run(project, ["build", "--json"], env)
    assert not normal and p.returncode == 0
    doc = json.loads(p.stdout)
    assert isinstance(doc["summary"].pop("seconds"), float)
    assert doc["summary"]["cached"] == 2 and [s["status"] for s in doc["shaders"]] == ["cached", "cached"]
    # what the normal path prints, but for the seconds
    os.utime(project / "src")            # a folder changed: the normal path runs
    q, normal = build_here(project, ["build", "--json"], env)
    assert normal
    ref = json.loads(q.stdout)
    ref["summary"].pop("seconds")
    assert doc == ref


def test_stamp(case: tuple[Path, dict[str, str]]) -> None:
    """The replay touches the stamp, as every successful build does."""
    project, env = case
    stamp = project / "out.stamp"
    os.utime(stamp, ns=(0, 0))
    p, normal = run(project, CASES["stamp"], env)
    assert not normal and p.returncode == 0
    assert stamp.stat().st_mtime_ns > 0


def changed(project: Path, env: dict[str, str], args: list[str] | None = None) -> subprocess.CompletedProcess[str]:
    """The run after a change: the real CLI, in a process of its own, does
    not replay; what the normal path it goes on to does is built here."""
    args = args or ["build"]
    d = subprocess.run([sys.executable, "-c", DECIDE, *args], cwd=project, capture_output=True, text=True,
                       env=env, timeout=300)
    assert d.returncode == 3, f"replayed after a change (rc={d.returncode}):\n{d.stderr}"
    p, normal = build_here(project, args, env)
    assert normal, f"replayed after a change:\n{p.stderr}"
    return p


def spv(project: Path, name: str) -> bytes:
    return (project / "build" / "shaders" / (name + ".spv")).read_bytes()


def test_edit_source(case: tuple[Path, dict[str, str]]) -> None:
    project, env = case
    (project / "src" / "b.vert").write_text(B_VERT.replace("0.0", "2.0"))
    assert "1 compiled, 1 cached" in changed(project, env).stderr


def test_same_size_and_mtime(case: tuple[Path, dict[str, str]]) -> None:
    """An edit that keeps the size and puts the mtime back still changes the ctime."""
    project, env = case
    path = project / "src" / "b.vert"
    st = path.stat()
    path.write_text(B_VERT.replace("0.0", "3.0"))
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert "1 compiled, 1 cached" in changed(project, env).stderr


def test_swap_folders(case: tuple[Path, dict[str, str]]) -> None:
    """Folders swapped by mv keep their files' size, mtime and ctime; the inode tells."""
    project, env = case
    old = spv(project, "a.frag")
    (project / "inc").rename(project / "inc_c")
    (project / "inc_b").rename(project / "inc")
    (project / "inc_c").rename(project / "inc_b")
    assert "1 compiled, 1 cached" in changed(project, env).stderr
    assert spv(project, "a.frag") != old


def test_edit_header(case: tuple[Path, dict[str, str]]) -> None:
    project, env = case
    old = spv(project, "a.frag")
    (project / "inc" / "common.glsl").write_text(COMMON.replace("1.0", "0.5"))
    assert "1 compiled, 1 cached" in changed(project, env).stderr
    assert spv(project, "a.frag") != old


def test_include_probe(case: tuple[Path, dict[str, str]]) -> None:
    """A header created where the include was looked for first shadows the one found."""
    project, env = case
    old = spv(project, "a.frag")
    (project / "src" / "common.glsl").write_text(COMMON.replace("1.0", "0.25"))
    assert "1 compiled, 1 cached" in changed(project, env).stderr
    assert spv(project, "a.frag") != old


def test_add_shader(case: tuple[Path, dict[str, str]]) -> None:
    project, env = case
    (project / "src" / "c.comp").write_text(C_COMP)
    assert "1 compiled, 2 cached" in changed(project, env).stderr
    assert spv(project, "c.comp")


def test_delete_shader(case: tuple[Path, dict[str, str]]) -> None:
    project, env = case
    (project / "src" / "b.vert").unlink()
    assert "0 compiled, 1 cached" in changed(project, env).stderr
    assert not (project / "build" / "shaders" / "b.vert.spv").exists()


def test_delete_output(case: tuple[Path, dict[str, str]]) -> None:
    project, env = case
    good = spv(project, "b.vert")
    (project / "build" / "shaders" / "b.vert.spv").unlink()
    assert changed(project, env).returncode == 0
    assert spv(project, "b.vert") == good


def test_modify_output(case: tuple[Path, dict[str, str]]) -> None:
    project, env = case
    good = spv(project, "b.vert")
    (project / "build" / "shaders" / "b.vert.spv").write_bytes(b"\0" * len(good))
    assert changed(project, env).returncode == 0
    assert spv(project, "b.vert") == good


def test_depfile(case: tuple[Path, dict[str, str]]) -> None:
    project, env = case
    dep = project / "build" / "shaders" / "b.vert.spv.d"
    good = dep.read_bytes()
    dep.unlink()
    assert changed(project, env, CASES["depfile"]).returncode == 0
    assert dep.read_bytes() == good


def test_config(case: tuple[Path, dict[str, str]]) -> None:
    project, env = case
    (project / "himalaya-shaderc.toml").write_text(CONFIG + 'profile = "debug"\n')
    assert "2 compiled" in changed(project, env).stderr


def test_environment(case: tuple[Path, dict[str, str]]) -> None:
    """Another value of a variable the tool reads (the remote cache)."""
    project, env = case
    remote = project / "remote"
    remote.mkdir()
    p = changed(project, dict(env, HIMALAYA_SHADERC_REMOTE=remote.as_uri()))
    assert p.returncode == 0, p.stderr


def test_shell_underscore(case: tuple[Path, dict[str, str]]) -> None:
    """bash sets $_ to the program it runs (`time himalaya-shaderc` gives
    /usr/bin/time): no build reads it, so another value still replays."""
    project, env = case
    p, normal = run(project, ["build"], dict(env, _="/usr/bin/time"))
    assert p.returncode == 0 and not normal, p.stderr


def test_argv(case: tuple[Path, dict[str, str]]) -> None:
    project, env = case
    p = changed(project, env, ["build", "-v"])
    assert "cached    src/a.frag" in p.stderr


def test_racy(case: tuple[Path, dict[str, str]]) -> None:
    """The build right after an edit leaves the record: the no-op after it
    is a replay, and prints what the normal no-op prints."""
    project, env = case
    (project / "src" / "b.vert").write_text(B_VERT.replace("0.0", "4.0"))
    time.sleep(FINE_WAIT_S)
    assert "1 compiled" in changed(project, env).stderr
    p, normal = run(project, ["build"], env)
    assert not normal and seconds_out(p.stderr) == "0 compiled, 2 cached, 0 failed, 0 warnings in N s\n"


def test_symlink(case: tuple[Path, dict[str, str]]) -> None:
    """SRC pointed at another tree: its shaders are built."""
    project, env = case
    link = project / "shaders"
    link.unlink()
    old = spv(project, "b.vert")
    link.symlink_to("src_b")
    assert changed(project, env, CASES["symlink"]).returncode == 0
    assert spv(project, "b.vert") != old
