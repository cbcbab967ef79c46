"""The record a build leaves of the no-op that follows it (cli/noop.py,
builder/forecast.py): the first no-op after a build, successful or
failed, replays exactly what the normal path prints, and no change made a
moment before, during or right after the build is replayed over.

The changes "while recording" run inside the build's own process, between
the end of the build and the moment the record stats what it depended on
(test_noop_fastpath's ``<project>.tamper`` hook): a record that trusted
what it stats then would replay over them.

The builds before a replay, and the normal path's output a replay is
compared with, run in this process (test_noop_fastpath.build_here, which
leaves the record the real CLI leaves); every replay is the real CLI
(``run``), and every run that must not replay is the real CLI's decision
(``changed``)."""
from __future__ import annotations

import json
import os
import re
import subprocess
import time
from pathlib import Path

import pytest
from test_noop_fastpath import A_FRAG, B_VERT, COMMON, FINE_WAIT_S, _project, build_here, changed, run, seconds_out

BAD_COMMON = "vec4 tint() { return vec4(1.0) }\n"      # a syntax error in the header a.frag includes


@pytest.fixture
def env(tmp_path: Path) -> dict[str, str]:
    env = dict(os.environ, NO_COLOR="1", TMPDIR=str(tmp_path))
    env.pop("FORCE_COLOR", None)
    env.pop("HIMALAYA_SHADERC_REMOTE", None)
    return env


def built(tmp_path: Path, env: dict[str, str], args: list[str] | None = None,
          common: str = COMMON) -> tuple[Path, subprocess.CompletedProcess[str]]:
    """A project built once by the normal path, its files older than the
    fine racy window when the build began."""
    project = _project(tmp_path, "p")
    (project / "inc" / "common.glsl").write_text(common)
    time.sleep(FINE_WAIT_S)
    p, normal = build_here(project, args or ["build"], env)
    assert normal, p.stderr
    return project, p


def tamper(project: Path, code: str) -> None:
    """Run ``code`` (with ``P``, the project) inside the next build, just before its record stats."""
    (project.parent / (project.name + ".tamper")).write_text(f"P = Path({str(project)!r})\n{code}")


def spv(project: Path, name: str) -> bytes:
    return (project / "build" / "shaders" / (name + ".spv")).read_bytes()


def reference(project: Path, args: list[str], env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    """What the normal path prints for ``args`` now (a folder's stat changed, so no record applies)."""
    os.utime(project / "src")
    p, normal = build_here(project, args, env)
    assert normal
    return p


def test_the_first_noop_after_a_build_replays(tmp_path: Path, env: dict[str, str]) -> None:
    project, cold = built(tmp_path, env)
    assert "2 compiled" in cold.stderr
    p, normal = run(project, ["build"], env)
    assert not normal and p.returncode == 0
    q = reference(project, ["build"], env)
    assert (p.stdout, seconds_out(p.stderr), p.returncode) == (q.stdout, seconds_out(q.stderr), q.returncode)
    log = [json.loads(line) for line in (project.parent / "cache" / "stats.log").read_text().splitlines()]
    assert {k: v for k, v in log[1].items() if k not in ("time", "seconds")} == \
        {k: v for k, v in log[2].items() if k not in ("time", "seconds")}


@pytest.mark.parametrize("args", [["build"], ["build", "--json"], ["build", "-v"], ["build", "-q"]])
def test_a_failed_build_replays_its_failure(tmp_path: Path, env: dict[str, str], args: list[str]) -> None:
    """A no-op after a failed build prints the same diagnostics and exits
    the same way as the normal path, which finds the failure in the cache."""
    project, first = built(tmp_path, env, args, common=BAD_COMMON)
    assert first.returncode == 1
    p, normal = run(project, args, env)
    assert not normal, p.stderr
    q = reference(project, args, env)
    assert p.returncode == q.returncode == 1
    if "--json" in args:
        strip = re.compile(r'"seconds": [0-9.e-]+')
        assert strip.sub("", p.stdout) == strip.sub("", q.stdout)
        assert json.loads(p.stdout)["summary"]["failed"] == 1
    else:
        assert "syntax error" in p.stderr or "-q" in args and "error" in p.stderr
    assert seconds_out(p.stderr) == seconds_out(q.stderr)


def test_a_failing_header_fixed(tmp_path: Path, env: dict[str, str]) -> None:
    """The failure's header is one of the paths the record depends on."""
    project, _ = built(tmp_path, env, common=BAD_COMMON)
    (project / "inc" / "common.glsl").write_text(COMMON)
    p = changed(project, env)
    assert p.returncode == 0 and "1 compiled, 1 cached, 0 failed" in p.stderr


def test_output_tampered_while_recording(tmp_path: Path, env: dict[str, str]) -> None:
    """An output rewritten (same size) after the build wrote it and before
    the record stats it: the replay checks a young output by content."""
    project, _ = built(tmp_path, env)
    good = spv(project, "b.vert")
    tamper(project, f"(P / 'build/shaders/b.vert.spv').write_bytes(bytes({len(good)}))")
    (project / "src" / "b.vert").write_text(B_VERT.replace("0.0", "2.0"))
    time.sleep(FINE_WAIT_S)
    p, normal = build_here(project, ["build"], env)
    assert normal and "1 compiled" in p.stderr
    assert spv(project, "b.vert") == bytes(len(good))
    changed(project, env)
    assert spv(project, "b.vert") != bytes(len(good))


def test_output_tampered_right_after_the_build(tmp_path: Path, env: dict[str, str]) -> None:
    """Same size, mtime put back: the output is checked by content."""
    project, _ = built(tmp_path, env)
    out = project / "build" / "shaders" / "b.vert.spv"
    good, st = out.read_bytes(), out.stat()
    out.write_bytes(bytes(len(good)))
    os.utime(out, ns=(st.st_atime_ns, st.st_mtime_ns))
    changed(project, env)
    assert out.read_bytes() == good


def edited_while_recording(tmp_path: Path, env: dict[str, str], code: str, edit: tuple[str, str],
                           watched: str) -> None:
    """A built project whose next build runs ``code`` (``tamper``) just
    before its record stats, with ``edit`` (a source under src/ and
    its new text) making that build a real one: the no-op after it must
    not replay, and compiles ``watched`` anew."""
    project, _ = built(tmp_path, env)
    tamper(project, code)
    (project / "src" / edit[0]).write_text(edit[1])
    time.sleep(FINE_WAIT_S)
    old = spv(project, watched)
    assert build_here(project, ["build"], env)[1]
    p = changed(project, env)
    assert "1 compiled" in p.stderr and spv(project, watched) != old


def test_header_edited_while_recording(tmp_path: Path, env: dict[str, str]) -> None:
    """A header edited (same size) after the build read it and the index
    stat'ed it, in the clock tick of the record's stat: that stat is too
    young to stand for the content the build used."""
    edited_while_recording(tmp_path, env, "(P / 'inc/common.glsl').write_text(" + repr(COMMON.replace("1.0", "0.5")) + ")",
                           ("b.vert", B_VERT.replace("0.0", "2.0")), "a.frag")


def test_source_edited_in_the_tick_of_the_record(tmp_path: Path, env: dict[str, str]) -> None:
    """The same size and mtime, written just before the record's stat."""
    edited_while_recording(tmp_path, env, "import os\nf = P / 'src/b.vert'\nst = f.stat()\n"
                           f"f.write_text({B_VERT.replace('0.0', '7.0')!r})\n"
                           "os.utime(f, ns=(st.st_atime_ns, st.st_mtime_ns))",
                           ("a.frag", A_FRAG.replace("c = tint()", "c = tint() * 0.5")), "b.vert")


def test_shader_added_while_recording(tmp_path: Path, env: dict[str, str]) -> None:
    """A file added to a source folder after discovery listed it."""
    project, _ = built(tmp_path, env)
    tamper(project, "(P / 'src/c.comp').write_text('#version 450\\nlayout(local_size_x = 1) in;\\nvoid main() {}\\n')")
    (project / "src" / "b.vert").write_text(B_VERT.replace("0.0", "2.0"))
    time.sleep(FINE_WAIT_S)
    assert build_here(project, ["build"], env)[1]
    p = changed(project, env)
    assert "1 compiled, 2 cached" in p.stderr and spv(project, "c.comp")


def test_header_restored_by_cp_p(tmp_path: Path, env: dict[str, str]) -> None:
    """The record of ``build`` holds the header as it was; another command
    line builds an edit of it, then cp -p puts back the old size and mtime:
    the outputs are of the edit, so ``build`` must not replay."""
    project, _ = built(tmp_path, env)
    header = project / "inc" / "common.glsl"
    saved = tmp_path / "common.saved"
    subprocess.run(["cp", "-p", str(header), str(saved)], check=True)
    old = spv(project, "a.frag")
    header.write_text(COMMON.replace("1.0", "0.7"))
    assert "1 compiled" in build_here(project, ["build", "-v"], env)[0].stderr
    subprocess.run(["cp", "-p", str(saved), str(header)], check=True)
    changed(project, env)
    assert spv(project, "a.frag") == old


def test_a_source_stamped_after_the_build_began_leaves_no_record(tmp_path: Path, env: dict[str, str]) -> None:
    """An mtime later than the build's start (a clock ahead, a file server's
    clock): that stat cannot stand for what the build read, so no build
    leaves a record while it is that young."""
    project, _ = built(tmp_path, env)
    src = project / "src" / "b.vert"
    src.write_text(B_VERT.replace("0.0", "2.0"))
    ahead = time.time_ns() + 60 * 10**9
    os.utime(src, ns=(ahead, ahead + 123_457))
    assert "1 compiled" in build_here(project, ["build"], env)[0].stderr
    changed(project, env)


def test_check_replays_what_it_would_change(tmp_path: Path, env: dict[str, str]) -> None:
    """--check writes nothing: the no-op after it reports the same change again."""
    project, _ = built(tmp_path, env)
    (project / "build" / "shaders" / "stale.spv").write_bytes(b"x")
    manifest = project / "build" / "shaders" / "manifest.json"
    doc = json.loads(manifest.read_text())
    doc["outputs"]["stale.spv"] = dict(doc["outputs"]["b.vert.spv"], source="src/gone.vert")
    manifest.write_text(json.dumps(doc))
    time.sleep(FINE_WAIT_S)
    first, normal = build_here(project, ["build", "--check"], env)
    assert normal and first.returncode == 1 and "would remove" in first.stderr
    p, normal = run(project, ["build", "--check"], env)
    q = reference(project, ["build", "--check"], env)
    assert (seconds_out(p.stderr), p.returncode) == (seconds_out(q.stderr), q.returncode)


def test_a_replay_settles_its_record(tmp_path: Path, env: dict[str, str]) -> None:
    """The record of a build checks its young outputs by content; a replay
    once they are old checks them by stat from then on, and a later
    change of one (same size, mtime put back) is still seen."""
    import marshal

    project, _ = built(tmp_path, env)
    records = list((tmp_path / f"himalaya-shaderc-{os.getuid()}" / "noop").glob("*.noop"))
    assert len(records) == 1
    out = str(project / "build" / "shaders" / "b.vert.spv")
    assert out in dict(marshal.loads(records[0].read_bytes())["hash"])
    time.sleep(FINE_WAIT_S)
    assert not run(project, ["build"], env)[1]
    rec = marshal.loads(records[0].read_bytes())
    assert out not in dict(rec["hash"]) and out in dict(rec["stat"])
    assert not run(project, ["build"], env)[1]
    good, st = Path(out).read_bytes(), os.stat(out)
    Path(out).write_bytes(bytes(len(good)))
    os.utime(out, ns=(st.st_atime_ns, st.st_mtime_ns))
    changed(project, env)
    assert Path(out).read_bytes() == good


def test_depfile_build_replays_right_after(tmp_path: Path, env: dict[str, str]) -> None:
    """With --depfile the manifest's depfile is checked by content too; the
    normal no-op would leave it as the build did."""
    args = ["build", "--depfile"]
    project, _ = built(tmp_path, env, args)
    tree_dep = project / "build" / "shaders" / "manifest.json.d"
    written = tree_dep.read_bytes()
    p, normal = run(project, args, env)
    assert not normal, p.stderr
    q = reference(project, args, env)
    assert seconds_out(p.stderr) == seconds_out(q.stderr) and tree_dep.read_bytes() == written
    tree_dep.write_bytes(written.replace(b"a.frag", b"x.frag"))
    changed(project, env, args)
    assert tree_dep.read_bytes() == written


def test_a_settings_note_does_not_keep_the_first_noop_from_replaying(tmp_path: Path, env: dict[str, str]) -> None:
    """A SRC outside the project is a warning from the settings, printed by
    every run: the no-op right after the build replays it."""
    project, _ = built(tmp_path, env)
    other = tmp_path / "elsewhere"
    other.mkdir()
    (other / "x.frag").write_text("#version 460\nlayout(location = 0) out vec4 c;\nvoid main() { c = vec4(1.0); }\n")
    time.sleep(FINE_WAIT_S)
    first, normal = build_here(project, ["build", str(other)], env)
    assert normal and "lies outside the project" in first.stderr and "1 compiled" in first.stderr, first.stderr
    p, normal = run(project, ["build", str(other)], env)
    assert not normal and p.returncode == 0, p.stderr
    assert "lies outside the project" in p.stderr and "0 compiled, 1 cached" in p.stderr, p.stderr
