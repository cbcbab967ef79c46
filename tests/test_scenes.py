"""Scene-pruned builds, define variants, permutations, strip/size."""
from __future__ import annotations

import json
import re
import shutil
import tomllib
from pathlib import Path

from support import SHADERS, cli, cli_json, write

OPKILL = 252
OP_TERMINATE_INVOCATION = 4416
OP_DEMOTE = 5380


def opcodes(spirv: bytes) -> set[int]:
    words = memoryview(spirv).cast("I")
    ops, i = set(), 5
    while i < len(words):
        ops.add(words[i] & 0xFFFF)
        i += max(1, words[i] >> 16)
    return ops


def expected_outputs(toml: Path) -> set[str]:
    """The outputs a scene must produce, read from the TOML by hand with the
    README's naming rule (independent of the library)."""
    data = tomllib.loads(toml.read_text())
    out = set()

    def add(ref: object) -> None:
        if isinstance(ref, str):
            out.add(ref + ".spv")
        else:
            assert isinstance(ref, dict)
            defs = sorted(ref.get("defines", {}).items())
            tag = "".join(f".{k}-{v}" for k, v in defs)
            out.add(ref["path"] + tag + ".spv")

    def resolved(p: dict) -> dict:   # a pipeline's keys over its template chain's (extends)
        while "extends" in p:
            parent = data["templates"][p["extends"]]
            p = {**parent, **{k: v for k, v in p.items() if k != "extends"}}
        return p

    for p in map(resolved, data.get("graphics", [])):
        add(p["vertex"])
        if "fragment" in p:
            add(p["fragment"])
    for p in data.get("compute", []):
        add(p["shader"])
    for p in data.get("ray_tracing", []):
        add(p["raygen"])
        for m in p.get("miss", []):
            add(m)
        for g in p.get("hit_groups", []):
            for v in g.values():
                add(v)
    return out


def built(project: Path, out: str = "build/shaders") -> set[str]:
    root = project / out
    return {p.relative_to(root).as_posix() for p in root.rglob("*.spv")}


def test_scene_builds_exactly_what_the_pipelines_reference(project: Path) -> None:
    toml = project / "shaders" / "pipelines.toml"
    doc = cli_json("--scene", "shaders/pipelines.toml", real=True, cwd=project, check_rc=0)
    want = expected_outputs(toml)
    assert built(project) == want
    manifest = json.loads((project / "build/shaders/manifest.json").read_text())
    assert set(manifest["outputs"]) == want
    assert len(doc["shaders"]) == len(want)
    assert manifest["outputs"]["depth_prepass.frag.ALPHA_MASK-1.spv"]["defines"] == [["ALPHA_MASK", "1"]]


def test_a_smaller_scene_prunes_the_rest(project: Path) -> None:
    cli_json("shaders", cwd=project, check_rc=0)            # a full build first
    small = project / "shaders" / "small.toml"
    small.write_text('[[graphics]]\nname = "masked"\nvertex = "depth_prepass.vert"\n'
                     'fragment = { path = "depth_prepass.frag", defines = { ALPHA_MASK = 1 } }\n'
                     'color_formats = ["a2b10g10r10_unorm_pack32"]\n'
                     '[[compute]]\nname = "gtao"\nshader = "gtao.comp"\n')
    doc = cli_json("--scene", "shaders/small.toml", cwd=project, check_rc=0)
    assert built(project) == {"depth_prepass.vert.spv", "depth_prepass.frag.ALPHA_MASK-1.spv", "gtao.comp.spv"}
    assert built(project) == expected_outputs(small)
    assert len(doc["summary"]["removed"]) > 10   # the outputs the scene does not use are gone


def test_variants_are_distinct_and_correct(project: Path) -> None:
    cli_json("--scene", "shaders/pipelines.toml", cwd=project, check_rc=0)
    out = project / "build/shaders"
    opaque = (out / "depth_prepass.frag.ALPHA_MASK-0.spv").read_bytes()
    masked = (out / "depth_prepass.frag.ALPHA_MASK-1.spv").read_bytes()
    assert opaque != masked
    kills = {OPKILL, OP_TERMINATE_INVOCATION, OP_DEMOTE}
    assert opcodes(masked) & kills and not opcodes(opaque) & kills   # only the masked one discards
    # the opaque variant is the source compiled with no define at all
    plain = project / "plain"
    cli_json("shaders/depth_prepass.frag", "-o", "plain", cwd=project, check_rc=0)
    assert (plain / "depth_prepass.frag.spv").read_bytes() == opaque


def test_permutations_expand_the_product_and_scene_keeps_the_referenced(project: Path) -> None:
    write(project, {"shaders/perm.frag": "#version 450\nlayout(location = 0) out vec4 o;\n"
                    "void main() { o = vec4(float(A), float(B), 0.0, 1.0); }\n"})
    (project / "himalaya-shaderc.toml").write_text(
        'permutations = { "perm.frag" = { A = [0, 1], B = [2, 4] } }\n')
    doc = cli_json("shaders", cwd=project, check_rc=0)
    perms = {s["output"] for s in doc["shaders"] if "perm.frag" in s["output"]}
    assert perms == {f"build/shaders/perm.frag.A-{a}.B-{b}.spv" for a in (0, 1) for b in (2, 4)}
    blobs = {(project / p).read_bytes() for p in perms}
    assert len(blobs) == 4
    scene = project / "shaders" / "perm.toml"
    scene.write_text('[[graphics]]\nname = "p"\nvertex = "fullscreen.vert"\n'
                     'fragment = { path = "perm.frag", defines = { A = 1, B = 4 } }\ncolor_formats = ["r8g8b8a8_unorm"]\n')
    cli_json("--scene", "shaders/perm.toml", cwd=project, check_rc=0)
    assert built(project) == {"fullscreen.vert.spv", "perm.frag.A-1.B-4.spv"}


def test_bad_permutations_config_is_exit_2(project: Path) -> None:
    (project / "himalaya-shaderc.toml").write_text('permutations = { "x.frag" = { A = [] } }\n')
    p = cli("build", "shaders", cwd=project, check_rc=2)
    assert "permutations.'x.frag'.A must be a non-empty array" in p.stderr


def test_unusual_define_values_get_a_hashed_name(project: Path) -> None:
    from himalaya_shaderc.variant import output_tag

    assert output_tag((("A", "1"),)) == ".A-1"
    assert output_tag((("B", None), ("A", "x"))) == ".A-x.B"
    a, b = output_tag((("A", "a.b"),)), output_tag((("A", "a_b"),))
    assert a.startswith(".v-") and a != b          # no collision with the readable form
    assert output_tag((("A", "1" * 200),)).startswith(".v-")


def test_strip_and_size_report_the_bytes_saved(project: Path) -> None:
    base = cli_json("shaders", "--profile", "debug", "-o", "dbg", cwd=project, check_rc=0)
    assert base["summary"]["bytes_saved"] is None
    stripped = cli_json("shaders", "--profile", "debug", "--strip", "--report-size", "-o", "dbg-stripped",
                        cwd=project, check_rc=0)
    assert stripped["summary"]["bytes_saved"] > 0
    assert stripped["summary"]["bytes"] + stripped["summary"]["bytes_saved"] == base["summary"]["bytes"]
    small = cli_json("shaders", "--optimize", "size", "--report-size", cwd=project, check_rc=0)
    assert small["summary"]["bytes_saved"] > 0
    text = cli("build", "shaders", "--optimize", "size", "--report-size", cwd=project, check_rc=0).stderr
    assert re.search(r"\d+ bytes of SPIR-V, \d+ saved \(\d+\.\d %\)", text), text


def test_optimize_size_compiles_each_shader_once(project: Path) -> None:
    """Without --report-size nothing is built a second time for bytes_saved."""
    doc = cli_json("shaders", "--optimize", "size", cwd=project, check_rc=0)
    n = doc["summary"]["compiled"]
    assert n == len(doc["shaders"]) and doc["summary"]["bytes_saved"] is None
    assert len(list((project / "cache").rglob("*.meta"))) == n
    runs = [json.loads(x) for x in (project / "cache/stats.log").read_text().splitlines()]
    assert runs[-1]["misses"] == n, runs[-1]


def test_scene_missing_file_is_exit_2(project: Path) -> None:
    p = cli("build", "--scene", "shaders/nope.toml", cwd=project, check_rc=2)
    assert "no such pipelines file" in p.stderr


def test_bundled_scene_from_repo_root_config_matches_the_full_build(tmp_path: Path) -> None:
    """The repo's own config expands depth_prepass.frag into both ALPHA_MASK
    variants, exactly the two the bundled scene uses."""
    shutil.copytree(SHADERS, tmp_path / "shaders")
    shutil.copy(SHADERS.parent / "pyproject.toml", tmp_path / "pyproject.toml")
    cli_json("shaders", cwd=tmp_path, check_rc=0)
    assert built(tmp_path) == expected_outputs(tmp_path / "shaders" / "pipelines.toml") | {
        p.relative_to(SHADERS).as_posix() + ".spv" for p in SHADERS.rglob("*")
        if p.suffix in (".vert", ".frag", ".comp", ".rgen", ".rmiss", ".rchit", ".rahit") and p.name != "depth_prepass.frag"}


def test_a_failing_variant_is_named_in_the_text_diagnostics(tmp_path: Path) -> None:
    """One variant of a permutation fails: its error says which defines it
    was built with, as one line after the diagnostics."""
    write(tmp_path, {"himalaya-shaderc.toml": 'permutations = { "bloom.comp" = { QUALITY = [1, 2], FAST = [true, false] } }\n',
                     "shaders/bloom.comp": "#version 450\nlayout(local_size_x = 1) in;\n"
                                           "layout(set = 0, binding = 0) buffer B { int v[]; } b;\n"
                                           "void main() {\n#if QUALITY == 2 && FAST\n  b.v[0] = nope;\n#endif\n}\n"})
    p = cli("build", cwd=tmp_path, check_rc=1)
    lines = p.stderr.splitlines()
    assert lines[0].startswith("shaders/bloom.comp:6: error: 'nope'"), p.stderr
    j = lines.index("  in the variant FAST=1 QUALITY=2 of shaders/bloom.comp")      # after its diagnostics
    assert all(x.startswith(("shaders/bloom.comp:6: error:", "      b.v[0]")) for x in lines[:j]), p.stderr
    assert lines[j + 1].startswith("3 compiled"), p.stderr
    assert p.stderr.count("in the variant") == 1, p.stderr
    assert "1 failed" in p.stderr
