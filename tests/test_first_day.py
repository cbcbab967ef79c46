"""A new user's first day: outputs, processes and file modes, through the CLI
(a real subprocess wherever a umask, a signal or a process of its own matters)."""
from __future__ import annotations

import json
import os
import re
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from support import N_BUNDLED, SHADERS, cli, write


def run(*args: str, cwd: Path, umask: int | None = None, rc: int | None = None) -> subprocess.CompletedProcess[str]:
    """The CLI (in a subprocess under ``umask`` when one is given)."""
    return cli(*args, cwd=cwd, umask=umask, check_rc=rc)


def modes(folder: Path) -> dict[str, int]:
    return {p.relative_to(folder).as_posix(): stat.S_IMODE(p.stat().st_mode) for p in folder.rglob("*")}


@pytest.mark.parametrize("umask,file_mode,dir_mode", [(0o022, 0o644, 0o755), (0o002, 0o664, 0o775)])
def test_files_are_created_as_0666_minus_the_umask(tmp_path: Path, umask: int, file_mode: int, dir_mode: int) -> None:
    import shutil

    shutil.copytree(SHADERS, tmp_path / "shaders")
    run("build", "--depfile", "-q", cwd=tmp_path, umask=umask, rc=0)
    got = modes(tmp_path / "build") | {f"cache/{k}": v for k, v in modes(tmp_path / "cache").items()}
    files = {k for k in got if (tmp_path / k if k.startswith("cache/") else tmp_path / "build" / k).is_file()}
    assert any(k.endswith(".spv.d") for k in files) and any(k.endswith(".meta") for k in files)
    assert "shaders/manifest.json" in files and "cache/stats.log" in files
    assert {k: v for k, v in got.items() if k in files and v != file_mode} == {}
    assert {k: v for k, v in got.items() if k not in files and v != dir_mode} == {}


# ---- 1. a build removes only outputs of its own scope ----

@pytest.fixture
def proj(tmp_path: Path) -> Path:
    import shutil

    shutil.copytree(SHADERS, tmp_path / "P")
    return tmp_path


def spv(folder: Path) -> set[str]:
    return {p.relative_to(folder).as_posix() for p in folder.rglob("*.spv")}


def manifest(folder: Path) -> set[str]:
    return set(json.loads((folder / "manifest.json").read_text())["outputs"])


def test_naming_a_file_never_removes_another_output(proj: Path) -> None:
    run("build", "P/rt/closesthit.rchit", "-I", "P", "-o", "o", cwd=proj, rc=0)
    p = run("build", "P/forward.frag", "-I", "P", "-o", "o", "-v", "--depfile", cwd=proj, rc=0)
    assert "removed" not in p.stderr
    assert spv(proj / "o") == {"closesthit.rchit.spv", "forward.frag.spv"} == manifest(proj / "o")


def test_building_a_subfolder_keeps_the_rest_of_a_full_build(proj: Path) -> None:
    run("build", "P", "-o", "o", cwd=proj, rc=0)
    full = spv(proj / "o")
    assert len(full) == N_BUNDLED
    run("build", "P/rt", "-I", "P", "-o", "o", cwd=proj, rc=0)
    assert spv(proj / "o") >= full and manifest(proj / "o") >= full
    # a shader deleted under the folder that was scanned is still removed
    (proj / "P/skybox.frag").unlink()
    p = run("build", "P", "-o", "o", "--json", cwd=proj, rc=0)
    assert json.loads(p.stdout)["summary"]["removed"] == ["skybox.frag.spv"]
    assert "skybox.frag.spv" not in spv(proj / "o") | manifest(proj / "o")


@pytest.mark.parametrize("empty", ["emptydir", "headers_only"])
def test_an_empty_src_warns_and_removes_nothing(proj: Path, empty: str) -> None:
    run("build", "P", "-o", "o", cwd=proj, rc=0)
    (proj / "emptydir").mkdir()
    write(proj, {"headers_only/a.glsl": "float f() { return 1.0; }\n"})
    p = run("build", empty, "-o", "o", cwd=proj, rc=0)
    expected = {"emptydir": "warning: emptydir: no shaders found; nothing built or removed there",
                "headers_only": "warning: headers_only: none of its 1 .glsl files has a shader stage, so nothing "
                                "was built or removed there"}
    assert expected[empty] in p.stderr, p.stderr
    assert len(spv(proj / "o")) == N_BUNDLED == len(manifest(proj / "o"))


def test_concurrent_builds_into_one_folder_keep_every_manifest_entry(proj: Path) -> None:
    names = sorted(p.relative_to(proj).as_posix() for p in (proj / "P").glob("*.*") if p.suffix != ".glsl"
                   and p.suffix != ".toml")
    env = dict(os.environ, NO_COLOR="1")
    procs = [subprocess.Popen([sys.executable, "-m", "himalaya_shaderc", "build", n, "-I", "P", "-o", "o", "-q"],
                              cwd=proj, env=env, stderr=subprocess.PIPE) for n in names]
    assert [p.wait(timeout=300) for p in procs] == [0] * len(names)
    assert manifest(proj / "o") == {Path(n).name + ".spv" for n in names} == spv(proj / "o")


# ---- 2. two sources that map to one output ----

@pytest.mark.parametrize("args,a,b,out", [
    (["P", "other"], "P/forward.frag", "other/forward.frag", "o/forward.frag.spv"),
    (["a/texture.frag", "b/texture.frag"], "a/texture.frag", "b/texture.frag", "o/texture.frag.spv"),
])
def test_two_sources_for_one_output_is_a_usage_error(proj: Path, args: list[str], a: str, b: str, out: str) -> None:
    frag = (proj / "P/skybox.frag").read_text()
    write(proj, {"other/forward.frag": frag, "a/texture.frag": frag, "b/texture.frag": frag})
    p = run("build", *args, "-I", "P", "-o", "o", cwd=proj, rc=2)
    assert f"error: {a} and {b} would both be written to {out}" in p.stderr
    assert not (proj / "o").exists()      # found before anything was compiled


# ---- 3. workers die with their parent ----

def _session(sid: int) -> list[int]:
    """Pids of the live processes in session ``sid`` (zombies left out)."""
    out = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                fields = Path(f"/proc/{d}/stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[3]) == sid and fields[0] != "Z":
                out.append(int(d))
    return out


def test_kill_9_of_a_build_leaves_no_worker_and_the_reader_gets_eof(tmp_path: Path) -> None:
    import signal
    import time

    from support import compute_shaders

    write(tmp_path, compute_shaders(400))
    env = dict(os.environ, NO_COLOR="1")
    p = subprocess.Popen([sys.executable, "-m", "himalaya_shaderc", "build", "s", "-o", "o",
                          "--cache-dir", "c", "-j", "2"], cwd=tmp_path, env=env, stdout=subprocess.PIPE,
                         stderr=subprocess.STDOUT, start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        while len(_session(p.pid)) < 3 and time.monotonic() < deadline:   # the build and its two workers
            time.sleep(0.05)
        assert len(_session(p.pid)) >= 3, "the build never started its workers"
        p.send_signal(signal.SIGKILL)
        p.wait()
        time.sleep(1.0)
        assert _session(p.pid) == []
        import selectors

        sel = selectors.DefaultSelector()
        sel.register(p.stdout, selectors.EVENT_READ)
        end = time.monotonic() + 8
        while time.monotonic() < end:
            if sel.select(timeout=end - time.monotonic()) and not os.read(p.stdout.fileno(), 65536):
                break
        else:
            pytest.fail("the pipe never reached end-of-file")
    finally:
        for pid in _session(p.pid):
            os.kill(pid, signal.SIGKILL)


# ---- 5. watch with a missing SRC ----

def test_watch_of_a_missing_src_exits_2_at_once(tmp_path: Path) -> None:
    env = dict(os.environ, NO_COLOR="1")
    try:
        p = subprocess.run([sys.executable, "-m", "himalaya_shaderc", "watch", "nosuch", "--json"], cwd=tmp_path,
                           env=env, capture_output=True, text=True, timeout=20)
    except subprocess.TimeoutExpired as e:
        pytest.fail(f"watch kept running: {e.stdout!r}")
    assert p.returncode == 2
    assert "nosuch: no such file or folder" in p.stderr and "Traceback" not in p.stderr
    event = json.loads(p.stdout)         # one event line, as every watch event
    assert event["event"] == "error" and event["diagnostics"][0]["message"].startswith("nosuch: no such file")


# ---- 6. cache commands: clean errors ----

@pytest.mark.parametrize("sub", [["stats"], ["verify"], ["clear"], ["trim", "--max-size", "1K"]])
def test_cache_commands_report_a_config_error_without_traceback(tmp_path: Path, sub: list[str]) -> None:
    (tmp_path / "himalaya-shaderc.toml").write_text('profil = "debug"\n')
    p = run("cache", *sub, cwd=tmp_path, rc=2)
    assert "himalaya-shaderc.toml:1: unknown key 'profil'; did you mean 'profile'?" in p.stderr


@pytest.mark.parametrize("sub", [["clear"], ["trim", "--max-size", "1K"]])
def test_cache_clear_and_trim_on_a_read_only_cache_exit_2(proj: Path, sub: list[str], monkeypatch) -> None:
    from click.testing import CliRunner

    from himalaya_shaderc.cli import main

    run("build", "P", "-o", "o", "-q", cwd=proj, rc=0)
    before = sorted(p.name for p in (proj / "cache").rglob("*"))
    real_unlink = os.unlink

    def unlink(path, *a, **k):  # noqa: ANN001 - the cache folder is read-only
        if os.path.abspath(path).startswith(str(proj / "cache")):
            raise PermissionError(13, "Permission denied", str(path))
        return real_unlink(path, *a, **k)

    monkeypatch.setattr(os, "unlink", unlink)
    monkeypatch.chdir(proj)
    r = CliRunner().invoke(main, ["cache", *sub])
    assert r.exit_code == 2, r.output
    assert r.exception is None or isinstance(r.exception, SystemExit)
    assert "error: cannot remove" in r.output and "Permission denied" in r.output and "hint:" in r.output
    assert sorted(p.name for p in (proj / "cache").rglob("*")) == before


# ---- 7. the include chain of a header's second inclusion ----

@pytest.mark.parametrize("engine", ["glslang"])
def test_the_chain_of_an_error_in_a_second_inclusion(tmp_path: Path, engine: str, monkeypatch) -> None:
    from support import wheel_glslang_validator
    from himalaya_shaderc import CompileOptions, ShaderCompiler

    if engine == "glslangValidator" and wheel_glslang_validator():
        monkeypatch.setenv("HIMALAYA_SHADERC_GLSLANG_VALIDATOR", wheel_glslang_validator())
    write(tmp_path, {
        "x.glsl": "float fx() { return 1.0; }\n",                      # no guard: the second copy fails
        "y.glsl": "// y\n#include \"x.glsl\"\nfloat fy() { return 2.0; }\n",
        "a.comp": "#version 460\n#include \"x.glsl\"\n#include \"y.glsl\"\nlayout(local_size_x = 1) in;\n"
                  "void main() {}\n",
    })
    c = ShaderCompiler(CompileOptions(include_roots=(tmp_path,), project_dir=tmp_path), engine=engine, fallback=False)
    r = c.compile_from_file(tmp_path / "a.comp")
    errors = [d for d in r.diagnostics if d.severity == "error" and d.file == str(tmp_path / "x.glsl")]
    assert errors and not r.ok, [d.format() for d in r.diagnostics]
    assert [d.chain for d in errors] == [[f"{tmp_path}/y.glsl:2", f"{tmp_path}/a.comp:3"]] * len(errors)


# ---- 8. warnings: shown once, replayed from the cache, counted, --Werror ----

WARN_COMP = "#version 460\n#extension GL_EXT_nonexistent : warn\nlayout(local_size_x = 1) in;\nvoid main() {}\n"
WARNING = "w.comp:2: warning: '#extension' : extension not supported: GL_EXT_nonexistent"


def test_warnings_are_shown_once_replayed_on_hits_and_counted(tmp_path: Path) -> None:
    write(tmp_path, {"s/w.comp": WARN_COMP, "s/ok.comp": "#version 460\nlayout(local_size_x = 1) in;\nvoid main() {}\n"})
    for out in ("o", "o", "o2"):        # compiled; served by the build index; served by the disk cache
        p = run("build", "s", "-o", out, cwd=tmp_path, rc=0)
        assert p.stderr.count(WARNING) == 1, p.stderr
        assert ", 1 warning " in p.stderr
        doc = json.loads(run("build", "s", "-o", out, "--json", cwd=tmp_path, rc=0).stdout)
        assert doc["summary"]["shader_warnings"] == 1
        w = next(s for s in doc["shaders"] if s["source"] == "s/w.comp")
        assert [(d["line"], d["severity"]) for d in w["diagnostics"]] == [(2, "warning")]
    assert WARNING not in run("build", "s", "-o", "o", "-q", cwd=tmp_path, rc=0).stderr


def test_werror_fails_a_shader_with_a_warning(tmp_path: Path) -> None:
    write(tmp_path, {"s/w.comp": WARN_COMP})
    run("build", "s", "-o", "o", cwd=tmp_path, rc=0)             # a good build first: cached, indexed
    (tmp_path / "o/w.comp.spv").unlink()
    p = run("build", "s", "-o", "o", "--Werror", cwd=tmp_path, rc=1)
    assert "w.comp:2: error: '#extension' : extension not supported: GL_EXT_nonexistent (--Werror)" in p.stderr
    assert "0 compiled, 0 cached, 1 failed" in p.stderr
    assert not (tmp_path / "o/w.comp.spv").exists()
    run("build", "s", "-o", "o", cwd=tmp_path, rc=0)
    assert run("build", "s", "-o", "o", "--Werror", cwd=tmp_path).returncode == 1   # from the index too


# ---- 9. -j has a ceiling ----

def test_j_1000_starts_no_more_workers_than_cores(proj: Path) -> None:
    import time

    cores = len(os.sched_getaffinity(0))
    env = dict(os.environ, NO_COLOR="1")
    p = subprocess.Popen([sys.executable, "-m", "himalaya_shaderc", "build", "P", "-o", "o", "-j", "1000", "-q"],
                         cwd=proj, env=env, stderr=subprocess.PIPE, start_new_session=True)
    most = 0
    try:
        while p.poll() is None:
            most = max(most, len(_session(p.pid)))
            time.sleep(0.005)
    finally:
        for pid in _session(p.pid):
            os.kill(pid, 9)
    assert p.returncode == 0, p.stderr.read()
    assert 1 <= most <= 1 + cores


# ---- 10. --check writes nothing ----

def _tree(folder: Path) -> dict[str, tuple[int, int]]:
    return {p.relative_to(folder).as_posix(): (p.stat().st_size, p.stat().st_mtime_ns)
            for p in folder.rglob("*") if p.is_file()}


def test_check_writes_nothing_and_sees_a_missing_depfile(proj: Path) -> None:
    run("build", "P", "-o", "o", "--depfile", cwd=proj, rc=0)
    f = proj / "P/fullscreen.vert"
    f.write_text(f.read_text().replace("0.0, 1.0);", "0.5, 1.0);"))     # a miss: would store an entry
    cache, out = _tree(proj / "cache"), _tree(proj / "o")
    p = run("build", "P", "-o", "o", "--depfile", "--check", cwd=proj, rc=1)
    assert "would change: o/fullscreen.vert.spv" in p.stderr
    assert _tree(proj / "cache") == cache and _tree(proj / "o") == out
    f.write_text(f.read_text().replace("0.5, 1.0);", "0.0, 1.0);"))
    run("build", "P", "-o", "o", "--depfile", "--check", cwd=proj, rc=0)
    (proj / "o/forward.frag.spv.d").unlink()
    p = run("build", "P", "-o", "o", "--depfile", "--check", cwd=proj, rc=1)
    assert "would change: o/forward.frag.spv.d" in p.stderr


# ---- 11. cache stats counts build-index hits ----

def test_cache_stats_counts_index_hits_and_names_the_tier(proj: Path) -> None:
    import time

    time.sleep(2.1)        # sources older than the racy window: the build index may vouch for them
    for _ in range(3):
        run("build", "P", "-o", "o", "-q", cwd=proj, rc=0)
    s = json.loads(run("cache", "stats", "--json", cwd=proj, rc=0).stdout)
    assert s["misses"] == N_BUNDLED and s["index_hits"] + s["hits"] == 2 * N_BUNDLED and s["index_hits"] > 0
    assert s["hit_rate"] == pytest.approx(2 / 3)
    text = run("cache", "stats", cwd=proj, rc=0).stdout
    assert (f"{2 * N_BUNDLED} hits ({s['index_hits']} build index, {s['hits']} disk, 0 remote), "
            f"{N_BUNDLED} misses, hit rate 66.7 %") in text


# ---- 14. the README's Python runs, and its statements hold ----

def test_the_readme_python_blocks_run(tmp_path: Path, monkeypatch) -> None:
    import re
    import shutil

    from support import REPO

    blocks = re.findall(r"```python\n(.*?)```", (REPO / "README.md").read_text(), re.S)
    assert blocks
    shutil.copytree(SHADERS, tmp_path / "shaders")
    # the manifest lookup block reads a build of the bundled tree with its permutation
    (tmp_path / "himalaya-shaderc.toml").write_text(
        'permutations = { "depth_prepass.frag" = { ALPHA_MASK = [0, 1] } }\n')
    run("build", cwd=tmp_path, rc=0)
    monkeypatch.chdir(tmp_path)
    seen = set()
    for code in blocks:
        scope: dict = {}
        exec(compile(code, "README.md", "exec"), scope)
        if "result" in scope:                 # the compile API
            result = scope["result"]
            assert result.ok and result.words[0] == 0x07230203
            for d in result.diagnostics:      # the attributes the comment names
                assert {"file", "line", "severity", "message", "chain"} <= set(vars(d))
            seen.add("compile")
        else:                                 # the manifest lookup, with the value its comment names
            assert scope["rel"] == "depth_prepass.frag.ALPHA_MASK-1.spv"
            seen.add("manifest")
    assert seen == {"compile", "manifest"}
    assert any(re.search(r"# file, line, severity, message, chain\b", b) for b in blocks)


def test_the_readme_size_suffixes_are_those_parse_size_takes() -> None:
    import re

    from support import REPO
    from himalaya_shaderc.config import parse_size
    from himalaya_shaderc.errors import UsageError

    listed = re.search(r"Sizes take ([A-Z, ]+) suffixes", (REPO / "README.md").read_text()).group(1)
    suffixes = [s.strip() for s in listed.split(",")]
    assert [parse_size("3" + s) for s in suffixes] == [3 * 1024 ** (i + 1) for i in range(len(suffixes))]
    with pytest.raises(UsageError):
        parse_size("3P")                     # the next one is not taken, so the list is complete
    assert suffixes == ["K", "M", "G", "T"]


# ---- 12. terminal output ----

def on_terminal(*args: str, cwd: Path, columns: int = 80) -> tuple[int, str]:
    """The real CLI with stderr on a pseudo-terminal (rich's fancy output): (rc, what the terminal got)."""
    import fcntl
    import pty
    import struct
    import termios

    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, columns, 0, 0))
    env = {k: v for k, v in os.environ.items() if k not in ("NO_COLOR", "FORCE_COLOR", "COLUMNS", "LINES")}
    env["TERM"] = "xterm-256color"
    p = subprocess.Popen([sys.executable, "-m", "himalaya_shaderc", *args], cwd=cwd, env=env,
                         stdout=subprocess.DEVNULL, stderr=slave, stdin=subprocess.DEVNULL)
    os.close(slave)
    chunks = []
    while True:
        try:
            data = os.read(master, 65536)
        except OSError:         # EIO: the other side closed
            break
        if not data:
            break
        chunks.append(data)
    os.close(master)
    return p.wait(timeout=120), b"".join(chunks).decode("utf-8", "replace")


def segments(text: str) -> list[str]:
    """What a terminal shows, cut wherever the cursor leaves a line (newline,
    carriage return, erase line, cursor up, to column), colour codes gone."""
    import re

    parts = re.split(r"\r|\n|\x1b\[2K|\x1b\[\d*[AG]", text)
    return [re.sub(r"\x1b\[[0-9;?]*[A-Za-z]", "", p) for p in parts if p]


LONG = "an_identifier_long_enough_to_pass_eighty_columns_on_its_own_" * 2


def test_a_terminal_gets_one_error_prefix_and_unwrapped_lines(tmp_path: Path) -> None:
    write(tmp_path, {"s/bad.comp": f"#version 460\nlayout(local_size_x = 1) in;\nvoid main() {{ {LONG}; }}\n"})
    rc, out = on_terminal("build", "s", "-o", "o", cwd=tmp_path)
    assert rc == 1
    line = next(ln for ln in segments(out) if "bad.comp:3" in ln)
    assert line.startswith("s/bad.comp:3: error: ") and line.count("error:") == 1
    assert LONG in line          # one line, however wide: no hard wrap at 80 columns


def test_paths_are_relative_throughout_and_control_characters_escaped(tmp_path: Path) -> None:
    write(tmp_path, {"s/inc/h.glsl": "// \x1b]0;owned\x07 title\nfloat f() { return undefined_name; }\n",
                     "s/a.frag": '#version 460\n#include "inc/h.glsl"\nvoid main() {}\n'})
    p = run("build", "s", "-o", "o", cwd=tmp_path, rc=1)
    assert "s/inc/h.glsl:2: error:" in p.stderr and "\n  included from s/a.frag:2" in p.stderr
    assert str(tmp_path) not in p.stderr
    write(tmp_path, {"s/b.frag": "#version 460\nvoid main() { x\x1b]0;owned\x07; }\n"})
    p = run("build", "s/b.frag", "-o", "o", cwd=tmp_path, rc=1)
    assert "\x1b" not in p.stderr and "\x07" not in p.stderr
    assert "x\\x1b]0;owned\\x07;" in p.stderr


def slow_validator(folder: Path, marker: str, seconds: float) -> dict[str, str]:
    """The environment of a build whose glslangValidator (Debian's) sleeps
    ``seconds`` on each shader whose text holds ``marker``."""
    import shutil

    fake = folder / "slow-validator"
    fake.write_text(f'#!/bin/sh\nfor last; do :; done\nif [ -f "$last" ] && grep -q -e "{marker}" -- "$last"; then '
                    f'sleep {seconds}; fi\nexec {shutil.which("glslangValidator")} "$@"\n')
    fake.chmod(0o755)
    return {"HIMALAYA_SHADERC_GLSLANG_VALIDATOR": str(fake)}


@pytest.mark.slow
def test_the_progress_bar_shows_count_rate_and_eta(tmp_path: Path, monkeypatch) -> None:
    body = "#version 460\nlayout(local_size_x = 1) in;\nvoid main() {{ float x = {k}.0; }}\n"
    write(tmp_path, {f"s/k{k:02}.comp": body.format(k=k) for k in range(6)})
    for k, v in slow_validator(tmp_path, "local_size_x", 0.5).items():
        monkeypatch.setenv(k, v)
    rc, out = on_terminal("build", "s", "-o", "o", "-j", "1", "--engine", "glslangValidator", cwd=tmp_path,
                          columns=120)
    assert rc == 0, out
    text = "\n".join(segments(out))
    import re

    assert re.search(r"\b[1-5]/6\b", text), text    # done/total, while it runs
    assert re.search(r"\d+(\.\d+)? shaders/s", text)     # the rate
    assert re.search(r"ETA \d+:\d\d:\d\d|ETA -:--:--", text)


@pytest.mark.slow
def test_a_failure_is_printed_when_it_happens(tmp_path: Path) -> None:
    import time

    write(tmp_path, {"s/a_bad.frag": "#version 460\nvoid main() { nope; }\n",
                     "s/z_slow.frag": "#version 460\n// SLOW\nvoid main() {}\n"})
    env = dict(os.environ, NO_COLOR="1", **slow_validator(tmp_path, "SLOW", 4))
    p = subprocess.Popen([sys.executable, "-m", "himalaya_shaderc", "build", "s", "-o", "o", "-j", "1",
                          "--engine", "glslangValidator"], cwd=tmp_path, env=env, stderr=subprocess.PIPE, text=True)
    seen = None
    for line in p.stderr:
        if "a_bad.frag:2: error:" in line and seen is None:
            seen = time.monotonic()
    p.wait()
    end = time.monotonic()
    assert p.returncode == 1 and seen is not None
    assert end - seen > 2.5          # printed before the slow shader finished, not with the summary


def test_watch_stops_on_sigterm_quietly(tmp_path: Path) -> None:
    import signal
    import time

    write(tmp_path, {"s/a.comp": "#version 460\nlayout(local_size_x = 1) in;\nvoid main() {}\n"})
    env = dict(os.environ, NO_COLOR="1")
    p = subprocess.Popen([sys.executable, "-m", "himalaya_shaderc", "watch", "s", "-o", "o"], cwd=tmp_path, env=env,
                         stderr=subprocess.PIPE, text=True)
    try:
        for line in p.stderr:
            if line.startswith("watching "):
                break
        time.sleep(0.3)
        p.send_signal(signal.SIGTERM)
        rest = p.stderr.read()
        assert p.wait(timeout=10) == 0
    finally:
        if p.poll() is None:
            p.kill()
    assert "KeyboardInterrupt" not in rest and "Traceback" not in rest, rest


# ---- 13. no silent skips ----

def test_a_misspelt_pyproject_table_is_an_error(tmp_path: Path) -> None:
    write(tmp_path, {"pyproject.toml": '[project]\nname = "x"\n\n[tool.himalaya_shaderc]\nprofile = "debug"\n',
                     "shaders/a.comp": "#version 460\nlayout(local_size_x = 1) in;\nvoid main() {}\n"})
    p = run("build", cwd=tmp_path, rc=2)
    assert "pyproject.toml:4: unknown table [tool.himalaya_shaderc]; did you mean [tool.himalaya-shaderc]?" in p.stderr
    assert not (tmp_path / "build").exists()


def test_two_config_files_are_an_error_naming_both(tmp_path: Path) -> None:
    write(tmp_path, {"pyproject.toml": '[tool.himalaya-shaderc]\nprofile = "debug"\n',
                     "himalaya-shaderc.toml": 'profile = "release"\n',
                     "shaders/a.comp": "#version 460\nlayout(local_size_x = 1) in;\nvoid main() {}\n"})
    p = run("build", cwd=tmp_path, rc=2)
    assert ("both himalaya-shaderc.toml and the [tool.himalaya-shaderc] table of "
            "pyproject.toml configure himalaya-shaderc") in p.stderr


def test_a_symlinked_subfolder_is_warned_about(tmp_path: Path) -> None:
    write(tmp_path, {"elsewhere/b.comp": "#version 460\nlayout(local_size_x = 1) in;\nvoid main() {}\n",
                     "s/a.comp": "#version 460\nlayout(local_size_x = 1) in;\nvoid main() {}\n"})
    (tmp_path / "s/linked").symlink_to(tmp_path / "elsewhere")
    p = run("build", "s", "-o", "o", cwd=tmp_path, rc=0)
    assert "warning: s/linked: a symlink to a folder, not followed (name its target as a SRC to build it)" in p.stderr
    doc = json.loads(run("build", "s", "-o", "o", "--json", cwd=tmp_path, rc=0).stdout)
    assert doc["summary"]["warnings"] == ["s/linked: a symlink to a folder, not followed (name its target as a SRC "
                                          "to build it)"]


def test_junit_naming_a_folder_exits_2_before_any_work(proj: Path) -> None:
    (proj / "reports").mkdir()
    p = run("pipelines", "P/pipelines.toml", "--junit", "reports", cwd=proj, rc=2)
    assert "error: --junit reports: is a folder" in p.stderr
    assert not (proj / "cache").exists()        # nothing compiled, no device opened


# ---- 14. messages that say what happened ----

def test_fail_fast_counts_only_the_failure(proj: Path) -> None:
    write(proj, {"P/aaa_bad.frag": "#version 460\nvoid main() { nope; }\n"})
    p = run("build", "P", "-o", "o", "--fail-fast", "-j", "1", cwd=proj, rc=1)
    assert f"0 compiled, 0 cached, 1 failed, {N_BUNDLED} skipped (--fail-fast)" in p.stderr
    doc = json.loads(run("build", "P", "-o", "o2", "--fail-fast", "-j", "1", "--json", cwd=proj, rc=1).stdout)
    assert (doc["summary"]["failed"], doc["summary"]["skipped"]) == (1, N_BUNDLED)
    assert {s["status"] for s in doc["shaders"] if s["source"] != "P/aaa_bad.frag"} == {"skipped"}


@pytest.mark.parametrize("value", ["A=1\\\\", "A=x\\\\"])
def test_a_define_ending_in_a_backslash_is_refused(tmp_path: Path, value: str) -> None:
    write(tmp_path, {"s/a.comp": "#version 460\nlayout(local_size_x = 1) in;\nvoid main() {}\n"})
    p = run("build", "s", "-o", "o", "-D", value.replace("\\\\", "\\"), "-D", "B=2", cwd=tmp_path, rc=2)
    assert "a value cannot end with a backslash" in p.stderr


def test_an_all_cached_pipelines_run_does_not_say_on_not_started(proj: Path) -> None:
    run("pipelines", "P/pipelines.toml", "-q", cwd=proj, rc=0)
    p = run("pipelines", "P/pipelines.toml", cwd=proj, rc=0)
    last = p.stderr.strip().splitlines()[-1]
    assert re.fullmatch(r"\d+ cached(, \d+ skipped)? in \d+\.\d\d s no device needed \(all cached\)", last), last


def test_an_output_folder_that_is_a_file_is_named_a_file(proj: Path) -> None:
    (proj / "afile").write_text("x")
    p = run("build", "P", "-o", "afile", cwd=proj, rc=2)
    assert "error: cannot create output folder afile: it is a file" in p.stderr
    p = run("build", "P", "-o", "afile/sub", cwd=proj, rc=2)
    assert "error: cannot create output folder afile/sub: afile is a file" in p.stderr


# ---- the first day, end to end ----

def test_readme_command_then_one_file_keeps_every_output_0644(tmp_path: Path) -> None:
    import shutil

    from support import REPO

    shutil.copytree(SHADERS, tmp_path / "shaders")
    shutil.copy(REPO / "pyproject.toml", tmp_path / "pyproject.toml")     # its permutations too
    run("build", "shaders/", cwd=tmp_path, rc=0)
    out = tmp_path / "build/shaders"
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert len([p for p in before if p.suffix == ".spv"]) == N_BUNDLED + 1      # depth prepass: 2 variants
    p = run("build", "shaders/forward.frag", "-o", "build/shaders", "-v", cwd=tmp_path, rc=0)
    assert "removed" not in p.stderr
    after = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert after == before
    files = [p for p in (tmp_path / "build").rglob("*") if p.is_file()] + \
        [p for p in (tmp_path / "cache").rglob("*") if p.is_file()]
    assert {oct(stat.S_IMODE(p.stat().st_mode)) for p in files} == {"0o644"}


def test_the_junit_report_is_0644_under_umask_022(proj: Path) -> None:
    run("pipelines", "P/pipelines.toml", "-q", "--junit", "reports/junit.xml", cwd=proj, umask=0o022, rc=0)
    assert oct(stat.S_IMODE((proj / "reports/junit.xml").stat().st_mode)) == "0o644"
