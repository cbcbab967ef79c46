"""What a new user's trial of the build found: --check and the tree depfile,
silent skips, paths in messages, counts in the summary, sizes (real CLI)."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from support import SHADERS, cli, write


@pytest.fixture
def proj(tmp_path: Path) -> Path:
    shutil.copytree(SHADERS, tmp_path / "P")
    return tmp_path


# ---- --check notices a missing or stale OUT/manifest.json.d ----

def test_check_notices_a_missing_tree_depfile(proj: Path) -> None:
    cli("build", "P", "-o", "od", "--depfile", "-q", cwd=proj, check_rc=0)
    assert json.loads(cli("build", "P", "-o", "od", "--depfile", "--check", "--json", cwd=proj,
                          check_rc=0).stdout)["summary"]["would_change"] == []
    (proj / "od/manifest.json.d").unlink()
    p = cli("build", "P", "-o", "od", "--depfile", "--check", "--json", real=True, cwd=proj, check_rc=1)
    assert json.loads(p.stdout)["summary"]["would_change"] == ["manifest.json.d"]
    assert not (proj / "od/manifest.json.d").exists()       # --check writes nothing


def test_check_notices_a_stale_tree_depfile(proj: Path) -> None:
    cli("build", "P", "-o", "od", "--depfile", "-q", cwd=proj, check_rc=0)
    d = proj / "od/manifest.json.d"
    d.write_text(d.read_text().replace("P/forward.frag", "P/old.frag"))
    p = cli("build", "P", "-o", "od", "--depfile", "--check", "--json", cwd=proj, check_rc=1)
    assert json.loads(p.stdout)["summary"]["would_change"] == ["manifest.json.d"]
    assert "P/old.frag" in d.read_text()


# ---- nothing named like a shader is skipped without a word ----

def test_a_broken_symlink_and_a_folder_named_like_shaders_are_warned_of(tmp_path: Path) -> None:
    write(tmp_path, {"s/ok.frag": "#version 450\nvoid main() {}\n", "s/dir.frag/inner.comp":
                     "#version 450\nlayout(local_size_x = 1) in;\nvoid main() {}\n"})
    (tmp_path / "s/broken.frag").symlink_to("nowhere.frag")
    p = cli("build", "s", "-o", "o", cwd=tmp_path, check_rc=0)
    assert "warning: s/broken.frag: a symlink to nowhere.frag, which does not exist; not built" in p.stderr
    assert "warning: s/dir.frag: a folder named like a shader; searched for shaders, not built" in p.stderr
    assert "2 compiled" in p.stderr       # ok.frag and dir.frag/inner.comp
    j = json.loads(cli("build", "s", "-o", "o", "--json", cwd=tmp_path, check_rc=0).stdout)
    assert sorted(j["summary"]["warnings"]) == [
        "s/broken.frag: a symlink to nowhere.frag, which does not exist; not built",
        "s/dir.frag: a folder named like a shader; searched for shaders, not built"]


# ---- the summary counts every warning it printed ----

WARN_COMP = "#version 460\n#extension GL_EXT_nonexistent : warn\nlayout(local_size_x = 1) in;\nvoid main() {}\n"


def test_the_summary_counts_the_tool_warnings_it_printed(tmp_path: Path) -> None:
    write(tmp_path, {"s/w.comp": WARN_COMP})
    (tmp_path / "emptydir").mkdir()
    p = cli("build", "emptydir", "s", "-o", "o", cwd=tmp_path, check_rc=0)
    assert p.stderr.count("warning: ") == 2, p.stderr
    assert "warning: emptydir: no shaders found" in p.stderr
    assert "1 compiled, 0 cached, 0 failed, 2 warnings in " in p.stderr
    s = json.loads(cli("build", "emptydir", "s", "-o", "o", "--json", cwd=tmp_path, check_rc=0).stdout)["summary"]
    assert (len(s["warnings"]), s["shader_warnings"]) == (1, 1)
    (tmp_path / "s/w.comp").write_text(WARN_COMP.replace("#extension GL_EXT_nonexistent : warn\n", ""))
    p = cli("build", "emptydir", "s", "-o", "o", cwd=tmp_path, check_rc=0)
    assert "1 compiled, 0 cached, 0 failed, 1 warning in " in p.stderr


# ---- outputs in text messages as the user would type them ----

def test_would_change_and_removed_name_outputs_as_typed(proj: Path) -> None:
    cli("build", "P", "-o", "o2", "--depfile", cwd=proj, check_rc=0)
    (proj / "P/rt/miss.rmiss").unlink()
    (proj / "P/forward.frag").write_text((proj / "P/forward.frag").read_text() + "\n// edited\n")
    p = cli("build", "P", "-o", "o2", "--depfile", "--check", cwd=proj, check_rc=1)
    assert "would remove: o2/rt/miss.rmiss.spv\n" in p.stderr
    assert "would change: o2/manifest.json\n" in p.stderr
    assert " 1 would be removed, " in p.stderr.splitlines()[-1]
    doc = json.loads(cli("build", "P", "-o", "o2", "--depfile", "--check", "--json", cwd=proj, check_rc=1).stdout)
    assert doc["summary"]["removed"] == ["rt/miss.rmiss.spv"]      # --json: relative to OUT, as the manifest
    assert "manifest.json" in doc["summary"]["would_change"]
    p = cli("build", "P", "-o", "o2", "-v", cwd=proj, check_rc=0)
    assert "removed   o2/rt/miss.rmiss.spv\n" in p.stderr
    assert " 1 removed, " in p.stderr.splitlines()[-1]
    p = cli("build", "P", "-o", "o2", cwd=proj, check_rc=0)
    assert " removed" not in p.stderr.splitlines()[-1]


# ---- paths in messages as the user would type them ----

OK_COMP = "#version 460\nlayout(local_size_x = 1) in;\nvoid main() {}\n"


@pytest.mark.parametrize("files,expected", [
    ({"himalaya-shaderc.toml": 'profil = "debug"\n'},
     "error: himalaya-shaderc.toml:1: unknown key 'profil'; did you mean 'profile'?\n"),
    ({"pyproject.toml": '[project]\nname = "x"\n\n[tool.himalaya_shaderc]\nprofile = "debug"\n'},
     "error: pyproject.toml:4: unknown table [tool.himalaya_shaderc]; did you mean [tool.himalaya-shaderc]?\n"),
    ({"pyproject.toml": '[tool.himalaya-shaderc]\nprofile = "debug"\n', "himalaya-shaderc.toml": 'profile = "release"\n'},
     "error: both himalaya-shaderc.toml and the [tool.himalaya-shaderc] table of pyproject.toml configure "
     "himalaya-shaderc\n"),
    ({"pyproject.toml": '[tool.himalaya-shaderc]\nprofile = "debug"\n\n[tool.himalaya-shaderc.file]\n"a.comp" = 1\n'},
     "error: pyproject.toml:4: unknown key 'file'; did you mean 'files'?\n"),
])
def test_config_errors_name_the_file_as_typed(tmp_path: Path, files: dict[str, str], expected: str) -> None:
    write(tmp_path, {"shaders/a.comp": OK_COMP, **files})
    p = cli("build", cwd=tmp_path, check_rc=2)
    assert p.stderr.startswith(expected), p.stderr
    assert str(tmp_path) not in p.stderr + p.stdout
    doc = json.loads(cli("build", "--json", cwd=tmp_path, check_rc=2).stdout)
    assert doc["error"].split("\n")[0] == expected.removeprefix("error: ").rstrip("\n")


def test_include_errors_name_folders_as_typed(tmp_path: Path) -> None:
    write(tmp_path, {"s/a.frag": '#version 450\n#include "nosuch.glsl"\nvoid main() {}\n',
                     "s/b.frag": '#version 450\n#include "../outside.glsl"\nvoid main() {}\n',
                     "outside.glsl": "float f() { return 1.0; }\n"})
    for _ in range(2):          # compiled, then the failures replayed from the cache
        p = cli("build", "s", "-o", "o", cwd=tmp_path, check_rc=1)
        assert ('s/a.frag:2: error: cannot find include "nosuch.glsl" ("..."; looked in s); fix the name or add '
                'the folder with -I\n') in p.stderr
        assert ('s/b.frag:2: error: include "../outside.glsl" resolves to outside.glsl, outside the include roots '
                '(s); move the file under a root, or add its folder with -I .\n') in p.stderr
        assert str(tmp_path) not in p.stderr
    doc = json.loads(cli("build", "s", "-o", "o", "--json", cwd=tmp_path, check_rc=1).stdout)
    assert str(tmp_path) not in json.dumps(doc)
    # from another folder, the same cached failure names the paths from there
    (tmp_path / "sub").mkdir()
    p = cli("build", "../s", "-o", "../o", "--cache-dir", "../cache", cwd=tmp_path / "sub", check_rc=1)
    assert f"looked in {tmp_path}/s)" in p.stderr


def test_watch_banner_names_the_folder_as_typed(tmp_path: Path) -> None:
    import os
    import subprocess
    import sys

    write(tmp_path, {"P/a.comp": OK_COMP})
    env = dict(os.environ, NO_COLOR="1")
    p = subprocess.Popen([sys.executable, "-m", "himalaya_shaderc", "watch", "P", "-o", "o"], cwd=tmp_path, env=env,
                         stderr=subprocess.PIPE, text=True)
    try:
        banner = next(line for line in p.stderr if line.startswith("watching "))
    finally:
        p.terminate()
        p.wait(timeout=10)
    assert banner == "watching P (Ctrl-C stops)\n"


# ---- pipelines: --junit errors once, and -q is nothing on success ----

def test_junit_naming_a_folder_is_one_error(proj: Path) -> None:
    (proj / "reports").mkdir()
    p = cli("pipelines", "P/pipelines.toml", "--junit", "reports", cwd=proj, check_rc=2)
    assert p.stderr.count("error:") == 1, p.stderr
    assert p.stderr.startswith("error: --junit reports: is a folder\n"), p.stderr


def test_junit_under_a_file_names_the_file(proj: Path) -> None:
    p = cli("pipelines", "P/pipelines.toml", "--junit", "P/forward.frag/x.xml", cwd=proj, check_rc=2)
    assert p.stderr.count("error:") == 1, p.stderr
    assert p.stderr.startswith("error: --junit P/forward.frag/x.xml: P/forward.frag is a file, not a folder\n"), p.stderr
    assert not (proj / "cache").exists()        # refused before any work


def test_pipelines_quiet_prints_nothing_on_success(proj: Path) -> None:
    p = cli("pipelines", "P/pipelines.toml", "-q", cwd=proj, check_rc=0)
    assert p.stderr == "" and p.stdout == ""
    p = cli("pipelines", "P/pipelines.toml", cwd=proj, check_rc=0)      # without -q: the table and the summary
    assert "skipped" in p.stderr and " cached" in p.stderr.splitlines()[-1]
    write(proj, {"P/skybox.frag": "#version 460\nvoid main() { nope; }\n"})
    p = cli("pipelines", "P/pipelines.toml", "-q", cwd=proj, check_rc=1)
    lines = p.stderr.splitlines()
    assert any(" failed " in line for line in lines) and " failed" in lines[-1], p.stderr
    assert not any(" skipped " in line for line in lines[:-1]) and not any(" cached " in x for x in lines[:-1])


# ---- sizes: exactly the README's form ----

@pytest.mark.parametrize("size", ["200KB", "200KiB", "1.5M", " 2G", "2 G", "2g", "-1K", "K", ""])
def test_a_size_the_readme_does_not_document_is_refused(tmp_path: Path, size: str) -> None:
    p = cli("cache", "trim", "--max-size", size, cwd=tmp_path, check_rc=2)
    assert p.stderr.startswith(f"error: bad size '{size}': use a whole number of bytes, or one with a K, M, G or T "
                               "suffix (powers of 1024), e.g. 200K or 2G\n"), p.stderr
    write(tmp_path, {"shaders/a.comp": OK_COMP, "himalaya-shaderc.toml": f'profile = "debug"\nmax_size = "{size}"\n'})
    p = cli("build", cwd=tmp_path, check_rc=2)
    assert p.stderr.startswith(f"error: himalaya-shaderc.toml:2: 'max_size': bad size '{size}': use a whole number"), \
        p.stderr
    assert not (tmp_path / "build").exists()


@pytest.mark.parametrize("size,limit", [("0", 0), ("4096", 4096), ("200K", 200 << 10), ("3M", 3 << 20), ("2G", 2 << 30),
                                        ("1T", 1 << 40)])
def test_the_readme_sizes_are_taken(size: str, limit: int) -> None:
    from himalaya_shaderc.config import parse_size

    assert parse_size(size) == limit


def test_trim_takes_a_plain_byte_count_and_a_suffix(tmp_path: Path) -> None:
    write(tmp_path, {"shaders/a.comp": OK_COMP})
    cli("build", "-q", cwd=tmp_path, check_rc=0)
    assert json.loads(cli("cache", "trim", "--max-size", "1T", "--json", cwd=tmp_path, check_rc=0).stdout)["removed"] == 0
    doc = json.loads(cli("cache", "trim", "--max-size", "0", "--json", cwd=tmp_path, check_rc=0).stdout)
    assert doc["removed"] > 0 and doc["size"] == 0


# ---- cache messages ----

def test_the_eviction_warning_names_the_folder_once_and_sizes_in_units(tmp_path: Path) -> None:
    import re

    write(tmp_path, {f"shaders/s{i}.comp": OK_COMP.replace("main() {}", f"main() {{ float x{i} = 1.0; }}")
                     for i in range(4)} | {"himalaya-shaderc.toml": 'max_size = "1K"\n'})
    p = cli("build", cwd=tmp_path, check_rc=0)
    w = [line for line in p.stderr.splitlines() if "max_size" in line]
    assert len(w) == 1 and re.fullmatch(r"warning: cache: the cache held \d+\.\d KiB, over max_size 1\.0 KiB; "
                                        r"evicted \d+ least recently used entr(y|ies)", w[0]), p.stderr


def test_cache_stats_counts_records_in_good_english(tmp_path: Path) -> None:
    write(tmp_path, {"shaders/a.comp": OK_COMP})
    cli("build", "-q", cwd=tmp_path, check_rc=0)         # one record: the build index
    line = next(x for x in cli("cache", "stats", cwd=tmp_path, check_rc=0).stdout.splitlines()
                if x.startswith("entries:"))
    assert line == "entries:   1 (plus 1 record of build indexes, pipeline verdicts and reflection)", line
    cli("build", "-q", "-o", "o2", cwd=tmp_path, check_rc=0)   # a second build index
    line = next(x for x in cli("cache", "stats", cwd=tmp_path, check_rc=0).stdout.splitlines()
                if x.startswith("entries:"))
    assert line == "entries:   1 (plus 2 records of build indexes, pipeline verdicts and reflection)", line


# ---- -v lists every shader, failed ones too; a missing #version says what to add ----

def test_verbose_lists_failed_shaders_too(tmp_path: Path) -> None:
    write(tmp_path, {"s/ok.comp": OK_COMP, "s/bad.comp": OK_COMP.replace("{}", "{ x = 1; }")})
    p = cli("build", "s", "-o", "o", "-v", cwd=tmp_path, check_rc=1)
    lines = p.stderr.splitlines()
    assert "failed    s/bad.comp" in lines and any(line.startswith("compiled  s/ok.comp (") for line in lines)


def test_a_shader_without_version_is_told_to_add_one(tmp_path: Path) -> None:
    write(tmp_path, {"s/nover.frag": "void main() {}\n"})
    p = cli("build", "s", "-o", "o", cwd=tmp_path, check_rc=1)
    assert ("s/nover.frag:1: error: no #version line: GLSL for Vulkan needs one as the first line, "
            "such as #version 460\n") in p.stderr
    assert "ES shaders" not in p.stderr


# ---- a SRC outside the project, with no config: its absolute path would enter keys ----

def test_a_src_outside_the_working_folder_project_is_a_warning(tmp_path: Path) -> None:
    write(tmp_path, {"elsewhere/s/ok.comp": OK_COMP})
    (tmp_path / "work").mkdir()
    src = str(tmp_path / "elsewhere/s")
    p = cli("build", src, "-o", "o", cwd=tmp_path / "work", check_rc=0)
    assert (f"warning: {src} lies outside the project . (the working folder), so its absolute "
            "path enters cache keys and the manifest; pass --project-dir with a folder that holds both") in p.stderr
    p = cli("build", src, "-o", "o", "--project-dir", "..", cwd=tmp_path / "work", check_rc=0)
    assert "warning:" not in p.stderr and " 0 warnings in " in p.stderr, p.stderr
    manifest = json.loads((tmp_path / "work/o/manifest.json").read_text())
    assert [e["source"] for e in manifest["outputs"].values()] == ["elsewhere/s/ok.comp"]
