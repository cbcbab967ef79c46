"""Files the tool must never touch: a user's files in OUT and in a folder
given as the cache by mistake, files outside the tree reached through a
link, and a state folder someone else prepared (issue 26, section 4)."""
from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

from support import cli, cli_json, write

FRAG = "#version 450\nlayout(location = 0) out vec4 o;\nvoid main() {{ o = vec4({}, 0.0, 0.0, 1.0); }}\n"
OLD = 10 ** 9     # an mtime long past any debris age


def test_debris_sweep_removes_only_our_temp_names(tmp_path: Path) -> None:
    from himalaya_shaderc.cache.files import temp_path

    write(tmp_path, {"src/a.frag": FRAG.format("0.0")})
    cli_json("src", cwd=tmp_path, check_rc=0)
    out = tmp_path / "build/shaders"
    users = [out / ".notes.tmp", out / ".vimrc.tmp", out / ".a.frag.spv.123.tmp"]
    ours = temp_path(out / "a.frag.spv", "a1b2c3d4e5f6")
    for p in users + [ours]:
        p.write_text("keep me")
        os.utime(p, (OLD, OLD))
    write(tmp_path, {"src/a.frag": FRAG.format("0.5")})
    cli_json("src", cwd=tmp_path, check_rc=0)
    assert [p.name for p in users if not p.exists()] == []
    assert not ours.exists()


def test_source_linked_outside_the_tree_is_refused(tmp_path: Path) -> None:
    home = write(tmp_path / "home", {"secret.env": "API_KEY=hunter2\n", "shared/c.frag": FRAG.format("0.25")})
    project = write(tmp_path / "p", {"src/a.frag": FRAG.format("0.0")})
    (project / "src/b.frag").symlink_to(home / "secret.env")
    for args in (["src"], ["src/b.frag"]):
        p = cli("build", *args, cwd=project)
        assert p.returncode == 2, p.stdout + p.stderr
        assert "hunter2" not in p.stdout + p.stderr
        assert "src/b.frag" in p.stderr and "outside" in p.stderr and "--allow-outside-sources" in p.stderr
        assert not (project / "build").exists()
    # a link inside the tree is fine; one outside builds when allowed
    (project / "src/b.frag").unlink()
    (project / "src/b.frag").symlink_to(project / "src/a.frag")
    cli("build", "src", cwd=project, check_rc=0)
    (project / "src/c.frag").symlink_to(home / "shared/c.frag")
    assert cli("build", "src", cwd=project).returncode == 2
    cli("build", "src", "--allow-outside-sources", cwd=project, check_rc=0)
    assert (project / "build/shaders/c.frag.spv").is_file()


def _server_start(tmpdir: Path) -> "subprocess.CompletedProcess[str]":
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "HIMALAYA_SHADERC_SERVER_DIR"}
    return subprocess.run([sys.executable, "-m", "himalaya_shaderc.server", "start", "--idle", "5"], cwd=tmpdir,
                          env={**env, "TMPDIR": str(tmpdir)}, capture_output=True, text=True, timeout=120)


def test_server_refuses_a_state_folder_it_does_not_own_alone(tmp_path: Path, monkeypatch) -> None:
    from himalaya_shaderc.server import protocol

    bashrc = write(tmp_path, {"home/.bashrc": "alias ls='ls -F'\n"}) / "home/.bashrc"
    tmpdir = tmp_path / "tmp"
    monkeypatch.delenv(protocol.DIR_ENV, raising=False)
    monkeypatch.setenv("TMPDIR", str(tmpdir))
    sock = protocol.socket_path()
    # an attacker's world-writable folder, its log a link to the victim's .bashrc
    sock.parent.mkdir(parents=True)
    sock.parent.chmod(0o777)
    sock.with_suffix(".log").symlink_to(bashrc)
    p = _server_start(tmpdir)
    assert p.returncode == 2, p.stdout + p.stderr
    assert str(sock.parent) in p.stderr and "Traceback" not in p.stderr
    assert bashrc.read_text() == "alias ls='ls -F'\n"
    assert not sock.exists()
    # a folder of ours, 0700, with the log linked out: the link is not written through
    sock.parent.chmod(0o700)
    p = _server_start(tmpdir)
    assert p.returncode == 2, p.stdout + p.stderr
    assert str(sock.with_suffix(".log")) in p.stderr and "Traceback" not in p.stderr
    assert bashrc.read_text() == "alias ls='ls -F'\n"
    # a folder that is a link (to a 0700 folder of ours) is not ours either
    sock.with_suffix(".log").unlink()
    real = tmp_path / "elsewhere"
    sock.parent.rename(real)
    sock.parent.symlink_to(real)
    p = _server_start(tmpdir)
    assert p.returncode == 2 and str(sock.parent) in p.stderr, p.stdout + p.stderr
    assert list(real.iterdir()) == []


def _hammer(cache: str, key: str, pair: tuple[bytes, dict], n: int, go: "object") -> None:
    from himalaya_shaderc.cache.disk import DiskCache

    disk = DiskCache(Path(cache))
    go.wait()       # type: ignore[attr-defined]
    for _ in range(n):
        disk.write(key, *pair)


def _entries_of_two_header_states(tmp_path: Path) -> tuple[str, list[tuple[bytes, dict]]]:
    """One key's two results, from two projects whose header differs."""
    import json as _json

    pairs = []
    for i, k in enumerate(("1.0", "2.0")):
        project = write(tmp_path / f"p{i}", {"src/h.glsl": f"float f() {{ return {k}; }}\n",
                                             "src/a.frag": '#version 450\n#include "h.glsl"\n'
                                                           "layout(location = 0) out vec4 o;\n"
                                                           "void main() { o = vec4(f()); }\n"})
        cli("build", "src", "-q", cwd=project, check_rc=0)
        meta = next((project / "cache").rglob("*.meta"))
        pairs.append((meta.with_suffix(".spv").read_bytes(), _json.loads(meta.read_bytes())))
        key = meta.stem
    return key, pairs


def test_two_header_states_writing_one_key_never_tear_a_slot_pair(tmp_path: Path) -> None:
    """The race of two projects at different header states sharing a cache:
    writers of one key at once, each moving the other's result down a slot.
    Every slot pair left must be whole."""
    import multiprocessing

    from himalaya_shaderc.cache import manage

    key, pairs = _entries_of_two_header_states(tmp_path)
    shared = tmp_path / "shared"
    ctx = multiprocessing.get_context("fork")
    bad_rounds = []
    for r in range(6):
        shutil.rmtree(shared, ignore_errors=True)
        go = ctx.Event()
        ps = [ctx.Process(target=_hammer, args=(str(shared), key, pairs[i % 2], 150, go)) for i in range(4)]
        for p in ps:
            p.start()
        go.set()
        for p in ps:
            p.join(60)
        assert [p.exitcode for p in ps] == [0] * 4
        got = manage.verify(shared)
        if got["removed"]:
            bad_rounds.append((r, got["reasons"]))
    assert bad_rounds == []


def _project_given_as_cache(root: Path) -> dict[str, str]:
    """A project folder, given as --cache-dir by mistake after an old build
    already wrote its stats.log there: its JSON files look like records."""
    files = {"README.md": "# mine\n", "builds/release.json": "{}", "pipelines/ci.json": "{}",
             "reflect/a/b.json": "{}", "remote/hosts.json": "{}", "stats.log": '{"command": "build"}\n',
             "ab/notes.txt": "keep\n"}
    write(root, files)
    return files


def test_cache_commands_refuse_a_folder_that_is_not_a_tagged_cache(tmp_path: Path) -> None:
    mine = tmp_path / "mine"
    files = _project_given_as_cache(mine)
    for args in (["clear"], ["trim", "--max-size", "0"], ["verify"]):
        p = cli("cache", *args, "--cache-dir", str(mine), cwd=tmp_path)
        assert p.returncode == 2, (args, p.stdout, p.stderr)
        assert "mine: " in p.stderr and "CACHEDIR.TAG" in p.stderr
    assert {k: (mine / k).read_text() for k in files} == files
    assert not (mine / "CACHEDIR.TAG").exists()


def test_a_build_refuses_a_cache_folder_that_is_not_ours(tmp_path: Path) -> None:
    mine = tmp_path / "mine"
    files = _project_given_as_cache(mine)
    write(tmp_path, {"src/a.frag": FRAG.format("0.0")})
    p = cli("build", "src", "--cache-dir", str(mine), cwd=tmp_path)
    assert p.returncode == 2, p.stdout + p.stderr
    assert "cache folder mine: " in p.stderr and "CACHEDIR.TAG" in p.stderr
    assert sorted(q.relative_to(mine).as_posix() for q in mine.rglob("*") if q.is_file()) == sorted(files)
    assert (mine / "stats.log").read_text() == files["stats.log"]


def test_a_cache_is_tagged_and_an_old_untagged_one_adopted(tmp_path: Path) -> None:
    write(tmp_path, {"src/a.frag": FRAG.format("0.0")})
    cli("build", "src", cwd=tmp_path, check_rc=0)
    tag = tmp_path / "cache/CACHEDIR.TAG"
    assert tag.read_bytes().startswith(b"Signature: 8a477f597d28d172789f06886806bc55")
    # a cache made before the tag: only our files and a stats.log, so it is adopted
    tag.unlink()
    p = cli("cache", "verify", "--json", cwd=tmp_path, check_rc=0)
    assert json.loads(p.stdout)["removed"] == 0
    assert tag.is_file()
    # the repository's own cache/ holds a .gitkeep only: a build adopts it
    (tmp_path / "c2").mkdir()
    (tmp_path / "c2/.gitkeep").write_text("")
    cli("build", "src", "--cache-dir", "c2", cwd=tmp_path, check_rc=0)
    assert (tmp_path / "c2/CACHEDIR.TAG").is_file()


def test_links_inside_a_shared_cache_are_never_written_through(tmp_path: Path) -> None:
    """Someone with write access to a shared cache plants links in it: the
    build and the cache commands write and remove only inside the cache."""
    outside = write(tmp_path / "outside", {"victim.txt": "precious\n", "x/.keep": "", "y/.keep": ""})
    (outside / "x/.keep").unlink()
    (outside / "y/.keep").unlink()
    (outside / "idx").mkdir()
    write(tmp_path, {"src/a.frag": FRAG.format("0.0"), "src/b.frag": FRAG.format("0.5")})
    cli("build", "src", cwd=tmp_path, check_rc=0)
    cache = tmp_path / "cache"
    key_dirs = sorted(d for d in cache.iterdir() if len(d.name) == 2)
    (cache / "stats.log").unlink()
    (cache / "stats.log").symlink_to(outside / "victim.txt")
    shutil.rmtree(cache / "builds")
    (cache / "builds").symlink_to(outside / "idx")
    shutil.rmtree(key_dirs[0])
    key_dirs[0].symlink_to(outside)          # a folder of entries that leads out
    (key_dirs[1] / f"{key_dirs[1].name}{'0' * 30}.meta").symlink_to(outside / "victim.txt")
    write(tmp_path, {"src/a.frag": FRAG.format("0.25"), "src/b.frag": FRAG.format("0.75")})
    before = os.stat(outside / "victim.txt").st_mtime_ns
    p = cli("build", "src", cwd=tmp_path)
    assert p.returncode == 0, p.stdout + p.stderr
    for args in (["verify"], ["trim", "--max-size", "0"], ["clear"]):
        cli("cache", *args, cwd=tmp_path)
    assert (outside / "victim.txt").read_text() == "precious\n"
    assert os.stat(outside / "victim.txt").st_mtime_ns == before
    assert sorted(q.relative_to(outside).as_posix() for q in outside.rglob("*")) == ["idx", "victim.txt", "x", "y"]


def test_reflect_never_writes_through_a_link_inside_the_cache(tmp_path: Path) -> None:
    """`reflect` keeps its entries under <cache>/reflect/: a link planted
    there (a shared cache) is not followed for writing."""
    outside = tmp_path / "outside"
    outside.mkdir()
    write(tmp_path, {"src/a.frag": FRAG.format("0.0")})
    cli("build", "src", cwd=tmp_path, check_rc=0)
    (tmp_path / "cache/reflect").symlink_to(outside)
    p = cli("reflect", "src", cwd=tmp_path)
    assert "Traceback" not in p.stderr
    assert sorted(q.relative_to(outside).as_posix() for q in outside.rglob("*")) == []
