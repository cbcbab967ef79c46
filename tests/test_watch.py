"""watch: scripted batches through the library, and the real CLI on the
real filesystem."""
from __future__ import annotations

import json
import os
import shutil
import sys
import threading
import time
from pathlib import Path

import pytest

from support import SHADERS, WatchEvents, write
from himalaya_shaderc.watch import Event, Watcher, batches, ignored

SHADER = "#version 450\n#include \"lib.glsl\"\nlayout(location = 0) out vec4 o;\nvoid main() {{ o = vec4(f() + {i}.0); }}\n"


def settings_for(root: Path, **kw):  # type: ignore[no-untyped-def]
    from himalaya_shaderc.builder.runner import BuildSettings
    from himalaya_shaderc.compile.types import CompileOptions

    src = (root / "src").resolve()
    return BuildSettings(sources=[src], out_dir=root / "out", cache_dir=root / "cache",
                         options=CompileOptions(include_roots=(src,), project_dir=root.resolve()), jobs=2, **kw)


def kinds(events: list[Event]) -> list[str]:
    """Event kinds of a batch, without its closing "batch" summary."""
    assert events[-1].event == "batch" if events else True
    return [e.event for e in events if e.event != "batch"]


def by(events: list[Event], kind: str) -> dict[str, Event]:
    return {(e.source or e.output or ""): e for e in events if e.event == kind}


@pytest.fixture
def tree(tmp_path: Path) -> Path:
    write(tmp_path, {"src/lib.glsl": "float f() { return 1.0; }\n",
                     **{f"src/s{i}.frag": SHADER.format(i=i) for i in range(20)},
                     "src/leaf.vert": "#version 450\nvoid main() { gl_Position = vec4(0.0); }\n"})
    return tmp_path


def outputs(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root / "out").as_posix(): p.read_bytes() for p in (root / "out").rglob("*.spv")}


def manifest(root: Path) -> set[str]:
    return set(json.loads((root / "out" / "manifest.json").read_text())["outputs"])


def test_header_edit_rebuilds_exactly_its_dependents(tree: Path) -> None:
    w = Watcher(settings_for(tree))
    start = w.start()
    assert len(by(start, "built")) == 21
    (tree / "src/lib.glsl").write_text("float f() { return 2.0; }\n")
    ev = w.apply({tree / "src/lib.glsl"})
    assert sorted(Path(e.source).resolve() for e in ev if e.event == "built") == \
        sorted((tree / f"src/s{i}.frag").resolve() for i in range(20))
    assert all(e.changed for e in ev if e.event == "built")
    assert not [e for e in ev if e.event == "built" and "leaf" in (e.source or "")]


def test_broken_header_keeps_all_20_last_good_outputs_then_the_fix_rebuilds(tree: Path) -> None:
    w = Watcher(settings_for(tree))
    w.start()
    good = outputs(tree)
    (tree / "src/lib.glsl").write_text("float f() { return 2.0 }\n")
    ev = w.apply({tree / "src/lib.glsl"})
    failed = [e for e in ev if e.event == "failed"]
    assert len(failed) == 20 and all(e.extra["kept_last_good"] for e in failed)
    assert all(e.diagnostics and e.diagnostics[0]["file"].endswith("lib.glsl") for e in failed)
    assert outputs(tree) == good and len(manifest(tree)) == 21
    (tree / "src/lib.glsl").write_text("float f() { return 3.0; }\n")
    ev = w.apply({tree / "src/lib.glsl"})
    assert len([e for e in ev if e.event == "built" and e.changed]) == 20
    assert outputs(tree) != good


def test_a_broken_header_is_printed_once_with_the_shaders_it_fails(tree: Path,
                                                                   capsys: pytest.CaptureFixture[str]) -> None:
    """As build does: one report of a diagnostic that 20 shaders share,
    then which shaders it failed; the start-up summary counts failures."""
    from himalaya_shaderc.cli.watch import _print

    (tree / "src/bad.frag").write_text("#version 450\nvoid main() { nope; }\n")
    w = Watcher(settings_for(tree))
    _print(w.start(), False, False, False)
    assert capsys.readouterr().err.splitlines()[-1] == "21 built (21 changed), 1 failed"
    (tree / "src/lib.glsl").write_text("float f() { return 2.0 }\n")
    _print(w.apply({tree / "src/lib.glsl"}), False, False, False)
    err = capsys.readouterr().err.splitlines()
    errors = [line for line in err if ": error: " in line]
    assert len(errors) == len(set(errors)) >= 1, err
    shared = [line for line in err if "the error above is in 20 shaders: " in line]
    assert len(shared) == len(errors) and shared[0].split(":")[0].endswith("lib.glsl"), err
    assert sum(line.startswith("failed    ") for line in err) == 20


def test_failing_leaf_edit_keeps_its_output(tree: Path) -> None:
    w = Watcher(settings_for(tree))
    w.start()
    before = (tree / "out/leaf.vert.spv").read_bytes()
    (tree / "src/leaf.vert").write_text("#version 450\nvoid main() { gl_Position = vec4(0.0) }\n")
    ev = w.apply({tree / "src/leaf.vert"})
    assert kinds(ev) == ["failed"]
    assert (tree / "out/leaf.vert.spv").read_bytes() == before


def test_a_failed_edits_text_shows_the_source_line_as_build_does(tree: Path,
                                                                 capsys: pytest.CaptureFixture[str]) -> None:
    from himalaya_shaderc.cli.watch import _print

    w = Watcher(settings_for(tree))
    w.start()
    (tree / "src/leaf.vert").write_text("#version 450\nvoid main() { gl_Position = nope; }\n")
    _print(w.apply({tree / "src/leaf.vert"}), False, False, False)
    err = capsys.readouterr().err.splitlines()
    at = next(i for i, line in enumerate(err) if "leaf.vert:2: error: 'nope' : undeclared identifier" in line)
    assert err[at + 1] == "    void main() { gl_Position = nope; }", err
    failed = next(e for e in w.apply({tree / "src/leaf.vert"}) if e.event == "failed")
    assert set(failed.to_json()["diagnostics"][0]) == {"file", "line", "severity", "message", "included_from"}


def test_new_header_shadowing_the_old_one_rebuilds(tree: Path) -> None:
    """sub/a.frag includes "lib.glsl": found in the include root first; a
    lib.glsl created in sub/ (the requesting file's folder, searched first)
    now shadows it."""
    write(tree, {"src/sub/a.frag": SHADER.format(i=7)})
    w = Watcher(settings_for(tree))
    w.start()
    before = (tree / "out/sub/a.frag.spv").read_bytes()
    write(tree, {"src/sub/lib.glsl": "float f() { return 42.0; }\n"})
    ev = w.apply({tree / "src/sub/lib.glsl"})
    built = [e for e in ev if e.event == "built"]
    assert len(built) == 1 and built[0].source.endswith("sub/a.frag") and built[0].changed
    assert (tree / "out/sub/a.frag.spv").read_bytes() != before


def test_deleted_and_renamed_shaders(tree: Path) -> None:
    w = Watcher(settings_for(tree))
    w.start()
    (tree / "src/s3.frag").unlink()
    ev = w.apply({tree / "src/s3.frag"})
    assert kinds(ev) == ["removed"]
    assert not (tree / "out/s3.frag.spv").exists() and "s3.frag.spv" not in manifest(tree)
    os.rename(tree / "src/s4.frag", tree / "src/renamed.frag")
    ev = w.apply({tree / "src/s4.frag", tree / "src/renamed.frag"})
    assert sorted(kinds(ev)) == ["built", "removed"]
    assert (tree / "out/renamed.frag.spv").exists() and not (tree / "out/s4.frag.spv").exists()
    write(tree, {"src/brand_new.comp": "#version 450\nlayout(local_size_x = 1) in;\nvoid main() {}\n"})
    ev = w.apply({tree / "src/brand_new.comp"})
    assert kinds(ev) == ["built"] and (tree / "out/brand_new.comp.spv").exists()


def test_unreadable_file_is_reported_and_watching_goes_on(tree: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # As root a chmod 000 file stays readable, so the EACCES is simulated at the read.
    from himalaya_shaderc.compile import includer

    w = Watcher(settings_for(tree))
    w.start()
    real = includer.read_source
    target = (tree / "src/s1.frag").resolve()

    def deny(path: Path, *a, **k):  # type: ignore[no-untyped-def]
        if Path(path).resolve() == target:
            raise includer.SourceError("cannot read: Permission denied")
        return real(path, *a, **k)

    monkeypatch.setattr(includer, "read_source", deny)
    monkeypatch.setattr("himalaya_shaderc.compile.read_source", deny)
    target.write_text(SHADER.format(i=100))
    ev = w.apply({target})
    assert kinds(ev) == ["failed"] and "Permission denied" in ev[0].diagnostics[0]["message"]
    monkeypatch.undo()
    ev = w.apply({target})
    assert kinds(ev) == ["built"]


def test_vanished_file_between_event_and_read(tree: Path) -> None:
    w = Watcher(settings_for(tree))
    w.start()
    ev = w.apply({tree / "src/ghost.frag"})         # reported, but already gone
    assert ev == []


def test_editor_debris_is_ignored() -> None:
    for name in ("a.frag.swp", ".a.frag.swx", "a.frag~", "#a.frag#", ".#a.frag", "4913", "x.tmp",
                 ".shaders/x.frag.crswap"):
        assert ignored(f"/p/src/{name}"), name
    assert not ignored("/p/src/a.frag") and not ignored("/p/src/common/x.glsl")


def test_a_burst_of_a_thousand_changes_is_one_batch(tmp_path: Path) -> None:
    (tmp_path / "src").mkdir()
    stop = threading.Event()
    got: list[set[Path]] = []

    def collect() -> None:
        for b in batches([tmp_path / "src"], stop):
            got.append(b)

    t = threading.Thread(target=collect)
    t.start()
    time.sleep(0.5)
    for i in range(1000):
        (tmp_path / "src" / f"f{i}.frag").write_text("x")
    deadline = time.time() + 10
    while not got and time.time() < deadline:
        time.sleep(0.05)
    time.sleep(1.0)
    stop.set()
    t.join(10)
    assert len(got) == 1, [len(b) for b in got]
    assert len(got[0]) == 1000


def _collect(root: Path, stop: threading.Event, got: list[tuple[float, set[Path]]],
             busy: threading.Event | None = None) -> threading.Thread:
    def run() -> None:
        for b in batches([root], stop):
            got.append((time.perf_counter(), b))
            while busy is not None and busy.is_set():     # a build in progress
                time.sleep(0.01)

    t = threading.Thread(target=run, daemon=True)
    t.start()
    time.sleep(0.5)
    return t


def _wait(got: list, n: int, timeout: float = 5.0) -> None:
    deadline = time.time() + timeout
    while len(got) < n and time.time() < deadline:
        time.sleep(0.001)


def test_a_save_starts_its_batch_after_a_short_quiet_gap(tmp_path: Path) -> None:
    """The batch comes a few ms after the write (a quiet gap of about 8 ms),
    not after a fixed 50 ms step."""
    (tmp_path / "src").mkdir()
    stop = threading.Event()
    got: list[tuple[float, set[Path]]] = []
    t = _collect(tmp_path / "src", stop, got)
    delays = []
    try:
        for i in range(9):
            n = len(got)
            t0 = time.perf_counter()
            (tmp_path / "src" / f"a{i}.frag").write_text("x")
            _wait(got, n + 1)
            assert len(got) == n + 1
            delays.append(got[n][0] - t0)
            time.sleep(0.1)
    finally:
        stop.set()
        t.join(10)
    delays.sort()
    assert delays[len(delays) // 2] < 0.035, delays


def test_what_changes_during_a_build_is_the_next_batch(tmp_path: Path) -> None:
    """Three saves 60 ms apart while the consumer builds come as one batch
    when it asks for the next one."""
    (tmp_path / "src").mkdir()
    stop = threading.Event()
    busy = threading.Event()
    got: list[tuple[float, set[Path]]] = []
    t = _collect(tmp_path / "src", stop, got, busy)
    try:
        busy.set()
        (tmp_path / "src" / "first.frag").write_text("x")
        _wait(got, 1)
        for i in range(3):
            time.sleep(0.06)
            (tmp_path / "src" / f"during{i}.frag").write_text("x")
        time.sleep(0.1)
        busy.clear()
        _wait(got, 2)
        time.sleep(0.3)
    finally:
        stop.set()
        t.join(10)
    assert [sorted(p.name for p in b) for _, b in got] == [["first.frag"],
                                                           ["during0.frag", "during1.frag", "during2.frag"]]


# ---------------------------------------------------------------- the real CLI

class Live(WatchEvents):
    """`himalaya-shaderc watch --json` in the background, reading its events."""

    def __init__(self, cwd: Path, *args: str) -> None:
        super().__init__([sys.executable, "-m", "himalaya_shaderc", "watch", "--json", *args], cwd,
                         dict(os.environ, NO_COLOR="1"))

    def wait_for(self, pred, timeout: float = 20.0) -> list[dict]:  # type: ignore[no-untyped-def]
        deadline = time.time() + timeout
        while time.time() < deadline:
            hits = [e for e in list(self.events) if pred(e)]
            if hits:
                return hits
            time.sleep(0.02)
        raise AssertionError(f"no such event; got {self.events}\nstderr: {self.p.stderr.read() if self.p.poll() is not None else ''}")


def test_cli_editor_save_patterns_and_ctrl_c(project: Path) -> None:
    live = Live(project, "shaders")
    try:
        live.wait_for(lambda e: e["event"] == "built" and e["source"] == "shaders/skybox.frag")
        time.sleep(0.3)
        frag = project / "shaders/skybox.frag"
        n = len(live.events)
        # 1. atomic rename (vim's backupcopy=no, most IDEs)
        tmp = project / "shaders/.skybox.frag.tmp"
        tmp.write_text(frag.read_text().replace("void main()", "// a\nvoid main()"))
        os.replace(tmp, frag)
        live.wait_for(lambda e: e["event"] == "built" and e["source"] == "shaders/skybox.frag" and live.events.index(e) >= n)
        # 2. truncate, then write
        n = len(live.events)
        with frag.open("r+") as f:
            text = f.read()
            f.seek(0)
            f.truncate()
            f.flush()
            f.write(text.replace("out_color = ", "out_color = vec4(0.25) + "))
        ev = live.wait_for(lambda e: e["source"] == "shaders/skybox.frag" and e["event"] == "built"
                           and e["changed"] and live.events.index(e) >= n)
        assert ev
        # the batch of that build closes with its "batch" event (with an 8 ms quiet gap the
        # truncate and the write may also be two batches, the first failing on an empty file)
        live.wait_for(lambda e: e["event"] == "batch" and live.events.index(e) > live.events.index(ev[-1]))
        # 3. swap and backup files alone: no build
        n = len(live.events)
        (project / "shaders/.skybox.frag.swp").write_text("swap")
        (project / "shaders/skybox.frag~").write_text("backup")
        (project / "shaders/4913").write_text("")
        time.sleep(0.6)
        assert len(live.events) == n
        # 4. a broken edit keeps the output; the fix rebuilds it
        good = (project / "build/shaders/skybox.frag.spv").read_bytes()
        frag.write_text(frag.read_text().replace("void main()", "void main() oops"))
        f = live.wait_for(lambda e: e["event"] == "failed" and e["source"] == "shaders/skybox.frag")
        assert f[-1]["diagnostics"][0]["file"] == "shaders/skybox.frag" and f[-1]["diagnostics"][0]["line"]
        assert (project / "build/shaders/skybox.frag.spv").read_bytes() == good
        n = len(live.events)
        frag.write_text(frag.read_text().replace("void main() oops", "void main()"))
        live.wait_for(lambda e: e["event"] == "built" and e["source"] == "shaders/skybox.frag" and live.events.index(e) >= n)
        # 5. delete
        (project / "shaders/tonemapping.frag").unlink()
        live.wait_for(lambda e: e["event"] == "removed" and e["output"] == "build/shaders/tonemapping.frag.spv")
    finally:
        rc, err = live.stop()
    assert rc == 0, err
    assert "Traceback" not in err
    assert not list((project / "build").rglob("*.tmp"))


def test_cli_exec_hook_gets_the_changed_outputs(project: Path) -> None:
    log = project / "hook.log"
    live = Live(project, "shaders", "--exec", f"printf '%s\\n---\\n' \"$HIMALAYA_SHADERC_CHANGED\" >> {log}")
    try:
        live.wait_for(lambda e: e["event"] == "built" and e["source"] == "shaders/forward.vert")
        deadline = time.time() + 10
        while not log.exists() and time.time() < deadline:
            time.sleep(0.05)
        time.sleep(0.3)
        first = log.read_text()
        (project / "shaders/fullscreen.vert").write_text(
            (project / "shaders/fullscreen.vert").read_text().replace("void main()", "void main() //x\n"))
        time.sleep(0.1)
        s = project / "shaders/fullscreen.vert"
        s.write_text(s.read_text().replace("vec4(", "vec4(0.0 + ", 1))
        deadline = time.time() + 10
        while log.read_text() == first and time.time() < deadline:
            time.sleep(0.05)
    finally:
        live.stop()
    last = log.read_text()[len(first):]
    assert "build/shaders/fullscreen.vert.spv" in last


def test_cli_pipelines_revalidates_only_what_changed(project: Path) -> None:
    live = Live(project, "shaders", "--pipelines", "shaders/pipelines.toml")
    try:
        start = live.wait_for(lambda e: e["event"] == "pipeline" and e["source"] == "path_tracing", timeout=60)
        assert start[0]["status"] in ("ok", "cached")
        time.sleep(0.3)
        n = len(live.events)
        sky = project / "shaders/skybox.frag"
        sky.write_text(sky.read_text().replace("out_color = ", "out_color = vec4(0.5) + "))
        live.wait_for(lambda e: e["event"] == "pipeline" and live.events.index(e) >= n, timeout=30)
        time.sleep(0.5)
        later = [e for e in live.events[n:] if e["event"] == "pipeline"]
        assert [e["source"] for e in later] == ["skybox"] and later[0]["status"] == "ok"
        # the TOML part of one pipeline
        n = len(live.events)
        toml = project / "shaders/pipelines.toml"
        toml.write_text(toml.read_text().replace('name = "gtao"\nshader = "gtao.comp"\n',
                                                 'name = "gtao"\nshader = "gtao.comp"\n# tuned\n')
                        .replace("specialization = { 0 = 3, 1 = 6 }", "specialization = { 0 = 2, 1 = 4 }"))
        live.wait_for(lambda e: e["event"] == "pipeline" and live.events.index(e) >= n, timeout=30)
        time.sleep(0.5)
        assert [e["source"] for e in live.events[n:] if e["event"] == "pipeline"] == ["gtao"]
    finally:
        rc, err = live.stop()
    assert rc == 0, err


def test_cli_exec_hook_removed_outputs_on_start_and_debounce(project: Path) -> None:
    """HIMALAYA_SHADERC_REMOVED holds removed outputs apart from the changed
    ones; --no-exec-on-start keeps the start-up build from running the hook;
    --debounce joins a save-all whose saves are 300 ms apart into one batch."""
    log = project / "hook.log"
    hook = (f"printf 'C=%s\\nR=%s\\n---\\n' \"$HIMALAYA_SHADERC_CHANGED\" \"$HIMALAYA_SHADERC_REMOVED\" >> {log}")
    live = Live(project, "shaders", "--no-exec-on-start", "--debounce", "900", "--exec", hook)
    try:
        live.wait_for(lambda e: e["event"] == "batch")
        time.sleep(1.0)
        assert not log.exists()                          # the start-up build ran no hook
        for name in ("fullscreen.vert", "skybox.frag"):  # a save-all, 300 ms between the saves
            f = project / "shaders" / name
            f.write_text(f.read_text().replace("void main()", "void main() //x\n", 1).replace("vec4(", "vec4(0.0 + ", 1))
            time.sleep(0.3)
        (project / "shaders/tonemapping.frag").unlink()
        deadline = time.time() + 15
        while not (log.exists() and "---" in log.read_text()) and time.time() < deadline:
            time.sleep(0.05)
        time.sleep(1.5)
    finally:
        live.stop()
    calls = log.read_text().split("---\n")[:-1]
    assert len(calls) == 1, calls
    assert calls[0] == ("C=build/shaders/fullscreen.vert.spv\nbuild/shaders/skybox.frag.spv\n"
                        "R=build/shaders/tonemapping.frag.spv\n"), calls


def test_each_batch_logs_its_own_cache_counts(tree: Path) -> None:
    """stats.log gets one line per build and batch, each counting only what
    it looked up: not the totals of the watch so far."""
    w = Watcher(settings_for(tree))
    w.start()
    (tree / "src/leaf.vert").write_text("#version 450\nvoid main() { gl_Position = vec4(1.0); }\n")
    w.apply({tree / "src/leaf.vert"})
    (tree / "src/s3.frag").write_text(SHADER.format(i=33))
    w.apply({tree / "src/s3.frag"})
    lines = [json.loads(x) for x in (tree / "cache/stats.log").read_text().splitlines()]
    assert [(r["misses"], r["stored"]) for r in lines] == [(21, 21), (1, 1), (1, 1)], lines
