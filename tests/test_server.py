"""The build server (himalaya_shaderc/server/, the console script
himalaya-shaderc-server): a served build is the same build as an
in-process one: same bytes, exit codes, messages, folder, environment; it
survives a crashing or interrupted build; a server of other code is never
used; `himalaya-shaderc build` never goes to it."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from support import N_BUNDLED, SHADERS, write
from faults import command as fault_command

from himalaya_shaderc.faults import FaultPlan

ENV = {"NO_COLOR": "1"}


def hs(*args: str, cwd: Path, env: dict[str, str] | None = None, module: str = "himalaya_shaderc.server",
       **kw) -> subprocess.CompletedProcess[str]:
    """`himalaya-shaderc-server ARGS` (or, with module="himalaya_shaderc", `himalaya-shaderc ARGS`)."""
    e = {**os.environ, **ENV, **(env or {})}
    return subprocess.run([sys.executable, "-m", module, *args], cwd=cwd, capture_output=True,
                          text=True, env=e, timeout=300, **kw)


def one_shot(*args: str, cwd: Path, **kw) -> subprocess.CompletedProcess[str]:
    return hs(*args, cwd=cwd, module="himalaya_shaderc", **kw)


def status(cwd: Path) -> dict | None:
    p = hs("status", "--json", cwd=cwd)
    doc = json.loads(p.stdout)
    return doc if doc.get("running") else None


def start_server(d: Path) -> None:
    p = hs("start", "--idle", "300", cwd=d.parent, env={"HIMALAYA_SHADERC_SERVER_DIR": str(d)})
    assert p.returncode == 0, p.stderr
    assert "started" in p.stdout


@pytest.fixture(scope="module")
def module_server(tmp_path_factory: pytest.TempPathFactory):
    """One server for the tests that leave it running (each test's build
    counts are relative); started once per module and test process."""
    d = tmp_path_factory.mktemp("shared-srv") / "srv"
    start_server(d)
    yield d
    hs("stop", cwd=d.parent, env={"HIMALAYA_SHADERC_SERVER_DIR": str(d)})


@pytest.fixture
def server(module_server: Path, monkeypatch: pytest.MonkeyPatch):
    monkeypatch.setenv("HIMALAYA_SHADERC_SERVER_DIR", str(module_server))
    if status(module_server) is None:       # a test before stopped it: fail that one, not this one
        start_server(module_server)
    return module_server


@pytest.fixture
def own_server(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    """A server of this test's own, for a test that ends it."""
    d = tmp_path / "srv"
    monkeypatch.setenv("HIMALAYA_SHADERC_SERVER_DIR", str(d))
    start_server(d)
    yield d
    hs("stop", cwd=tmp_path)


def spv(out: Path) -> dict[str, bytes]:
    return {p.relative_to(out).as_posix(): p.read_bytes() for p in out.rglob("*.spv")}


def test_served_build_is_the_in_process_build(server: Path, project: Path) -> None:
    before = status(project)["builds"]
    a = hs("build", "shaders", "-o", "out-a", "--cache-dir", "cache-a", "--json", cwd=project)
    assert a.returncode == 0, a.stderr
    assert status(project)["builds"] == before + 1
    b = one_shot("build", "shaders", "-o", "out-b", "--cache-dir", "cache-b", "--json", cwd=project)
    assert b.returncode == 0, b.stderr
    assert status(project)["builds"] == before + 1          # himalaya-shaderc build ran here, not there
    da, db = json.loads(a.stdout), json.loads(b.stdout)
    assert da["summary"]["compiled"] == db["summary"]["compiled"] == N_BUNDLED
    assert spv(project / "out-a") == spv(project / "out-b") and len(spv(project / "out-a")) == N_BUNDLED
    assert ((project / "out-a/manifest.json").read_text().replace("out-a", "")
            == (project / "out-b/manifest.json").read_text().replace("out-b", ""))
    # served again: a no-op from the cache the first build wrote, as in-process
    again = hs("build", "shaders", "-o", "out-a", "--cache-dir", "cache-a", "--json", cwd=project)
    assert json.loads(again.stdout)["summary"]["compiled"] == 0
    last = status(project)["last_build"]
    assert last["exit"] == 0 and last["cpu_s"] > 0 and last["peak_kb"] > 0


def test_served_errors_exit_codes_and_messages(server: Path, tmp_path: Path) -> None:
    write(tmp_path, {"s/ok.frag": "#version 450\nlayout(location=0) out vec4 o;\nvoid main() { o = vec4(1); }\n",
                     "s/bad.frag": "#version 450\nvoid main() {\n  undefined_thing();\n}\n"})
    p = hs("build", "s", cwd=tmp_path)
    q = one_shot("build", "s", "-o", "b2", "--cache-dir", "c2", cwd=tmp_path)
    assert p.returncode == q.returncode == 1
    assert "bad.frag:3" in p.stderr and "Traceback" not in p.stderr
    assert p.stderr.replace("c2", "cache").splitlines()[0] == q.stderr.splitlines()[0]
    assert (tmp_path / "build/shaders/ok.frag.spv").exists()
    assert not (tmp_path / "build/shaders/bad.frag.spv").exists()
    u = hs("build", "nowhere", cwd=tmp_path)
    assert u.returncode == 2 and "nowhere: no such file or folder" in u.stderr


def test_served_build_takes_the_callers_folder_environment_and_umask(server: Path, tmp_path: Path) -> None:
    write(tmp_path, {"proj/s/a.comp": "#version 450\nlayout(local_size_x = N) in;\nvoid main() {}\n",
                     "proj/pyproject.toml": "[tool.himalaya-shaderc]\nout = \"made\"\n"})
    proj = tmp_path / "proj"
    p = hs("build", "s", "-D", "N=4", cwd=proj, env={"HIMALAYA_SHADERC_REMOTE": ""})
    assert p.returncode == 0, p.stderr
    assert (proj / "made/a.comp.spv").exists()        # relative paths and the project config of the caller's folder
    # the caller's environment: a remote named only there is used (a bad URL is a usage error)
    p = hs("build", "s", "-D", "N=4", cwd=proj, env={"HIMALAYA_SHADERC_REMOTE": "gopher://x"})
    assert p.returncode == 2 and "gopher" in p.stderr
    # the caller's umask
    out = {}
    for how in ("himalaya_shaderc.server", "himalaya_shaderc"):
        d = f"o-{how}"
        subprocess.run(f"umask 027; exec {sys.executable} -m {how} build s -D N=4 -o {d} "
                       f"--cache-dir c-{how}", shell=True, cwd=proj, check=True, env={**os.environ, **ENV})
        out[how] = {p.relative_to(proj / d).as_posix(): p.stat().st_mode for p in (proj / d).rglob("*")}
    assert out["himalaya_shaderc.server"] == out["himalaya_shaderc"]


def test_closed_stdin_and_stdout_to_a_file(server: Path, project: Path) -> None:
    with open(project / "report.json", "w") as f:
        p = subprocess.run(f"exec {sys.executable} -m himalaya_shaderc.server build shaders --json 0<&-", shell=True,
                           cwd=project, stdout=f, stderr=subprocess.PIPE, text=True, env={**os.environ, **ENV})
    assert p.returncode == 0, p.stderr
    assert json.loads((project / "report.json").read_text())["summary"]["compiled"] == N_BUNDLED
    assert status(project)["last_build"]["exit"] == 0


@pytest.fixture
def killing_server(tmp_path_factory: pytest.TempPathFactory, project: Path, monkeypatch: pytest.MonkeyPatch):
    """A server whose first build to reach its third atomic write into the
    project SIGKILLs itself half-way through it (tests/faults.py); later
    builds run whole."""
    d = tmp_path_factory.mktemp("srv")
    d.chmod(0o700)
    monkeypatch.setenv("HIMALAYA_SHADERC_SERVER_DIR", str(d))
    flag = d / "kill-once"
    flag.touch()
    proc = subprocess.Popen(fault_command(FaultPlan(kill_at_write=3, kill_once=flag, kill_under=project),
                                          "himalaya_shaderc.server.daemon", "--idle", "300"),
                            cwd=d, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, env={**os.environ, **ENV}, start_new_session=True)
    deadline = time.monotonic() + 60
    while status(d) is None:
        assert proc.poll() is None and time.monotonic() < deadline, "the server did not start"
        time.sleep(0.1)
    yield d
    hs("stop", cwd=d)
    proc.wait(30)


def test_a_build_killed_in_the_server_is_reported_and_the_server_lives(killing_server: Path, project: Path) -> None:
    # every entry cached first (a one-shot build elsewhere), so that the served build's own process writes
    # the outputs: compiles run in forked workers, whose death would fail only their shader
    warm = hs("build", "shaders", "-q", "-o", str(project.parent / "warm"), cwd=project, module="himalaya_shaderc")
    assert warm.returncode == 0, warm.stderr
    p = hs("build", "shaders", "-j", "1", cwd=project)
    assert p.returncode == 128 + signal.SIGKILL
    assert "killed by signal 9" in p.stderr
    assert status(project) is not None
    # the third write into the project (its third output) was cut half-way: only its temp file
    leftovers = [q for q in (project / "build").rglob("*") if q.is_file() and q.name.endswith(".tmp")]
    assert len(leftovers) == 1 and leftovers[0].name.startswith(".") and leftovers[0].name.count(".spv.") == 1
    assert len(list((project / "build").rglob("*.spv"))) == 2
    ok = hs("build", "shaders", "--json", cwd=project)
    assert ok.returncode == 0, ok.stderr
    assert all(s["status"] in ("compiled", "cached") for s in json.loads(ok.stdout)["shaders"])
    spv = list((project / "build").rglob("*.spv"))
    assert len(spv) == N_BUNDLED and all(q.read_bytes()[:4] == b"\x03\x02\x23\x07" for q in spv)


def test_ctrl_c_reaches_the_served_build(server: Path, tmp_path: Path) -> None:
    body = "#version 450\nlayout(local_size_x = 1) in;\nlayout(binding = 0) buffer B {{ float v[]; }};\n" \
           "void main() {{ float x = 0.0; for (int i = 0; i < 64; ++i) x += sin(float(i) * {k}.0); v[0] = x; }}\n"
    write(tmp_path, {f"s/k{k}.comp": body.format(k=k) for k in range(400)})
    proc = subprocess.Popen([sys.executable, "-m", "himalaya_shaderc.server", "build", "s", "-j", "1"], cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env={**os.environ, **ENV})
    time.sleep(0.6)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    assert status(tmp_path)["last_build"]["exit"] == 130
    again = hs("build", "s", "--json", cwd=tmp_path)
    assert again.returncode == 0
    assert len(spv(tmp_path / "build/shaders")) == 400


def test_a_server_of_other_code_is_never_used(own_server: Path, project: Path, monkeypatch: pytest.MonkeyPatch,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    from himalaya_shaderc.server import client, protocol as srv

    monkeypatch.setattr(srv, "identity", lambda: "not-this-code")
    monkeypatch.chdir(project)
    assert client.served(["build", "shaders"]) is None          # refused: nothing ran there
    assert "older code" in capsys.readouterr().err
    deadline = time.monotonic() + 10
    while srv.socket_path().exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not srv.socket_path().exists()                      # and that server went away
    assert not (project / "build").exists()
    p = hs("build", "shaders", cwd=project)                     # so this one builds in-process
    assert p.returncode == 0 and f"{N_BUNDLED} compiled" in p.stderr


@pytest.mark.slow
def test_start_stop_status_and_idle_exit(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("HIMALAYA_SHADERC_SERVER_DIR", str(tmp_path / "srv"))
    assert hs("status", cwd=tmp_path).returncode == 1
    assert hs("stop", cwd=tmp_path).stdout.strip() == "not running"
    assert hs("start", cwd=tmp_path).returncode == 0
    again = hs("start", cwd=tmp_path)
    assert again.returncode == 0 and "already running" in again.stdout
    assert (tmp_path / "srv").stat().st_mode & 0o077 == 0
    st = hs("status", cwd=tmp_path)
    assert st.returncode == 0 and "running: pid" in st.stdout
    stop = hs("stop", cwd=tmp_path)
    assert stop.stdout.strip() == "stopped"
    assert hs("status", cwd=tmp_path).returncode == 1
    assert hs("start", "--idle", "1", cwd=tmp_path).returncode == 0
    deadline = time.monotonic() + 15
    while status(tmp_path) is not None and time.monotonic() < deadline:
        time.sleep(0.2)
    assert status(tmp_path) is None


def test_server_folder_open_to_others_is_refused(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    d = tmp_path / "srv"
    d.mkdir(mode=0o777)
    os.chmod(d, 0o777)
    monkeypatch.setenv("HIMALAYA_SHADERC_SERVER_DIR", str(d))
    p = hs("start", cwd=tmp_path)
    assert p.returncode == 2 and "chmod 700" in p.stderr


def test_a_caller_loading_other_libraries_builds_in_process(server: Path, project: Path) -> None:
    """HIMALAYA_SHADERC_GLSLANG_PREFIX picks the glslang the process loads;
    the server loaded its own at start, so a caller that names another one
    is not served there."""
    from himalaya_shaderc.compile.native_libs import cmeel_prefix

    before = status(project)["builds"]
    p = hs("build", "shaders", "-q", cwd=project, env={"HIMALAYA_SHADERC_GLSLANG_PREFIX": str(cmeel_prefix())})
    assert p.returncode == 0, p.stderr
    assert status(project)["builds"] == before


def test_start_on_a_running_server_says_that_idle_is_not_changed(server: Path, tmp_path: Path) -> None:
    p = hs("start", "--idle", "3", cwd=tmp_path)
    assert p.returncode == 0
    assert "already running" in p.stdout
    assert "--idle 3 not applied: it keeps the idle time it was started with" in p.stdout
