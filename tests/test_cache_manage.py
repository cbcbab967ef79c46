"""cache stats / trim / clear / verify, LRU order, trim during a build."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

from support import cli, cli_json, write
from himalaya_shaderc.cache import manage


def shaders(n: int, tag: str) -> dict[str, str]:
    return {f"src/{tag}{i}.frag": f"#version 450\nlayout(location = 0) out vec4 o;\n"
                                  f"void main() {{ o = vec4({i}.0, {len(tag)}.0, 0.25, 1.0); }}\n" for i in range(n)}


def keys_of(project: Path, rels: list[str]) -> set[str]:
    """Cache keys of the given shaders, through the library's own key function."""
    from himalaya_shaderc import CachedShaderCompiler, CompileOptions, ShaderCompiler

    c = CachedShaderCompiler(ShaderCompiler(CompileOptions(include_roots=((project / "src").resolve(),),
                                                          project_dir=project.resolve())),
                             project / "cache", project)
    from himalaya_shaderc.stages import stage_of

    out = set()
    for r in rels:
        p = (project / r).resolve()
        out.add(c.key_for(p, stage_of(p), p.read_bytes(), (project / "src").resolve()))
    return out


def stats_json(project: Path) -> dict:
    return json.loads(cli("cache", "stats", "--json", cwd=project, check_rc=0).stdout)


def test_stats_counts_entries_bytes_and_runs(tmp_path: Path) -> None:
    write(tmp_path, shaders(6, "a"))
    cli_json("src", real=True, cwd=tmp_path, check_rc=0)
    cli_json("src", cwd=tmp_path, check_rc=0)
    s = stats_json(tmp_path)
    assert s["entries"] == 6
    on_disk = sum(p.stat().st_size for p in (tmp_path / "cache").rglob("*") if p.is_file() and p.name not in ("stats.log", "CACHEDIR.TAG"))
    assert s["bytes"] == on_disk
    # The second build is served by the build index or the disk cache, depending on timestamps.
    assert s["runs"] == 2 and s["index_hits"] + s["hits"] == 6 and s["misses"] == 6 and s["hit_rate"] == 0.5
    assert s["oldest"] <= s["newest"] <= time.time()
    text = cli("cache", "stats", cwd=tmp_path, check_rc=0).stdout
    assert "entries:   6" in text and "hit rate 50.0 %" in text


def test_trim_evicts_least_recently_used_first(tmp_path: Path) -> None:
    write(tmp_path, {**shaders(5, "old"), **shaders(5, "new")})
    old = [f"src/old{i}.frag" for i in range(5)]
    new = [f"src/new{i}.frag" for i in range(5)]
    cli_json(*old, cwd=tmp_path, check_rc=0)
    time.sleep(0.05)
    cli_json(*new, cwd=tmp_path, check_rc=0)
    time.sleep(0.05)
    cli_json(*old[:2], cwd=tmp_path, check_rc=0)     # a hit: old0 and old1 are now the most recent
    entries = {e.key: e for e in manage.iter_entries(tmp_path / "cache") if "/" not in e.key}
    assert len(entries) == 10
    per = max(e.size for e in entries.values())
    limit = per * 4
    got = json.loads(cli("cache", "trim", "--max-size", str(limit), "--json", cwd=tmp_path, check_rc=0).stdout)
    assert got["size"] <= limit and got["removed"] >= 6
    left = {e.key for e in manage.iter_entries(tmp_path / "cache") if "/" not in e.key}
    assert keys_of(tmp_path, old[:2]) <= left            # recently used: kept
    assert not keys_of(tmp_path, old[2:]) & left         # least recently used: gone first
    assert manage.total_size(tmp_path / "cache") <= limit


def test_size_suffixes_and_bad_sizes(tmp_path: Path) -> None:
    write(tmp_path, shaders(3, "a"))
    cli_json("src", cwd=tmp_path, check_rc=0)
    assert json.loads(cli("cache", "trim", "--max-size", "1M", "--json", cwd=tmp_path, check_rc=0).stdout)["removed"] == 0
    assert json.loads(cli("cache", "trim", "--max-size", "0K", "--json", cwd=tmp_path, check_rc=0).stdout)["size"] == 0
    p = cli("cache", "trim", "--max-size", "lots", cwd=tmp_path, check_rc=2)
    assert "bad size 'lots'" in p.stderr


def test_trim_counts_entries_and_records_apart(tmp_path: Path) -> None:
    write(tmp_path, shaders(3, "a"))
    cli_json("src", cwd=tmp_path, check_rc=0)
    (tmp_path / "cache" / "reflect").mkdir()
    (tmp_path / "cache" / "reflect" / ("0" * 64 + ".json")).write_text("{}")
    got = json.loads(cli("cache", "trim", "--max-size", "0", "--json", cwd=tmp_path, check_rc=0).stdout)
    assert got["removed"] == 3 and got["records"] == 2       # the build index and the reflection record
    write(tmp_path, shaders(1, "b"))
    cli_json("src", cwd=tmp_path, check_rc=0)
    text = cli("cache", "trim", "--max-size", "0", cwd=tmp_path, check_rc=0).stdout
    assert text.startswith("removed 4 entries and 1 record, freed "), text


def test_configured_max_size_trims_after_a_build(tmp_path: Path) -> None:
    write(tmp_path, shaders(12, "a"))
    (tmp_path / "himalaya-shaderc.toml").write_text('max_size = "6K"\n')
    doc = cli_json("src", cwd=tmp_path, check_rc=0)
    assert manage.total_size(tmp_path / "cache") <= 6 * 1024
    assert any("over max_size" in w for w in doc["summary"]["warnings"])


def test_clear(tmp_path: Path) -> None:
    write(tmp_path, shaders(3, "a"))
    cli_json("src", cwd=tmp_path, check_rc=0)
    got = json.loads(cli("cache", "clear", "--json", cwd=tmp_path, check_rc=0).stdout)
    assert got["removed"] == 3 and got["records"] == 1      # three shader entries and the build index
    assert [p.name for p in (tmp_path / "cache").iterdir()] == ["CACHEDIR.TAG"]     # still a cache, empty
    assert cli_json("src", cwd=tmp_path, check_rc=0)["summary"]["compiled"] == 3


def test_verify_finds_and_removes_corrupted_entries(tmp_path: Path) -> None:
    write(tmp_path, shaders(8, "a"))
    cli_json("src", cwd=tmp_path, check_rc=0)
    metas = sorted((tmp_path / "cache").rglob("*.meta"))
    spv = [m.with_suffix(".spv") for m in metas]
    spv[0].write_bytes(spv[0].read_bytes()[:-8])                    # truncated
    b = bytearray(spv[1].read_bytes()); b[40] ^= 0x10; spv[1].write_bytes(bytes(b))   # bit flip
    metas[2].write_text("{ not json")                                # garbage
    spv[3].write_bytes(b"")                                          # emptied
    s4, s5 = spv[4].read_bytes(), spv[5].read_bytes()                # swapped
    spv[4].write_bytes(s5); spv[5].write_bytes(s4)
    metas[6].unlink()                                                # orphan .spv
    p = cli("cache", "verify", "--json", cwd=tmp_path, check_rc=1)
    got = json.loads(p.stdout)
    assert got["removed"] == 7 and got["checked"] == 9    # eight shader entries and the build index
    assert json.loads(cli("cache", "verify", "--json", cwd=tmp_path, check_rc=0).stdout)["removed"] == 0
    again = cli_json("src", cwd=tmp_path, check_rc=0)
    assert again["summary"]["compiled"] == 7 and again["summary"]["cached"] == 1


def test_trim_during_a_build_never_serves_half_an_entry(tmp_path: Path) -> None:
    write(tmp_path, shaders(40, "a"))
    cli_json("src", "-o", "ref", "--cache-dir", "refcache", cwd=tmp_path, check_rc=0)
    ref = {p.name: p.read_bytes() for p in (tmp_path / "ref").glob("*.spv")}
    stop = threading.Event()

    def trimmer() -> None:
        while not stop.is_set():
            if (tmp_path / "cache" / "CACHEDIR.TAG").exists():     # the first build has made the cache
                manage.trim(tmp_path / "cache", 3000)

    t = threading.Thread(target=trimmer)
    t.start()
    try:
        for _ in range(6):
            doc = cli_json("src", cwd=tmp_path, check_rc=0)
            assert doc["summary"]["failed"] == 0
            got = {p.name: p.read_bytes() for p in (tmp_path / "build/shaders").glob("*.spv")}
            assert got == ref
    finally:
        stop.set()
        t.join()
    assert json.loads(cli("cache", "verify", "--json", cwd=tmp_path).stdout)["removed"] == 0


def test_cache_help_lists_the_cache_commands_exit_codes(tmp_path: Path) -> None:
    """`cache --help` and `cache verify --help` give the codes a cache
    command exits with, not the build's table."""
    for args in (("cache", "--help"), ("cache", "verify", "--help")):
        text = cli(*args, cwd=tmp_path, check_rc=0).stdout
        table = text.split("Exit codes:", 1)[1]
        assert "1  cache verify: bad entries were found and removed" in table, text
        assert "shader" not in table and "--check" not in table, text
    for sub in ("stats", "trim", "clear"):
        text = cli("cache", sub, "--help", cwd=tmp_path, check_rc=0).stdout
        table = text.split("Exit codes:", 1)[1]
        assert "0  done" in table and "2  usage" in table and "verify" not in table, text
        assert "--json" not in text or "one JSON document on stdout" in text, text
    assert "one JSON document on stdout" in cli("cache", "verify", "--help", cwd=tmp_path).stdout


def test_verify_names_each_bad_entry_and_the_shader_it_was_for(tmp_path: Path) -> None:
    write(tmp_path, shaders(3, "a"))
    cli_json("src", cwd=tmp_path, check_rc=0)
    metas = sorted((tmp_path / "cache").rglob("*.meta"))
    source = json.loads(metas[0].read_text())["source"]
    metas[0].with_suffix(".spv").write_bytes(b"garbage")
    metas[1].write_text("{ not json")
    text = cli("cache", "verify", cwd=tmp_path, check_rc=1).stdout
    assert text.splitlines()[0] == "checked 3 entries and 1 record, removed 2 bad entries"   # as `cache stats` counts
    assert text.splitlines()[-1] == "the next build compiles their shaders again", text
    assert f"  {metas[0].stem} ({source}): the .spv is not SPIR-V" in text.splitlines(), text
    assert any(line.startswith(f"  {metas[1].stem}: ") for line in text.splitlines()), text   # no source to name
    third = json.loads(metas[2].read_text())["source"]
    metas[2].with_suffix(".spv").write_bytes(b"garbage")
    got = json.loads(cli("cache", "verify", "--json", cwd=tmp_path, check_rc=1).stdout)
    assert got["bad"] == [{"key": metas[2].stem, "source": third, "reason": "the .spv is not SPIR-V"}]
    one = cli("cache", "verify", cwd=tmp_path, check_rc=0).stdout
    assert one.splitlines() == ["checked 0 entries and 1 record, removed 0 bad entries"]     # the build index


def test_a_folder_that_is_no_cache_is_refused_and_nothing_in_it_is_deleted(tmp_path: Path) -> None:
    """A wrong --cache-dir (a typo, a project folder) is exit 2 naming it,
    for every cache command; nothing in it is touched."""
    write(tmp_path, {"proj/builds/release.json": "{}\n", "proj/ab/readme.txt": "mine\n", "proj/notes.txt": "x\n",
                     "afile": "x\n"})
    before = sorted(p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*"))
    for folder, says in (("proj", "does not look like a himalaya-shaderc cache"), ("nowhere", "no cache folder"),
                         ("afile", "is not a folder")):
        for cmd in (["stats"], ["verify"], ["trim", "--max-size", "0"], ["clear"]):
            p = cli("cache", *cmd, "--cache-dir", folder, cwd=tmp_path, check_rc=2)
            assert says in p.stderr and folder in p.stderr, (cmd, p.stderr)
    assert sorted(p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*")) == before


def test_files_in_a_cache_that_are_not_its_own_are_left_alone_and_named(tmp_path: Path) -> None:
    write(tmp_path, shaders(2, "a"))
    cli_json("src", cwd=tmp_path, check_rc=0)
    key_dir = next(d for d in (tmp_path / "cache").iterdir() if len(d.name) == 2)
    foreign = [key_dir / "notes.txt", key_dir / "deadbeef.spv.tmp", tmp_path / "cache/zz/x.meta",
               tmp_path / "cache/builds/readme.md"]
    for f in foreign:
        f.parent.mkdir(exist_ok=True)
        f.write_text("mine\n")
    got = json.loads(cli("cache", "verify", "--json", cwd=tmp_path, check_rc=0).stdout)
    assert got["removed"] == 0
    assert sorted(got["not_cache_files"]) == sorted(f.relative_to(tmp_path / "cache").as_posix() for f in foreign)
    text = cli("cache", "verify", cwd=tmp_path, check_rc=0).stdout
    assert "left alone, not cache files: " in text and "zz/x.meta" in text, text
    cli("cache", "trim", "--max-size", "0", cwd=tmp_path, check_rc=0)
    cli("cache", "clear", cwd=tmp_path, check_rc=0)
    assert all(f.read_text() == "mine\n" for f in foreign)
    assert not list((tmp_path / "cache").rglob("*.spv")) and not (tmp_path / "cache/stats.log").exists()


def test_a_folder_of_other_json_files_is_no_cache(tmp_path: Path) -> None:
    """Untagged, holding only ``builds/*.json`` that are not build indexes
    (``<16 hex digits>.json``): refused by every cache command and by a
    build, and nothing in it is touched."""
    write(tmp_path, {"fh3/builds/nightly.json": '{"job":"nightly"}\n', "fh3/builds/pr.json": "{}\n"})
    write(tmp_path, shaders(1, "a"))
    for cmd in (["verify"], ["trim", "--max-size", "0"], ["clear"]):
        p = cli("cache", *cmd, "--cache-dir", "fh3", cwd=tmp_path, check_rc=2)
        assert "fh3: does not look like a himalaya-shaderc cache" in p.stderr and "builds/nightly.json" in p.stderr, \
            (cmd, p.stderr)
    cli("src", "--cache-dir", "fh3", "-o", "out", cwd=tmp_path, check_rc=2)
    assert sorted(p.relative_to(tmp_path / "fh3").as_posix() for p in (tmp_path / "fh3").rglob("*")) == [
        "builds", "builds/nightly.json", "builds/pr.json"]
    assert (tmp_path / "fh3/builds/nightly.json").read_text() == '{"job":"nightly"}\n'


# (path under the cache, whether it is a name the tool makes) for every record kind
RECORD_NAMES = [("builds/0123456789abcdef.json", True), ("builds/mine.json", False),
                ("builds/0123456789abcdef0.json", False), ("builds/0123456789ABCDEF.json", False),
                ("builds/sub/0123456789abcdef.json", False),
                ("pipelines/ab/ab" + "1" * 62 + ".json", True), ("pipelines/ab/cd" + "1" * 62 + ".json", False),
                ("pipelines/ab/ab" + "1" * 30 + ".json", True),      # a verdict of a cache before format 3
                ("pipelines/device-" + "2" * 32 + ".json", True), ("pipelines/timings.json", True),
                ("pipelines/notes.json", False), ("pipelines/device-x.json", False),
                ("reflect/" + "3" * 64 + ".json", True), ("reflect/" + "3" * 64 + ".cross.json", True),
                ("reflect/entries/" + "4" * 16 + "/sub/a.frag.spv.json", True),
                ("reflect/entries/" + "4" * 16 + "/a.frag.json", False), ("reflect/entries/mine/a.spv.json", False),
                ("reflect/mine.json", False), ("remote/" + "5" * 64 + ".json", False), ("remote/mine.json", False)]


def test_only_names_the_tool_makes_are_records(tmp_path: Path) -> None:
    """``clear`` removes exactly the records named as the tool names them;
    every other file stays, and ``verify`` names each of those."""
    write(tmp_path, shaders(1, "a"))
    cli_json("src", cwd=tmp_path, check_rc=0)
    cli("reflect", "src", "--json", cwd=tmp_path, check_rc=0)
    cache = tmp_path / "cache"
    # what the tool itself wrote is all its own
    assert json.loads(cli("cache", "verify", "--json", cwd=tmp_path, check_rc=0).stdout)["not_cache_files"] == []
    index = [p for p in cache.rglob("*.json") if p.parts[len(cache.parts)] in ("builds", "reflect")]
    assert {p.parts[len(cache.parts)] for p in index} == {"builds", "reflect"}
    write(cache, {rel: '{"mine": 1}\n' for rel, _ in RECORD_NAMES} | {"builds/readme.txt": "x\n"})
    foreign = sorted([rel for rel, ours in RECORD_NAMES if not ours] + ["builds/readme.txt"])
    got = json.loads(cli("cache", "verify", "--json", cwd=tmp_path, check_rc=0).stdout)
    assert got["not_cache_files"] == foreign
    assert got["records"] == len(index) + sum(ours for _, ours in RECORD_NAMES)
    got = json.loads(cli("cache", "clear", "--json", cwd=tmp_path, check_rc=0).stdout)
    assert got["records"] == len(index) + sum(ours for _, ours in RECORD_NAMES)
    left = sorted(p.relative_to(cache).as_posix() for p in cache.rglob("*") if p.is_file())
    assert left == sorted(foreign + ["CACHEDIR.TAG"])
    assert all((cache / rel).read_text() == '{"mine": 1}\n' for rel in foreign if rel.endswith(".json"))
