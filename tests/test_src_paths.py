"""What a build makes of the SRC paths it is given: one owner per output
(a second tree is refused, as ninja refuses two rules for one output), a
symlinked SRC kept as typed, overlapping SRC built once under the
outermost, and a file or subfolder of the configured tree built as part
of that tree (real CLI, in-process but for one end-to-end case)."""
from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest

from support import SHADERS, cli, write

FRAG = "#version 450\nlayout(location = 0) out vec4 c;\nvoid main() { c = vec4(1.0); }\n"
BASE = ("-o", "out", "--cache-dir", "cache")


def _snapshot(*folders: Path) -> dict[str, tuple[bytes, int]]:
    """Every file under ``folders``: its bytes and mtime (nothing written, not even the same bytes again)."""
    return {str(p): (p.read_bytes(), p.stat().st_mtime_ns) for f in folders if f.exists()
            for p in sorted(f.rglob("*")) if p.is_file()}


def _sources(out: Path) -> dict[str, str]:
    return {rel: e["source"] for rel, e in json.loads((out / "manifest.json").read_text())["outputs"].items()}


# ---- a second tree does not take over another tree's outputs ----

def test_a_second_tree_is_refused_and_nothing_is_written(tmp_path: Path) -> None:
    """The issue's reproduction: alt/ holds a copy of one shader of shaders/."""
    shutil.copytree(SHADERS, tmp_path / "shaders")
    write(tmp_path, {"alt/fullscreen.vert": (SHADERS / "fullscreen.vert").read_text()})
    cli("build", "shaders", *BASE, "-q", cwd=tmp_path, check_rc=0)
    before = _snapshot(tmp_path / "out", tmp_path / "cache")
    for extra in ((), ("--check",)):
        p = cli("build", "alt", *BASE, *extra, cwd=tmp_path, check_rc=2)
        assert ("error: alt/fullscreen.vert would be written to out/fullscreen.vert.spv, which out/manifest.json "
                "lists as the output of shaders/fullscreen.vert") in p.stderr, p.stderr
        assert "-o" in p.stderr and "delete" in p.stderr, p.stderr        # what to do
        assert _snapshot(tmp_path / "out", tmp_path / "cache") == before
    # the next step no longer deletes the first tree's output
    (tmp_path / "alt/fullscreen.vert").unlink()
    cli("build", "alt", *BASE, "-q", cwd=tmp_path, check_rc=0)
    assert (tmp_path / "out/fullscreen.vert.spv").exists()
    assert _sources(tmp_path / "out")["fullscreen.vert.spv"] == "shaders/fullscreen.vert"


def test_a_copy_of_the_tree_at_another_path_is_refused_once_for_all_its_outputs(tmp_path: Path) -> None:
    shutil.copytree(SHADERS, tmp_path / "shaders")
    shutil.copytree(SHADERS, tmp_path / "copy")
    cli("build", "shaders", *BASE, "-q", cwd=tmp_path, check_rc=0)
    before = _snapshot(tmp_path / "out")
    n = len(_sources(tmp_path / "out"))
    p = cli("build", "copy", *BASE, cwd=tmp_path, check_rc=2)
    assert f"(and {n - 1} more outputs of other sources)" in p.stderr, p.stderr
    assert p.stderr.count("error:") == 1, p.stderr
    assert _snapshot(tmp_path / "out") == before


def test_the_same_files_by_another_path_are_no_takeover(tmp_path: Path) -> None:
    """The tree by its absolute path, or through a link to it: the same
    sources, so no refusal (and their entries keep to one spelling each time)."""
    write(tmp_path, {"src/a.frag": FRAG})
    (tmp_path / "link").symlink_to("src")
    cli("build", "src", *BASE, "-q", cwd=tmp_path, check_rc=0)
    cli("build", str(tmp_path / "src"), *BASE, "-q", cwd=tmp_path, check_rc=0)
    cli("build", "link", *BASE, "-q", cwd=tmp_path, check_rc=0)
    assert _sources(tmp_path / "out") == {"a.frag.spv": "link/a.frag"}
    cli("build", "src", *BASE, "-q", cwd=tmp_path, check_rc=0)
    assert _sources(tmp_path / "out") == {"a.frag.spv": "src/a.frag"}


def test_an_output_deleted_by_hand_may_go_to_another_source(tmp_path: Path) -> None:
    """The way out the refusal names: once the output is gone, there is nothing to take over."""
    write(tmp_path, {"src/a.frag": FRAG, "alt/a.frag": FRAG.replace("1.0", "0.5")})
    cli("build", "src", *BASE, "-q", cwd=tmp_path, check_rc=0)
    cli("build", "alt", *BASE, "-q", cwd=tmp_path, check_rc=2)
    (tmp_path / "out/a.frag.spv").unlink()
    cli("build", "alt", *BASE, "-q", cwd=tmp_path, check_rc=0)
    assert _sources(tmp_path / "out") == {"a.frag.spv": "alt/a.frag"}


# ---- a symlinked SRC keeps its paths as typed ----

BAD = "#version 450\n#include \"h.glsl\"\nvoid main() { undefined_call(); }\n"


def _linked_tree(tmp_path: Path, name: str) -> Path:
    """A project at ``tmp_path/name`` whose shaders/ is a link to a tree outside it."""
    tree = tmp_path / f"{name}-tree"
    write(tree, {"a.frag": FRAG, "sub/b.frag": FRAG.replace("1.0", "0.5"), "bad.frag": BAD, "h.glsl": "\n"})
    proj = tmp_path / name
    (proj / ".git").mkdir(parents=True)
    (proj / "shaders").symlink_to(tree)
    return proj


def test_a_symlinked_src_keeps_its_paths_as_typed(tmp_path: Path) -> None:
    proj = _linked_tree(tmp_path, "p")
    p = cli("build", "shaders", *BASE, "-v", cwd=proj, check_rc=1, real=True)
    assert "shaders/bad.frag:3: error:" in p.stderr, p.stderr
    assert "lies outside the project" not in p.stderr and "absolute path" not in p.stderr, p.stderr
    assert "p-tree" not in p.stderr + p.stdout, p.stderr          # no path names the link's target
    assert _sources(proj / "out") == {"a.frag.spv": "shaders/a.frag", "sub/b.frag.spv": "shaders/sub/b.frag"}
    doc = json.loads(cli("build", "shaders", *BASE, "--json", cwd=proj, check_rc=1).stdout)
    assert sorted(s["source"] for s in doc["shaders"]) == ["shaders/a.frag", "shaders/bad.frag", "shaders/sub/b.frag"]


def test_a_symlinked_src_shares_its_cache_across_checkouts(tmp_path: Path) -> None:
    """Two checkouts whose shaders/ link to two copies of a tree: the keys
    hold no absolute path, so the second checkout is served by the first's cache."""
    first, second = _linked_tree(tmp_path, "one"), _linked_tree(tmp_path, "two")
    cache = str(tmp_path / "cache")
    cli("build", "shaders", "-o", "out", "--cache-dir", cache, "-q", cwd=first, check_rc=1)
    doc = json.loads(cli("build", "shaders", "-o", "out", "--cache-dir", cache, "--json", cwd=second,
                         check_rc=1).stdout)
    summary = doc["summary"]
    assert (summary["compiled"], summary["cached"], summary["failed"]) == (0, 2, 1), summary   # the failure too


def test_a_src_link_retargeted_keeps_the_output_it_names(tmp_path: Path) -> None:
    """shaders -> a, then shaders -> b (another worktree): the same sources as typed."""
    write(tmp_path, {"a/x.frag": FRAG, "a/y.frag": FRAG, "b/x.frag": FRAG.replace("1.0", "0.5")})
    (tmp_path / "src").symlink_to("a")
    cli("build", "src", *BASE, "-q", cwd=tmp_path, check_rc=0)
    (tmp_path / "src").unlink()
    (tmp_path / "src").symlink_to("b")
    p = cli("build", "src", *BASE, cwd=tmp_path, check_rc=0)
    assert "1 removed" in p.stderr, p.stderr                       # y.frag is gone from the tree
    assert _sources(tmp_path / "out") == {"x.frag.spv": "src/x.frag"}
    assert not (tmp_path / "out/y.frag.spv").exists()


def test_an_include_through_a_symlinked_src_still_may_not_escape(tmp_path: Path) -> None:
    """Resolved only to find escapes: a header link inside the linked tree to outside it is refused."""
    proj = _linked_tree(tmp_path, "p")
    write(tmp_path, {"secret.glsl": "float f() { return 1.0; }\n"})
    (tmp_path / "p-tree/h.glsl").unlink()
    (tmp_path / "p-tree/h.glsl").symlink_to(tmp_path / "secret.glsl")
    p = cli("build", "shaders", *BASE, cwd=proj, check_rc=1)
    assert 'include "h.glsl" resolves to' in p.stderr and "outside the include roots" in p.stderr, p.stderr


# ---- overlapping SRC: each shader once, under the outermost ----

def _bundled(tmp_path: Path) -> Path:
    shutil.copytree(SHADERS, tmp_path / "shaders")
    (tmp_path / ".git").mkdir()
    return tmp_path


@pytest.mark.parametrize("args", [("shaders", "shaders/rt"), ("shaders/rt", "shaders"),
                                  ("shaders", "shaders/rt/miss.rmiss"), ("shaders/rt/", "./shaders")])
def test_overlapping_src_builds_each_shader_once_under_the_outermost(args: tuple[str, ...], tmp_path: Path) -> None:
    proj = _bundled(tmp_path)
    cli("build", "shaders", *BASE, "-q", cwd=proj, check_rc=0)
    manifest = (proj / "out/manifest.json").read_bytes()
    doc = json.loads(cli("build", *args, *BASE, "--json", cwd=proj, check_rc=0).stdout)
    assert doc["summary"]["compiled"] == 0, doc["summary"]          # the same keys: the same include roots
    inner = next(a for a in args if "rt" in a).rstrip("/")
    assert [w for w in doc["summary"]["warnings"] if "inside" in w] == [
        f"{inner} lies inside shaders: each shader is built once, as part of shaders"], doc["summary"]
    assert (proj / "out/manifest.json").read_bytes() == manifest
    assert not (proj / "out/miss.rmiss.spv").exists()


# ---- a file or subfolder of the configured tree builds the tree's own output ----

@pytest.mark.parametrize("src,outputs", [("shaders/rt/miss.rmiss", ["rt/miss.rmiss.spv"]),
                                         ("shaders/rt", ["rt/anyhit.rahit.spv", "rt/closesthit.rchit.spv",
                                                         "rt/miss.rmiss.spv", "rt/raygen.rgen.spv",
                                                         "rt/shadow.rmiss.spv"])])
def test_a_file_or_subfolder_of_the_configured_tree_builds_the_trees_output(src: str, outputs: list[str],
                                                                             tmp_path: Path) -> None:
    proj = _bundled(tmp_path)
    write(proj, {"himalaya-shaderc.toml": 'src = ["shaders"]\n'})
    doc = json.loads(cli("build", src, "--json", cwd=proj, check_rc=0).stdout)
    out = proj / "build/shaders"
    assert sorted(_sources(out)) == outputs, doc
    assert all(_sources(out)[o] == "shaders/" + o.removesuffix(".spv") for o in outputs)
    tree_build = _sources(out)
    before = {o: (out / o).read_bytes() for o in outputs}
    cli("build", "-q", cwd=proj, check_rc=0)                        # the whole tree: the same outputs, no clash
    assert {o: (out / o).read_bytes() for o in outputs} == before
    assert set(tree_build) <= set(_sources(out))
    doc = json.loads(cli("build", src, "--json", cwd=proj, check_rc=0).stdout)
    assert doc["summary"]["compiled"] == 0, doc["summary"]          # as `ninja build/shaders/rt/miss.rmiss.spv`


def test_a_file_outside_the_configured_tree_keeps_its_own_folder_as_root(tmp_path: Path) -> None:
    proj = _bundled(tmp_path)
    write(proj, {"himalaya-shaderc.toml": 'src = ["shaders"]\n', "extra/sub/x.frag": FRAG})
    cli("build", "extra/sub/x.frag", "-q", cwd=proj, check_rc=0)
    assert _sources(proj / "build/shaders") == {"x.frag.spv": "extra/sub/x.frag"}


def test_a_symlinked_src_is_named_as_typed_in_warnings(tmp_path: Path) -> None:
    """display() of a relative path keeps its links: the warning of an empty
    linked SRC, and the note of one inside another, name the link."""
    proj = _linked_tree(tmp_path, "p")
    (tmp_path / "empty-tree").mkdir()
    (proj / "empty").symlink_to(tmp_path / "empty-tree")
    p = cli("build", "empty", *BASE, cwd=proj, check_rc=0)
    assert "warning: empty: no shaders found" in p.stderr, p.stderr
    p = cli("build", "shaders", "shaders/sub", *BASE, cwd=proj, check_rc=1)
    assert "warning: shaders/sub lies inside shaders: each shader is built once" in p.stderr, p.stderr


def test_a_stageless_file_named_beside_its_tree_is_still_built_under_it(tmp_path: Path) -> None:
    """The walk leaves out a .glsl without a stage; named with --stage beside
    its folder, it is built once, named from that folder."""
    write(tmp_path, {"src/a.frag": FRAG, "src/sub/k.glsl": "#version 450\nlayout(local_size_x = 1) in;\nvoid main() {}\n"})
    p = cli("build", "src", "src/sub/k.glsl", "--stage", "comp", *BASE, cwd=tmp_path, check_rc=0)
    assert "src/sub/k.glsl lies inside src: each shader is built once, as part of src" in p.stderr, p.stderr
    assert _sources(tmp_path / "out") == {"a.frag.spv": "src/a.frag", "sub/k.glsl.spv": "src/sub/k.glsl"}


def test_the_rule_a_symlinked_src_is_told_to_add_matches_it(tmp_path: Path) -> None:
    """A linked SRC of stage-less .glsl files: the rule the warning suggests
    names the link, and with it the files build."""
    write(tmp_path, {"fsr/k.glsl": "#version 450\nlayout(local_size_x = 1) in;\nvoid main() {}\n"})
    (tmp_path / "proj/.git").mkdir(parents=True)
    (tmp_path / "proj/shaders").symlink_to(tmp_path / "fsr")
    p = cli("build", "shaders", *BASE, cwd=tmp_path / "proj", check_rc=0)
    assert '[files] "shaders/*.glsl" = { stage = "comp" }' in p.stderr, p.stderr
    write(tmp_path / "proj", {"himalaya-shaderc.toml": '[files]\n"shaders/*.glsl" = { stage = "comp" }\n'})
    cli("build", "shaders", *BASE, "-q", cwd=tmp_path / "proj", check_rc=0)
    assert _sources(tmp_path / "proj/out") == {"k.glsl.spv": "shaders/k.glsl"}


def test_two_corpus_trees_into_one_folder_are_refused(tmp_path: Path) -> None:
    """The corpus read in place: bloom/ and pbribl/ both hold skybox.frag and skybox.vert."""
    from support import CORPUS

    cli("build", str(CORPUS / "bloom"), "-o", "out", "--cache-dir", "cache", "-q", cwd=tmp_path, check_rc=0)
    before = _snapshot(tmp_path / "out")
    p = cli("build", str(CORPUS / "pbribl"), "-o", "out", "--cache-dir", "cache", cwd=tmp_path, check_rc=2)
    assert "pbribl/skybox.frag would be written to out/skybox.frag.spv" in p.stderr, p.stderr
    assert "bloom/skybox.frag, and that file still exists (and 1 more output of other sources)" in p.stderr
    assert _snapshot(tmp_path / "out") == before


# ---- a file SRC's folder is no include root of another SRC ----

_LK = {"shaders/h.glsl": "vec4 col(){return vec4(0.25);}\n",
       "inc/h.glsl": "vec4 col(){return vec4(0.75);}\n",
       "shaders/fx/blur.frag": "#version 450\n#extension GL_GOOGLE_include_directive : require\n#include <h.glsl>\n"
                               "layout(location=0) out vec4 c;\nvoid main(){c=col();}\n",
       "shaders/top.frag": FRAG}


def _blur(doc: dict, out: Path) -> tuple[str, bytes]:
    [key] = [s["key"] for s in doc["shaders"] if s["source"].endswith("blur.frag")]
    return key, (out / "blur.frag.spv").read_bytes()


@pytest.mark.parametrize("configured", [False, True])
def test_a_file_src_beside_a_folder_src_changes_nothing_of_its_shaders(tmp_path: Path, configured: bool) -> None:
    """The trial's reproduction: shaders/top.frag named beside shaders/fx
    made shaders/ an include root of blur.frag, so <h.glsl> found
    shaders/h.glsl (0.25) instead of -I inc's (0.75, as glslc -I inc)."""
    from support import cli_json

    write(tmp_path, _LK)
    (tmp_path / ".git").mkdir()
    alone = cli_json("shaders/fx", "-I", "inc", "-o", "o1", "--cache-dir", "c1", cwd=tmp_path, check_rc=0)
    if configured:
        (tmp_path / "himalaya-shaderc.toml").write_text('src = ["shaders/top.frag", "shaders/fx"]\n')
        both = cli_json("-I", "inc", "-o", "o2", "--cache-dir", "c2", cwd=tmp_path, check_rc=0)
    else:
        both = cli_json("shaders/top.frag", "shaders/fx", "-I", "inc", "-o", "o2", "--cache-dir", "c2",
                        cwd=tmp_path, check_rc=0)
    assert (tmp_path / "o2/top.frag.spv").exists()
    key1, spv1 = _blur(alone, tmp_path / "o1")
    key2, spv2 = _blur(both, tmp_path / "o2")
    assert spv1 == spv2
    assert key1 == key2
