"""Several results per source key: a header flipped between two versions
(a branch switch, a bisect) is served from the cache both ways."""
from __future__ import annotations

import json
import shutil

from support import cli, cli_json, write

FRAG = "#version 450\n#include \"common.glsl\"\nlayout(location = 0) out vec4 o;\nvoid main() {{ o = vec4({e}); }}\n"


def tree(root):
    return write(root, {"shaders/common.glsl": "float f() { return 1.0; }\n",
                        **{f"shaders/s{i}.frag": FRAG.format(e=f"f() * {i}.0") for i in range(3)},
                        "shaders/alone.frag": "#version 450\nlayout(location = 0) out vec4 o;\n"
                                              "void main() { o = vec4(0.5); }\n"})


def summary(root):
    return cli_json(cwd=root, check_rc=0)["summary"]


def test_header_restored_with_cp_p_is_a_cache_hit(tmp_path):
    tree(tmp_path)
    shutil.copy2(tmp_path / "shaders/common.glsl", tmp_path / "saved.glsl")
    assert summary(tmp_path)["compiled"] == 4
    (tmp_path / "shaders/common.glsl").write_text("float f() { return 2.0; }\n")
    assert summary(tmp_path)["compiled"] == 3
    first = {p.name: p.read_bytes() for p in (tmp_path / "build/shaders").glob("*.spv")}
    shutil.copy2(tmp_path / "saved.glsl", tmp_path / "shaders/common.glsl")      # cp -p
    s = summary(tmp_path)
    assert (s["compiled"], s["cached"]) == (0, 4), s
    (tmp_path / "shaders/common.glsl").write_text("float f() { return 2.0; }\n")   # and back again
    s = summary(tmp_path)
    assert (s["compiled"], s["cached"]) == (0, 4), s
    assert {p.name: p.read_bytes() for p in (tmp_path / "build/shaders").glob("*.spv")} == first


def test_slots_are_bounded_and_verify_keeps_them(tmp_path):
    from himalaya_shaderc.cache.layout import SLOTS

    tree(tmp_path)
    for v in range(SLOTS + 3):
        (tmp_path / "shaders/common.glsl").write_text(f"float f() {{ return {v}.0; }}\n")
        summary(tmp_path)
    metas = sorted((tmp_path / "cache").rglob("*.meta"))
    assert len(metas) == 3 * SLOTS + 1, [m.name for m in metas]
    p = cli("cache", "verify", "--json", real=True, cwd=tmp_path, check_rc=0)
    assert json.loads(p.stdout)["removed"] == 0, p.stdout
    # the oldest kept version is still a hit, the one before it is not
    (tmp_path / "shaders/common.glsl").write_text(f"float f() {{ return {3}.0; }}\n")
    assert summary(tmp_path)["compiled"] == 0
    (tmp_path / "shaders/common.glsl").write_text(f"float f() {{ return {2}.0; }}\n")
    assert summary(tmp_path)["compiled"] == 3


def test_two_branches_on_one_remote_both_hit(tmp_path):
    """Two CI branches with different versions of a header share one remote;
    a fresh machine of either branch compiles nothing."""
    remote = f"file://{tmp_path / 'remote'}"
    (tmp_path / "remote").mkdir()
    for branch, value in (("a", "1.0"), ("b", "2.0")):
        tree(tmp_path / branch)
        (tmp_path / branch / "shaders/common.glsl").write_text(f"float f() {{ return {value}; }}\n")
        s = cli_json("--remote", remote, cwd=tmp_path / branch, check_rc=0)["summary"]
        assert s["compiled"] == (4 if branch == "a" else 3), s
    for branch, value in (("a", "1.0"), ("b", "2.0")):
        fresh = tree(tmp_path / f"fresh-{branch}")
        (fresh / "shaders/common.glsl").write_text(f"float f() {{ return {value}; }}\n")
        s = cli_json("--remote", remote, cwd=fresh, check_rc=0)["summary"]
        assert (s["compiled"], s["cached"]) == (0, 4), (branch, s)


def test_a_miss_asks_the_remote_once(tmp_path, monkeypatch):
    """Storing a result merges it with what the lookup fetched: one get per
    miss, not a second one before the put."""
    from himalaya_shaderc.builder.runner import BuildSettings, run_build
    from himalaya_shaderc.cache.remote.file_backend import FileStorage
    from himalaya_shaderc.compile.types import CompileOptions

    tree(tmp_path)
    (tmp_path / "remote").mkdir()
    gets: list[str] = []
    real_get = FileStorage.get
    monkeypatch.setattr(FileStorage, "get", lambda self, key, **kw: gets.append(key) or real_get(self, key, **kw))
    src = (tmp_path / "shaders").resolve()
    settings = BuildSettings(sources=[src], out_dir=tmp_path / "out", cache_dir=tmp_path / "cache",
                             options=CompileOptions(include_roots=(src,), project_dir=tmp_path.resolve()), jobs=1,
                             remote=f"file://{tmp_path / 'remote'}")
    r = run_build(settings)
    assert r.count("compiled") == 4 and len(gets) == 4 and len(set(gets)) == 4
