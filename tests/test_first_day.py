"""A new user's first day: outputs, processes and file modes, through the real CLI."""
from __future__ import annotations

import json
import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import N_BUNDLED, SHADERS, write


def run(*args: str, cwd: Path, umask: int = 0o022, rc: int | None = None) -> subprocess.CompletedProcess[str]:
    """The real CLI in a subprocess, under ``umask``."""
    env = dict(os.environ, NO_COLOR="1")
    env.pop("FORCE_COLOR", None)
    p = subprocess.run([sys.executable, "-m", "himalaya_shaderc", *args], cwd=cwd, capture_output=True, text=True,
                       env=env, timeout=600, umask=umask)
    if rc is not None:
        assert p.returncode == rc, f"rc={p.returncode}\nstdout:\n{p.stdout}\nstderr:\n{p.stderr}"
    assert "Traceback" not in p.stderr, p.stderr
    return p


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
    assert f"warning: {empty}: no shaders found" in p.stderr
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

    from conftest import CORPUS

    env = dict(os.environ, NO_COLOR="1")
    p = subprocess.Popen([sys.executable, "-m", "himalaya_shaderc", "build", str(CORPUS), "-o", "o",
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
    from conftest import wheel_glslang_validator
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
