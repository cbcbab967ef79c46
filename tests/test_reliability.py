"""Reliability under load, faults and bad input: the CI-sized campaigns
(tests/campaigns.py; bench/reliability.py runs them at full size), extreme
shader trees, resource faults and security."""
from __future__ import annotations

import json
import os
import resource
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import campaigns
from support import cli, cli_json, write
from faults import command as fault_command

from himalaya_shaderc.builder.workers import FORK_AT
from himalaya_shaderc.cache.files import temp_path
from himalaya_shaderc.faults import FaultPlan


# CI-sized trees: FORK_AT + 8 shaders, so a cold build on -j 2 still forks its
# workers when a racing build has stored a few entries first
CI_SHADERS = FORK_AT + 8


@pytest.mark.slow
def test_concurrent_builds_into_one_cache_and_output(tmp_path: Path) -> None:
    # two builds on forked workers and two on threads race on the same entries,
    # outputs and folders; bench/reliability.py runs 8 processes, 20 rounds
    r = campaigns.concurrency(tmp_path / "p", procs=4, rounds=2, shaders=CI_SHADERS)
    assert r["failures"] == [] and r["processes"] == 4 and r["shaders"] == CI_SHADERS


@pytest.mark.slow
def test_two_header_states_share_one_cache(tmp_path: Path) -> None:
    r = campaigns.shared_cache(tmp_path / "p", procs=4, rounds=3, shaders=CI_SHADERS)
    assert r["failures"] == [] and r["torn_rounds"] == 0


def test_kill_9_at_random_moments_and_mid_write(tmp_path: Path) -> None:
    r = campaigns.crashes(tmp_path / "p", trials=6, shaders=CI_SHADERS)
    assert r["failures"] == [] and r["kinds"] == {"timed": 3, "in-write": 3}


def test_every_corruption_is_detected_counted_and_rebuilt(tmp_path: Path) -> None:
    r = campaigns.corruption(tmp_path / "p", rounds=1, per_round=7)
    assert r["failures"] == [] and r["detected"] == r["trials"] == 7


@pytest.mark.slow
def test_killed_writer_debris_is_cleaned_later(tmp_path: Path) -> None:
    campaigns.make_tree(tmp_path, shaders=6)
    p = subprocess.run(fault_command(FaultPlan(kill_at_write=15), "himalaya_shaderc", "build", "src", "-q", "-j", "1"),  # an output write
                       cwd=tmp_path, capture_output=True)
    assert p.returncode == 1       # the writer killed is the compile worker: its shader fails, the build goes on
    debris = list((tmp_path / "build").rglob(".*.tmp")) + list((tmp_path / "cache").rglob(".*.tmp"))
    assert debris
    old = 10 ** 9
    for d in debris:
        os.utime(d, (old, old))
    (tmp_path / "src/a/s0.frag").write_text((tmp_path / "src/a/s0.frag").read_text().replace("0.0, 1.0", "0.5, 1.0"))
    cli_json("src", cwd=tmp_path, check_rc=0)
    assert not list((tmp_path / "build").rglob(".*.tmp"))
    # a killed cache writer's debris too (an old temp file beside an entry): verify removes and counts it
    key_dir = next(d for d in (tmp_path / "cache").iterdir() if len(d.name) == 2)
    temp_path(key_dir / f"{key_dir.name}00.meta", "a1b2c3d4e5f6").write_bytes(b'{"format"')
    cache_debris = list((tmp_path / "cache").rglob(".*.tmp"))
    for d in cache_debris:
        os.utime(d, (old, old))
    got = json.loads(cli("cache", "verify", "--json", cwd=tmp_path).stdout)
    assert not list((tmp_path / "cache").rglob(".*.tmp"))
    assert got["reasons"].get("leftover temp file", 0) == len(cache_debris) >= 1


# ---------------------------------------------------------------- extreme trees

def test_include_depth_1000_is_a_clear_error(tmp_path: Path) -> None:
    files = {f"src/h{i}.glsl": f'#include "h{i + 1}.glsl"\n' for i in range(1000)}
    files["src/h1000.glsl"] = "float deepest() { return 1.0; }\n"
    files["src/deep.frag"] = '#version 450\n#include "h0.glsl"\nvoid main() {}\n'
    write(tmp_path, files)
    doc = cli_json("src", cwd=tmp_path, check_rc=1)
    msg = doc["shaders"][0]["diagnostics"][0]["message"]
    assert "depth" in msg and "64" in msg


@pytest.mark.slow
def test_a_1_mb_shader(tmp_path: Path) -> None:
    # 1 MB goes through the same read, include and compile paths as 10 MB;
    # the extra size only measures glslang
    body = "".join(f"const float c{i} = {i}.0; // {'x' * 60}\n" for i in range(12_000))
    assert len(body) > 1_000_000
    write(tmp_path, {"src/big.frag": "#version 450\n" + body + "layout(location = 0) out vec4 o;\n"
                                      "void main() { o = vec4(c11999); }\n"})
    doc = cli_json("src", cwd=tmp_path)
    assert doc["summary"]["failed"] + doc["summary"]["compiled"] == 1
    assert doc["summary"]["compiled"] == 1, doc["shaders"][0]["diagnostics"]


def test_binary_file_bom_crlf_and_mixed_line_endings(tmp_path: Path) -> None:
    write(tmp_path, {"src/bin.frag": bytes(range(256)) * 8,
                     "src/bom.frag": b"\xef\xbb\xbf#version 450\nvoid main() {}\n",
                     "src/crlf.frag": b"#version 450\r\nvoid main() {\r\n}\r\n",
                     "src/mixed.frag": b"#version 450\r\n\nvoid main()\r{\n  int x = ;\r\n}\n"})
    doc = cli_json("src", cwd=tmp_path, check_rc=1)
    s = {Path(x["source"]).name: x for x in doc["shaders"]}
    assert s["bom.frag"]["status"] == "compiled" and s["crlf.frag"]["status"] == "compiled"
    assert s["bin.frag"]["status"] == "failed" and "UTF-8" in s["bin.frag"]["diagnostics"][0]["message"]
    bad = s["mixed.frag"]["diagnostics"][0]
    assert s["mixed.frag"]["status"] == "failed" and bad["line"] in (4, 5)


def test_spaces_and_non_ascii_in_paths(tmp_path: Path) -> None:
    write(tmp_path, {"my src/ünï côde/lïb h.glsl": "float f() { return 1.0; }\n",
                     "my src/ünï côde/shä dér.frag": '#version 450\n#include "lïb h.glsl"\n'
                                                      "layout(location = 0) out vec4 o;\nvoid main() { o = vec4(f()); }\n"})
    doc = cli_json("my src", "--depfile", cwd=tmp_path, check_rc=0)
    assert doc["summary"]["compiled"] == 1
    dep = next((tmp_path / "build").rglob("*.d")).read_text()
    assert "lïb\\ h.glsl" in dep


def test_symlink_loops_in_the_tree(tmp_path: Path) -> None:
    write(tmp_path, {"src/a.frag": '#version 450\n#include "loop/loop/loop/x.glsl"\nvoid main() {}\n',
                     "src/b.frag": "#version 450\nvoid main() {}\n"})
    os.symlink(".", tmp_path / "src" / "loop")
    os.symlink("self", tmp_path / "src" / "self")             # a dangling self-loop
    doc = cli_json("src", cwd=tmp_path, check_rc=1)
    s = {Path(x["source"]).name: x for x in doc["shaders"]}
    assert set(s) == {"a.frag", "b.frag"}
    assert s["b.frag"]["status"] == "compiled" and s["a.frag"]["status"] == "failed"


# ---------------------------------------------------------------- resource faults

def test_disk_full_is_a_clear_error_and_earlier_outputs_stay(tmp_path: Path) -> None:
    campaigns.make_tree(tmp_path, shaders=12)
    cli_json("src", cwd=tmp_path, check_rc=0)
    before = campaigns.outputs(tmp_path)
    for f in (tmp_path / "src").rglob("*.frag"):
        f.write_text(f.read_text().replace("0.0, 1.0", "0.25, 1.0"))

    def small_disk() -> None:   # RLIMIT_FSIZE: writes past 600 bytes fail with EFBIG
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (600, 600))

    e = dict(os.environ, NO_COLOR="1")
    p = subprocess.run([sys.executable, "-m", "himalaya_shaderc", "build", "src", "--json"], cwd=tmp_path, env=e,
                       capture_output=True, text=True, preexec_fn=small_disk)
    assert p.returncode in (1, 2) and "Traceback" not in p.stderr
    doc = json.loads(p.stdout)
    text = json.dumps(doc)
    assert "File too large" in text
    after = campaigns.outputs(tmp_path)
    for rel, data in after.items():                   # every output is either the old or the new, never torn
        assert data == before[rel] or data[:4] == b"\x03\x02\x23\x07"
    assert set(after) == set(before)
    assert not list((tmp_path / "build").rglob(".*.tmp"))


def test_read_only_cache_still_builds_and_warns(tmp_path: Path) -> None:
    campaigns.make_tree(tmp_path, shaders=4)
    (tmp_path / "cache").write_text("a file where the cache folder should be")   # as root, modes do not stop writes
    doc = cli_json("src", cwd=tmp_path, check_rc=0)
    assert doc["summary"]["compiled"] == 4 and any("cache" in w for w in doc["summary"]["warnings"])


def test_missing_compiler_is_exit_2_with_what_to_install(tmp_path: Path) -> None:
    campaigns.make_tree(tmp_path, shaders=2)
    p = cli("build", "src", "--engine", "glslangValidator", cwd=tmp_path, check_rc=2,
            env={"HIMALAYA_SHADERC_GLSLANG_VALIDATOR": "/nonexistent/glslangValidator"})
    assert "glslangValidator" in p.stderr and ("install" in p.stderr or "apt-get" in p.stderr)


# ---------------------------------------------------------------- security

def test_hostile_manifest_cannot_delete_outside_the_output(tmp_path: Path) -> None:
    campaigns.make_tree(tmp_path, shaders=2)
    cli_json("src", cwd=tmp_path, check_rc=0)
    victim = tmp_path / "victim.txt"
    victim.write_text("keep me")
    m = tmp_path / "build/shaders/manifest.json"
    doc = json.loads(m.read_text())
    doc["outputs"]["../../victim.txt"] = {"source": "x", "stage": "frag", "xxh3": "0", "size": 1}
    doc["outputs"][str(victim)] = {"source": "x", "stage": "frag", "xxh3": "0", "size": 1}
    m.write_text(json.dumps(doc))
    cli_json("src", cwd=tmp_path, check_rc=0)
    assert victim.read_text() == "keep me"


def test_values_never_run_commands(tmp_path: Path) -> None:
    pwned = tmp_path / "pwned"
    campaigns.make_tree(tmp_path, shaders=2)
    (tmp_path / "himalaya-shaderc.toml").write_text(
        f'define = ["X=$(touch {pwned})", "Y=`touch {pwned}`"]\nout = "out;touch {pwned}"\n')
    cli("build", "src", cwd=tmp_path)
    write(tmp_path, {"src/p.toml": f'[[compute]]\nname = "$(touch {pwned})"\nshader = "$(touch {pwned}).comp"\n'})
    cli("pipelines", "src/p.toml", cwd=tmp_path)
    assert not pwned.exists()


HOSTILE = ["sp ace.glsl", "dollar$x.glsl", "hash#x.glsl", "colon:x.glsl", "per%cent.glsl", "ünï côdé.glsl",
           "eq=x,y+z@w!.glsl", "br{a}ce(s)~.glsl", "two  spaces.glsl"]


@pytest.mark.parametrize("tool", ["ninja", "make"])
def test_depfile_escaping_against_ninja_and_make(tmp_path: Path, tool: str) -> None:
    """Hostile (but representable) names: ninja's parsed deps and make's
    notion of out-of-date both name exactly the real files."""
    files = {f"src/{n}": f"float f{i}() {{ return {i}.0; }}\n" for i, n in enumerate(HOSTILE)}
    files["src/all.frag"] = "#version 450\n" + "".join(f'#include "{n}"\n' for n in HOSTILE) + "void main() {}\n"
    write(tmp_path, files)
    doc = cli_json("src", "--depfile", cwd=tmp_path, check_rc=0)
    assert doc["summary"]["compiled"] == 1 and not doc["shaders"][0]["diagnostics"]
    d = tmp_path / "build/shaders/all.frag.spv.d"
    want = {"src/all.frag", *(f"src/{n}" for n in HOSTILE)}
    if tool == "ninja":
        shutil.copy(d, tmp_path / "dep.keep")
        (tmp_path / "build.ninja").write_text(
            "rule cp\n  command = cp dep.keep $out.d && touch $out\n  depfile = $out.d\n  deps = gcc\n"
            "build build/shaders/all.frag.spv: cp src/all.frag\n")
        p = subprocess.run(["ninja"], cwd=tmp_path, capture_output=True, text=True)
        assert p.returncode == 0, p.stdout + p.stderr
        deps = subprocess.run(["ninja", "-t", "deps"], cwd=tmp_path, capture_output=True, text=True).stdout
        got = {line.strip() for line in deps.splitlines()[1:] if line.strip()}
        assert got == want, (sorted(got ^ want), d.read_text())
        assert "no work to do" in subprocess.run(["ninja"], cwd=tmp_path, capture_output=True, text=True).stdout
    else:
        target = tmp_path / "build/shaders/all.frag.spv"
        (tmp_path / "Makefile").write_text("include build/shaders/all.frag.spv.d\n"
                                           "build/shaders/all.frag.spv:\n\t@true\n")
        t = int(time.time()) - 10_000      # in the past: make warns about clock skew otherwise
        for f in (tmp_path / "src").iterdir():
            os.utime(f, (t - 100, t - 100))
        os.utime(target, (t, t))
        q = lambda: subprocess.run(["make", "-q", "build/shaders/all.frag.spv"], cwd=tmp_path,  # noqa: E731
                                   capture_output=True, text=True)
        assert q().returncode == 0, q().stderr           # every name parses to an existing file, up to date
        for n in HOSTILE:                                 # and each one is the real file: touching it dirties
            os.utime(tmp_path / "src" / n, (t + 10, t + 10))
            assert q().returncode == 1, n
            os.utime(tmp_path / "src" / n, (t - 100, t - 100))


@pytest.mark.parametrize("name", ["star*x.glsl", "brack[e]t.glsl", "back\\slash.glsl", "quote'x.glsl",
                                  "semi;x.glsl", "amp&x.glsl", "tab\tx.glsl", "q?x.glsl"])
def test_depfile_refuses_names_make_and_ninja_cannot_both_read(tmp_path: Path, name: str) -> None:
    if "\\" in name:
        # an include reads a backslash as a separator, so such a name reaches the
        # depfile as a source's own name
        write(tmp_path, {f"src/{name.replace('.glsl', '.frag')}": "#version 450\nvoid main() {}\n"})
    else:
        write(tmp_path, {f"src/{name}": "float f() { return 1.0; }\n",
                         "src/a.frag": f'#version 450\n#include "{name}"\nvoid main() {{}}\n'})
    doc = cli_json("src", "--depfile", cwd=tmp_path, check_rc=0)
    assert doc["summary"]["compiled"] == 1
    assert "depfile not written" in doc["shaders"][0]["diagnostics"][0]["message"]
    assert not list((tmp_path / "build").rglob("*.d"))


def test_depfile_refuses_a_newline_in_a_name(tmp_path: Path) -> None:
    write(tmp_path, {"src/new\nline.frag": "#version 450\nvoid main() {}\n"})
    doc = cli_json("src", "--depfile", cwd=tmp_path, check_rc=0)
    assert doc["summary"]["compiled"] == 1
    assert "depfile not written" in doc["shaders"][0]["diagnostics"][0]["message"]
    assert not list((tmp_path / "build").rglob("*.d"))
