"""What a new user's trial of config defines and the output folder found:
a define of a bad type, outputs renamed by an option, a one-file build
over another source's output, a corrupt manifest (real CLI)."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from himalaya_shaderc import config
from himalaya_shaderc.errors import ConfigError
from support import cli, write

FRAG = "#version 450\nlayout(location = 0) out vec4 c;\nvoid main() { c = vec4(1.0); }\n"
COMP = "#version 450\nlayout(local_size_x = 1) in;\nvoid main() {}\n"


# ---- a define's value in TOML is a string, integer, float or boolean ----

TYPED = "must be a string, integer, float or boolean, not"


@pytest.mark.parametrize("toml,where,why", [
    ("define = { A = [1] }\n", "define A = [1]", TYPED + " array"),
    ("define = { A = { b = 1 } }\n", "define A = {'b': 1}", TYPED + " table"),
    ("define = [1]\n", "define: 1", 'is not a "NAME[=VALUE]" string'),
    ('define = ["A=1", ["B"]]\n', "define: ['B']", 'is not a "NAME[=VALUE]" string'),
    ('[files]\n"*.frag" = { defines = { A = [1] } }\n', "files.'*.frag': define A = [1]", TYPED + " array"),
    ('[permutations]\n"a.frag" = { A = [[1]] }\n', "permutations.'a.frag'.A: [1]", TYPED + " array"),
])
def test_a_define_of_a_bad_type_is_a_config_error(toml: str, where: str, why: str, tmp_path: Path) -> None:
    write(tmp_path, {"himalaya-shaderc.toml": toml, "a.frag": FRAG})
    p = cli("build", "a.frag", "-o", "out", "--cache-dir", "cache", cwd=tmp_path, check_rc=2)
    line = len(toml.splitlines())        # the bad value's line is the last
    assert f"error: himalaya-shaderc.toml:{line}: {where}" in p.stderr, p.stderr
    assert why in p.stderr, p.stderr
    assert not (tmp_path / "out").exists()


def test_every_define_value_type_that_toml_allows_is_taken(tmp_path: Path) -> None:
    data = {"define": {"S": "x", "I": 2, "F": 1.5, "T": True, "N": False}}
    config.validate(data, tmp_path / "x.toml", "")
    (tmp_path / "himalaya-shaderc.toml").write_text('define = { S = "x", I = 2, F = 1.5, T = true, N = false }\n')
    cfg, _ = config.merged({}, tmp_path)
    assert sorted(cfg["define"]) == [("F", "1.5"), ("I", "2"), ("N", "0"), ("S", "x"), ("T", "1")]


@pytest.mark.parametrize("value", [float("inf"), "a\nb", "x\\"])
def test_a_define_value_the_preamble_cannot_hold_is_refused(value: object, tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="define A"):
        config.validate({"define": {"A": value}}, tmp_path / "x.toml", "")


# ---- a tree build removes what an option renamed ----

def _outputs(out: Path) -> list[str]:
    return sorted(json.loads((out / "manifest.json").read_text())["outputs"])


@pytest.mark.parametrize("first,then,old,new", [("strip-glsl", "keep", "k.comp.spv", "k.comp.glsl.spv"),
                                                ("keep", "strip-glsl", "k.comp.glsl.spv", "k.comp.spv")])
def test_switching_output_names_removes_the_old_output(first: str, then: str, old: str, new: str,
                                                       tmp_path: Path) -> None:
    write(tmp_path, {"src/k.comp.glsl": COMP})
    base = ("build", "src", "-o", "out", "--cache-dir", "cache")
    cli(*base, "--output-names", first, "-q", cwd=tmp_path, check_rc=0)
    assert (tmp_path / "out" / old).exists()
    doc = json.loads(cli(*base, "--output-names", then, "--check", "--json", cwd=tmp_path, check_rc=1).stdout)
    assert doc["summary"]["removed"] == [old]
    cli(*base, "--output-names", then, "-q", cwd=tmp_path, check_rc=0)
    assert not (tmp_path / "out" / old).exists()
    assert _outputs(tmp_path / "out") == [new]
    cli(*base, "--output-names", then, "--check", "-q", cwd=tmp_path, check_rc=0)


# ---- a build does not take over another source's output ----

def test_a_one_file_build_does_not_overwrite_another_sources_output(tmp_path: Path) -> None:
    write(tmp_path, {"src/a.frag": FRAG, "src/sub/a.frag": FRAG.replace("1.0", "0.5")})
    cli("build", "src", "-o", "out", "--cache-dir", "cache", "-q", cwd=tmp_path, check_rc=0)
    out = tmp_path / "out"
    before = {p.name: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    manifest = (out / "manifest.json").read_text()
    for extra in ((), ("--check",)):
        p = cli("build", "src/sub/a.frag", "-o", "out", "--cache-dir", "cache", *extra, cwd=tmp_path, check_rc=2)
        assert "src/a.frag" in p.stderr and "src/sub/a.frag" in p.stderr and "out/a.frag.spv" in p.stderr, p.stderr
        assert "-o" in p.stderr, p.stderr
        assert {p.name: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before
        assert (out / "manifest.json").read_text() == manifest
    # its own output, or one whose source is gone, is no conflict
    cli("build", "src/a.frag", "-o", "out", "--cache-dir", "cache", "-q", cwd=tmp_path, check_rc=0)
    (tmp_path / "src/a.frag").unlink()
    cli("build", "src/sub/a.frag", "-o", "out", "--cache-dir", "cache", "-q", cwd=tmp_path, check_rc=0)
    assert json.loads((out / "manifest.json").read_text())["outputs"]["a.frag.spv"]["source"] == "src/sub/a.frag"


def test_a_subfolder_build_does_not_overwrite_its_trees_other_outputs(tmp_path: Path) -> None:
    """The tree names src/base/t.frag and src/sub/base/t.frag apart; a build
    of src/sub alone would write the second over the first's output."""
    write(tmp_path, {"src/base/t.frag": FRAG, "src/sub/base/t.frag": FRAG.replace("1.0", "0.5")})
    cli("build", "src", "-o", "out", "--cache-dir", "cache", "-q", cwd=tmp_path, check_rc=0)
    out = tmp_path / "out"
    before = {str(p.relative_to(out)): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    p = cli("build", "src/sub", "-o", "out", "--cache-dir", "cache", cwd=tmp_path, check_rc=2)
    assert ("src/sub/base/t.frag would be written to out/base/t.frag.spv, which out/manifest.json lists as "
            "the output of src/base/t.frag") in p.stderr, p.stderr
    assert {str(p.relative_to(out)): p.read_bytes() for p in out.rglob("*") if p.is_file()} == before


def test_a_src_link_pointed_at_another_tree_takes_its_outputs_over(tmp_path: Path) -> None:
    write(tmp_path, {"a/x.frag": FRAG, "b/x.frag": FRAG.replace("1.0", "0.5")})
    (tmp_path / "src").symlink_to("a")
    cli("build", "src", "-o", "out", "--cache-dir", "cache", "-q", cwd=tmp_path, check_rc=0)
    first = (tmp_path / "out/x.frag.spv").read_bytes()
    (tmp_path / "src").unlink()
    (tmp_path / "src").symlink_to("b")
    cli("build", "src", "-o", "out", "--cache-dir", "cache", "-q", cwd=tmp_path, check_rc=0)
    assert (tmp_path / "out/x.frag.spv").read_bytes() != first


def test_an_entry_whose_output_was_deleted_leaves_the_manifest(tmp_path: Path) -> None:
    """A one-file build's flat output, deleted by hand: the next tree build
    drops its manifest entry (and --check says the manifest would change)."""
    write(tmp_path, {"src/sub/a.frag": FRAG, "src/b.frag": FRAG.replace("1.0", "0.5")})
    cli("build", "src", "-o", "out", "--cache-dir", "cache", "-q", cwd=tmp_path, check_rc=0)
    cli("build", "src/sub/a.frag", "-o", "out", "--cache-dir", "cache", "-q", cwd=tmp_path, check_rc=0)
    manifest = tmp_path / "out/manifest.json"
    assert set(json.loads(manifest.read_text())["outputs"]) == {"a.frag.spv", "b.frag.spv", "sub/a.frag.spv"}
    (tmp_path / "out/a.frag.spv").unlink()
    doc = json.loads(cli("build", "src", "-o", "out", "--cache-dir", "cache", "--check", "--json", cwd=tmp_path,
                         check_rc=1).stdout)["summary"]
    assert doc["would_change"] == ["manifest.json"] and doc["removed"] == []
    p = cli("build", "src", "-o", "out", "--cache-dir", "cache", cwd=tmp_path, check_rc=0)
    assert "removed" not in p.stderr, p.stderr
    assert set(json.loads(manifest.read_text())["outputs"]) == {"b.frag.spv", "sub/a.frag.spv"}


def test_a_source_recorded_under_another_project_is_its_own_output(tmp_path: Path) -> None:
    """Built once with the source outside the project (its absolute path in
    the manifest), then with --project-dir holding it: the same file."""
    write(tmp_path, {"elsewhere/s/a.frag": FRAG})
    (tmp_path / "work").mkdir()
    src = str(tmp_path / "elsewhere/s")
    cli("build", src, "-o", "o", "-q", cwd=tmp_path / "work", check_rc=0)
    cli("build", src, "-o", "o", "-q", "--project-dir", "..", cwd=tmp_path / "work", check_rc=0)
    cli("build", src + "/a.frag", "-o", "o", "-q", cwd=tmp_path / "work", check_rc=0)


# ---- a build leaves nothing in a folder but its outputs and the manifest ----

@pytest.mark.parametrize("out,listing", [
    ("out", {"src": ["a.frag"], "out": ["a.frag.spv", "manifest.json"]}),
    ("src", {"src": ["a.frag", "a.frag.spv", "manifest.json"]}),          # built in place
])
def test_no_lock_file_is_left_in_the_output_or_source_folder(out: str, listing: dict[str, list[str]],
                                                              tmp_path: Path) -> None:
    write(tmp_path, {"src/a.frag": FRAG})
    cli("build", "src", "-o", out, "--cache-dir", "cache", "-q", cwd=tmp_path, check_rc=0)
    assert {d: sorted(p.name for p in (tmp_path / d).iterdir()) for d in listing} == listing


def test_a_lock_file_an_older_build_left_is_removed(tmp_path: Path) -> None:
    write(tmp_path, {"src/a.frag": FRAG, "out/.manifest.lock": ""})
    cli("build", "src", "-o", "out", "--cache-dir", "cache", "-q", cwd=tmp_path, check_rc=0)
    assert not (tmp_path / "out/.manifest.lock").exists()


def test_where_a_folder_cannot_be_locked_a_lock_file_is_used(tmp_path: Path,
                                                             monkeypatch: pytest.MonkeyPatch) -> None:
    """flock on NFS wants a descriptor open for writing, which a folder's
    never is: the lock falls back to OUT/.manifest.lock."""
    import errno
    import fcntl
    import os
    import stat

    real_flock = fcntl.flock
    locked: list[str] = []

    def flock(fd: int, op: int) -> None:
        if stat.S_ISDIR(os.fstat(fd).st_mode):
            raise OSError(errno.EBADF, os.strerror(errno.EBADF))
        locked.append(os.readlink(f"/proc/self/fd/{fd}"))
        real_flock(fd, op)

    monkeypatch.setattr(fcntl, "flock", flock)
    write(tmp_path, {"src/a.frag": FRAG})
    cli("build", "src", "-o", "out", "--cache-dir", "cache", "-q", cwd=tmp_path, check_rc=0)
    assert str(tmp_path.resolve() / "out/.manifest.lock") in locked


def test_a_renamed_folder_leaves_no_empty_output_folder(tmp_path: Path) -> None:
    write(tmp_path, {"src/old/deep/a.frag": FRAG, "src/kept/b.frag": FRAG, "src/kept/c.frag": FRAG})
    base = ("build", "src", "-o", "out", "--cache-dir", "cache", "-q")
    cli(*base, cwd=tmp_path, check_rc=0)
    (tmp_path / "out/kept/mine.txt").write_text("not ours")       # a folder that holds a user's file stays
    (tmp_path / "src/old").rename(tmp_path / "src/new")
    (tmp_path / "src/kept/b.frag").unlink()
    (tmp_path / "src/kept/c.frag").unlink()
    cli(*base, cwd=tmp_path, check_rc=0)
    assert sorted(p.relative_to(tmp_path / "out").as_posix() for p in (tmp_path / "out").rglob("*")) == [
        "kept", "kept/mine.txt", "manifest.json", "new", "new/deep", "new/deep/a.frag.spv"]


# ---- a corrupt manifest is a warning, and the build index still knows the outputs ----

@pytest.mark.parametrize("junk", ["xx\n", '{"format": 1, "outputs": []}\n'])
def test_a_corrupt_manifest_is_rebuilt_with_a_warning_and_orphans_go(junk: str, tmp_path: Path) -> None:
    write(tmp_path, {"src/a.frag": FRAG, "src/b.frag": FRAG.replace("1.0", "0.5")})
    base = ("build", "src", "-o", "out", "--cache-dir", "cache")
    cli(*base, "-q", cwd=tmp_path, check_rc=0)
    (tmp_path / "out/manifest.json").write_text(junk)
    (tmp_path / "src/b.frag").unlink()
    doc = json.loads(cli(*base, "--check", "--json", cwd=tmp_path, check_rc=1).stdout)
    assert doc["summary"]["removed"] == ["b.frag.spv"]
    p = cli(*base, cwd=tmp_path, check_rc=0)
    assert "warning: out/manifest.json was unreadable" in p.stderr and "rebuilt from this build" in p.stderr, p.stderr
    assert not (tmp_path / "out/b.frag.spv").exists()
    assert _outputs(tmp_path / "out") == ["a.frag.spv"]


def test_a_corrupt_manifest_without_a_build_index_is_a_warning(tmp_path: Path) -> None:
    write(tmp_path, {"src/a.frag": FRAG, "src/b.frag": FRAG.replace("1.0", "0.5")})
    cli("build", "src", "-o", "out", "--cache-dir", "cache", "-q", cwd=tmp_path, check_rc=0)
    (tmp_path / "out/manifest.json").write_text("xx")
    (tmp_path / "src/b.frag").unlink()
    p = cli("build", "src", "-o", "out", "--cache-dir", "cache2", cwd=tmp_path, check_rc=0)
    assert "warning: out/manifest.json was unreadable" in p.stderr, p.stderr
    assert "outputs it listed that this build does not make stay" in p.stderr, p.stderr
    assert (tmp_path / "out/b.frag.spv").exists()         # nothing knows it was ours
