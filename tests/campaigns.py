"""The reliability campaigns, parameterised by size: tests/test_reliability.py
runs them small in CI, bench/reliability.py runs them at full size and
writes docs/reliability.md.

Each campaign returns {"trials": n, "failures": [descriptions]}.
"""
from __future__ import annotations

import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

from faults import command as fault_command
from support import cli, run_subprocess

from himalaya_shaderc.faults import FaultPlan

REPO = Path(__file__).resolve().parent.parent


def hs(*args: str, cwd: Path, env: dict[str, str] | None = None, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    """The real CLI in a subprocess."""
    return run_subprocess([sys.executable, "-m", "himalaya_shaderc", *args], cwd=cwd, env=env, timeout=timeout)


def here(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    """The CLI in this process (support.cli): for the builds and checks that
    follow a fault, which run no fault themselves and need no process of
    their own; what is under test (the killed or racing builds) stays real."""
    return cli(*args, cwd=cwd)


def make_tree(root: Path, shaders: int = 60, headers: int = 6, seed: int = 1) -> Path:
    """A deterministic tree: headers in common/, shaders over three folders,
    each including two headers."""
    rng = random.Random(seed)
    (root / "src" / "common").mkdir(parents=True, exist_ok=True)
    for h in range(headers):
        (root / "src" / "common" / f"h{h}.glsl").write_text(
            f"#ifndef H{h}\n#define H{h}\nconst float K{h} = {h}.5;\nfloat f{h}(float x) {{ return x * K{h}; }}\n#endif\n")
    for i in range(shaders):
        a, b = rng.sample(range(headers), 2)
        sub = ("a", "b", "c")[i % 3]
        (root / "src" / sub).mkdir(exist_ok=True)
        (root / "src" / sub / f"s{i}.frag").write_text(
            f'#version 450\n#include <common/h{a}.glsl>\n#include "../common/h{b}.glsl"\n'
            f"layout(location = 0) out vec4 o;\nconst float C = {i}.0;\n"
            f"void main() {{ o = vec4(f{a}(C), f{b}(C), 0.0, 1.0); }}\n")
    return root


def reference(root: Path) -> dict[str, bytes]:
    """Outputs of a clean build of ``root``'s current tree, in a scratch copy.
    The scratch builds share one cache folder of their own, beside ``root``,
    that no fault or race ever touches: a later reference compiles only the
    shaders a trial changed, and a cache hit gives the bytes a compile gives
    (tests/test_cache.py and test_build_e2e.py check that)."""
    ref = root.parent / (root.name + "-ref")
    shutil.rmtree(ref, ignore_errors=True)
    shutil.copytree(root / "src", ref / "src")
    p = here("build", "src", "-q", "--cache-dir", str(root.parent / (root.name + "-ref-cache")), cwd=ref)
    assert p.returncode == 0, p.stderr
    out = outputs(ref)
    shutil.rmtree(ref, ignore_errors=True)
    return out


def outputs(root: Path) -> dict[str, bytes]:
    base = root / "build" / "shaders"
    return {p.relative_to(base).as_posix(): p.read_bytes() for p in base.rglob("*.spv")} if base.exists() else {}


def verify_cache(root: Path) -> dict[str, Any]:
    p = here("cache", "verify", "--json", cwd=root)
    return json.loads(p.stdout) if p.stdout.strip() else {"removed": -1, "reasons": {"no output": 1}}


def check_state(root: Path, ref: dict[str, bytes], label: str, failures: list[str]) -> None:
    """Outputs equal ``ref`` (a clean build) and the cache verifies clean."""
    got = outputs(root)
    if got != ref:
        bad = sorted(k for k in set(got) | set(ref) if got.get(k) != ref.get(k))
        failures.append(f"{label}: {len(bad)} outputs differ from a clean build, e.g. {bad[:3]}")
    v = verify_cache(root)
    if v["removed"]:
        failures.append(f"{label}: cache verify removed {v['removed']} bad entries: {v['reasons']}")


def mutate(root: Path, rng: random.Random, k: int) -> None:
    """Change the constant of k random shaders (a real change)."""
    files = sorted((root / "src").rglob("*.frag"))
    for f in rng.sample(files, min(k, len(files))):
        text = f.read_text()
        start = text.index("const float C = ") + len("const float C = ")
        end = text.index(";", start)
        f.write_text(text[:start] + f"{rng.randint(0, 10**6)}.0" + text[end:])


# ------------------------------------------------------------ concurrency

def concurrency(root: Path, procs: int = 8, rounds: int = 20, shaders: int = 60) -> dict[str, Any]:
    """``procs`` builds of one tree of ``shaders`` into one cache and one
    output folder at once, ``rounds`` times from cold: every output
    byte-identical to a clean build, every cache entry valid, no exception."""
    make_tree(root, shaders=shaders)
    ref = reference(root)
    failures: list[str] = []
    env = dict(os.environ, NO_COLOR="1")
    for r in range(rounds):
        shutil.rmtree(root / "cache", ignore_errors=True)
        shutil.rmtree(root / "build", ignore_errors=True)
        if r % 2:
            (root / "cache").mkdir()              # half the rounds also race on creating the folders
        # half the builds compile on forked workers (-j 2), half on a thread of their own (-j 1):
        # both ways of writing entries and outputs race each other
        ps = [subprocess.Popen([sys.executable, "-m", "himalaya_shaderc", "build", "src", "-q", "-j", str(1 + i % 2)],
                               cwd=root, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
              for i in range(procs)]
        for i, p in enumerate(ps):
            out, err = p.communicate(timeout=600)
            if p.returncode != 0 or "Traceback" in err:
                failures.append(f"round {r} process {i}: rc {p.returncode}: {err.strip()[-300:]}")
        check_state(root, ref, f"round {r}", failures)
        if list((root / "build").rglob("*.tmp")):
            failures.append(f"round {r}: temp files left in the output folder")
    return {"trials": rounds, "processes": procs, "shaders": len(ref), "failures": failures}


def shared_cache(root: Path, procs: int = 8, rounds: int = 20, shaders: int = 60) -> dict[str, Any]:
    """Two projects with the same shaders at different header states share
    one cache folder: ``procs`` builds at once (half of each project, half
    on forked workers), ``rounds`` times from cold. Every key gets a result
    of each header state, so each write moves the other project's result
    down a slot while it may be writing its own: every output must equal its
    project's clean build, and ``cache verify`` must find every slot pair
    whole."""
    a, b = root / "a", root / "b"
    make_tree(a, shaders=shaders)
    make_tree(b, shaders=shaders)
    for h in (b / "src" / "common").glob("h*.glsl"):      # the other header state
        h.write_text(h.read_text().replace(".5;", ".75;"))
    refs = {a: reference(a), b: reference(b)}
    cache = root / "shared-cache"
    failures: list[str] = []
    env = dict(os.environ, NO_COLOR="1")
    torn = 0
    for r in range(rounds):
        shutil.rmtree(cache, ignore_errors=True)
        for p in (a, b):
            shutil.rmtree(p / "build", ignore_errors=True)
        ps = [subprocess.Popen([sys.executable, "-m", "himalaya_shaderc", "build", "src", "-q", "-j", str(1 + (i // 2) % 2),
                                "--cache-dir", str(cache)], cwd=(a, b)[i % 2], stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True, env=env) for i in range(procs)]
        for i, p in enumerate(ps):
            _, err = p.communicate(timeout=600)
            if p.returncode != 0 or "Traceback" in err:
                failures.append(f"round {r} process {i}: rc {p.returncode}: {err.strip()[-300:]}")
        for proj, ref in refs.items():
            got = outputs(proj)
            if got != ref:
                bad = sorted(k for k in set(got) | set(ref) if got.get(k) != ref.get(k))
                failures.append(f"round {r} project {proj.name}: {len(bad)} outputs differ from a clean build")
        v = json.loads(here("cache", "verify", "--json", "--cache-dir", str(cache), cwd=a).stdout or "{}")
        if v.get("removed", -1):
            torn += 1
            failures.append(f"round {r}: cache verify removed {v.get('removed')} bad entries: {v.get('reasons')}")
    return {"trials": rounds, "processes": procs, "shaders": len(refs[a]), "torn_rounds": torn, "failures": failures}


# ------------------------------------------------------------ crashes

def _count_writes(root: Path) -> int:
    """How many atomic writes a cold build of ``root`` does (cache .spv and
    .meta per shader, one output per shader, the manifest)."""
    return 3 * sum(1 for _ in (root / "src").rglob("*.frag")) + 1


def crashes(root: Path, trials: int = 50, seed: int = 7, shaders: int = 60) -> dict[str, Any]:
    """SIGKILL a build of a tree of ``shaders`` at random moments: half the
    trials after a random delay, half half-way through a random atomic
    write (cache .spv, cache .meta, an output, the manifest). After each,
    the next build must succeed, serve no torn or mismatched entry or
    output, and leave the cache valid."""
    make_tree(root, shaders=shaders)
    rng = random.Random(seed)
    failures: list[str] = []
    env = dict(os.environ, NO_COLOR="1")
    kinds = {"timed": 0, "in-write": 0}
    cold = time.perf_counter()
    hs("build", "src", "-q", cwd=root)
    cold = time.perf_counter() - cold
    writes = _count_writes(root)
    for t in range(trials):
        mutate(root, rng, rng.randint(1, 20))
        if rng.random() < 0.3:
            shutil.rmtree(root / "cache", ignore_errors=True)
        in_write = t % 2 == 1
        build = ["himalaya_shaderc", "build", "src", "-q"]
        if in_write:
            cmd = fault_command(FaultPlan(kill_at_write=rng.randint(1, writes)), *build)
            kinds["in-write"] += 1
        else:
            cmd = [sys.executable, "-m", *build]
            kinds["timed"] += 1
        p = subprocess.Popen(cmd, cwd=root, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env)
        if not in_write:
            time.sleep(rng.uniform(0.0, cold * 1.2))
            p.send_signal(signal.SIGKILL)
        p.wait(600)
        after = here("build", "src", "-q", cwd=root)
        if after.returncode != 0 or "Traceback" in after.stderr:
            failures.append(f"trial {t}: the next build failed: rc {after.returncode} {after.stderr[-300:]}")
            continue
        check_state(root, reference(root), f"trial {t} ({'in-write' if in_write else 'timed'})", failures)
    return {"trials": trials, "kinds": kinds, "failures": failures}


def kill_then_delete(root: Path, trials: int = 10, shaders: int = 60, delete: int = 5, seed: int = 11,
                     jobs: int = 2) -> dict[str, Any]:
    """A cold build SIGKILLed once it has written some outputs (before any
    manifest), then ``delete`` shaders that already had an output are
    deleted and the tree is rebuilt: none of their outputs may be left. Each
    trial starts from a fresh tree, output folder and cache."""
    rng = random.Random(seed)
    failures: list[str] = []
    left = deleted = 0
    env = dict(os.environ, NO_COLOR="1")
    for t in range(trials):
        shutil.rmtree(root, ignore_errors=True)
        make_tree(root, shaders=shaders, seed=seed + t)
        out = root / "build" / "shaders"
        p = subprocess.Popen([sys.executable, "-m", "himalaya_shaderc", "build", "src", "-q", "-j", str(jobs)],
                             cwd=root, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
        deadline = time.monotonic() + 120
        while p.poll() is None and time.monotonic() < deadline:
            if sum(1 for _ in out.rglob("*.spv")) >= delete + 2 if out.exists() else False:
                break
            time.sleep(0.005)
        p.send_signal(signal.SIGKILL)
        p.wait(60)
        if p.returncode != -signal.SIGKILL or (out / "manifest.json").exists():
            failures.append(f"trial {t}: the build ended before it was killed (rc {p.returncode})")
            continue
        written = sorted(out.rglob("*.spv"))
        victims = rng.sample(written, min(delete, len(written)))
        for v in victims:
            (root / "src" / v.relative_to(out).as_posix().removesuffix(".spv")).unlink()
        after = here("build", "src", "-q", cwd=root)
        if after.returncode != 0:
            failures.append(f"trial {t}: the rebuild failed: rc {after.returncode} {after.stderr[-300:]}")
            continue
        stay = [v.relative_to(out).as_posix() for v in victims if v.exists()]
        deleted += len(victims)
        left += len(stay)
        if stay:
            failures.append(f"trial {t}: {len(stay)} outputs of deleted shaders stayed, e.g. {stay[:2]}")
    return {"trials": trials, "deleted": deleted, "left": left, "failures": failures}


def slow_remote(root: Path, budget: float | None = None) -> dict[str, Any]:
    """A cold build of the bundled tree with a Redis that trickles one byte
    every 0.5 s, and with one that answers every command after 0.95 s (under
    the 1 s timeout), against the same build with no remote: each may take
    at most ``budget`` (remote_budget; None: the default) plus 1 s more, and
    warns once."""
    from fake_redis import FakeRedis
    from support import SHADERS

    from himalaya_shaderc.options import BY_KEY

    bound = float(BY_KEY["remote_budget"].default) if budget is None else budget
    failures: list[str] = []
    out: dict[str, Any] = {"budget": bound, "failures": failures, "trials": 0}

    def cold(name: str, url: str | None) -> tuple[float, dict[str, Any]]:
        tree = root / name
        shutil.rmtree(tree, ignore_errors=True)
        shutil.copytree(SHADERS, tree / "shaders")
        if budget is not None:
            (tree / "himalaya-shaderc.toml").write_text(f"remote_budget = {budget}\n")
        t = time.monotonic()
        p = hs("build", "shaders", "--json", *(["--remote", url] if url else []), cwd=tree, timeout=600)
        took = time.monotonic() - t
        doc = json.loads(p.stdout) if p.stdout.strip() else {}
        if p.returncode != 0 or "Traceback" in p.stderr:
            failures.append(f"{name}: rc {p.returncode} {p.stderr[-300:]}")
        return took, doc

    out["local"], _ = cold("local", None)
    for name, fake in (("trickle", dict(trickle=0.5)), ("slow", dict(delay=0.95))):
        with FakeRedis(**fake) as srv:
            took, doc = cold(name, srv.url)
        warns = [w for w in doc.get("summary", {}).get("warnings", []) if "remote" in w]
        out[name] = took
        out[name + "_warnings"] = len(warns)
        out["trials"] += 1
        if took > out["local"] + bound + 1.0:
            failures.append(f"{name}: {took:.1f} s, over {out['local']:.1f} + {bound:g} + 1 s")
        if len(warns) != 1:
            failures.append(f"{name}: {len(warns)} remote warnings, not 1")
    return out


# ------------------------------------------------------------ corruption

KINDS = ("truncated", "bit-flipped", "emptied", "swapped", "garbage .meta", "garbage .spv", "deleted .spv")


def corruption(root: Path, rounds: int = 4, per_round: int = 14, seed: int = 3) -> dict[str, Any]:
    """Corrupt cache entries in every way, rebuild: every corrupted entry is
    detected (recompiled), counted (``rejected`` in the run log), and the
    outputs equal a clean build."""
    make_tree(root)
    rng = random.Random(seed)
    failures: list[str] = []
    done = {k: 0 for k in KINDS}
    detected = 0
    total = 0
    ref = reference(root)
    for r in range(rounds):
        shutil.rmtree(root / "build", ignore_errors=True)
        hs("build", "src", "-q", cwd=root)
        metas = sorted((root / "cache").glob("*/*.meta"))
        chosen = rng.sample(metas, min(per_round, len(metas)))
        deleted_here = 0
        for i, m in enumerate(chosen):
            kind = KINDS[(r * per_round + i) % len(KINDS)]
            spv = m.with_suffix(".spv")
            if kind == "truncated":
                data = spv.read_bytes()
                spv.write_bytes(data[:rng.randint(0, len(data) - 1)])
            elif kind == "bit-flipped":
                b = bytearray(spv.read_bytes())
                b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
                spv.write_bytes(bytes(b))
            elif kind == "emptied":
                spv.write_bytes(b"")
            elif kind == "swapped":
                other = next(x for x in metas if x != m and x.with_suffix(".spv").exists()
                             and x.with_suffix(".spv").read_bytes() != spv.read_bytes())
                spv.write_bytes(other.with_suffix(".spv").read_bytes())
            elif kind == "garbage .meta":
                m.write_bytes(os.urandom(rng.randint(1, 300)))
            elif kind == "garbage .spv":
                spv.write_bytes(os.urandom(rng.randint(20, 400)))
            else:
                spv.unlink()
                deleted_here += 1
            done[kind] += 1
        total += len(chosen)
        shutil.rmtree(root / "build", ignore_errors=True)
        p = hs("build", "src", "--json", cwd=root)
        doc = json.loads(p.stdout)
        compiled = doc["summary"]["compiled"]
        detected += compiled
        if compiled != len(chosen):
            failures.append(f"round {r}: {len(chosen)} corrupted, {compiled} recompiled")
        if outputs(root) != ref:
            failures.append(f"round {r}: outputs differ from a clean build")
        counted = json.loads((root / "cache" / "stats.log").read_text().splitlines()[-1])["rejected"]
        if counted != len(chosen) - deleted_here:     # a missing .spv is a plain miss, not a rejection
            failures.append(f"round {r}: {counted} rejections counted for {len(chosen) - deleted_here} bad entries")
    return {"trials": total, "kinds": done, "detected": detected, "failures": failures}


# ------------------------------------------------------------ a header saved during a build

RACE_A, RACE_B = "#define V 1.0\n", "#define V 2.0\n"
# an editor's save, as the issue reproduced it: the other version copied beside, then moved in
SWAP_SCRIPT = """
while [ ! -e stop ]; do
  cp B t && mv t s/h.glsl; sleep 0.003
  cp A t && mv t s/h.glsl; sleep 0.003
done
"""


def edit_race(root: Path, shaders: int = 200, rounds: int = 20, jobs: int | None = None) -> dict[str, Any]:
    """``shaders`` shaders include one header, which is saved as A and B in
    turn every 3 ms while a real build runs, ``rounds`` times, each from an
    empty cache. After each round, with A restored: a build from that cache
    into a new output folder gives exactly a clean build's outputs, every
    entry's module is the clean module of the header version its ``.meta``
    records (what ``cache verify`` should remove otherwise), and
    ``cache verify`` removes nothing."""
    from himalaya_shaderc.cache.entry import inputs_of

    def recorded(meta: Path) -> Any:
        """The header digest an entry records, whatever the format calls it."""
        includes = inputs_of(json.loads(meta.read_bytes()))[0]
        return includes[0][1] if includes else None

    (root / "s").mkdir(parents=True, exist_ok=True)
    for i in range(shaders):
        (root / "s" / f"f{i}.frag").write_text('#version 450\n#include "h.glsl"\nlayout(location = 0) out vec4 o;\n'
                                               f"void main() {{ o = vec4(V * {i}.0); }}\n")
    (root / "A").write_text(RACE_A)
    (root / "B").write_text(RACE_B)
    (root / "swap.sh").write_text(SWAP_SCRIPT)
    refs: dict[str, dict[str, bytes]] = {}
    for name, text in (("A", RACE_A), ("B", RACE_B)):
        (root / "s/h.glsl").write_text(text)
        p = here("build", "s", "-q", "-o", f"clean-{name}", "--cache-dir", f"clean-cache-{name}", cwd=root)
        assert p.returncode == 0, p.stderr
        refs[name] = {f.name: f.read_bytes() for f in (root / f"clean-{name}").glob("*.spv")}
    # the digest of each version, as the clean builds' entries record it
    version_of = {recorded(m): name for name in ("A", "B") for m in (root / f"clean-cache-{name}").glob("*/*.meta")}
    failures: list[str] = []
    differing = poisoned = removed = unstored = 0
    env = dict(os.environ, NO_COLOR="1")
    jobs_arg = ["-j", str(jobs)] if jobs else []
    for r in range(rounds):
        for d in ("cache", "race", "after"):
            shutil.rmtree(root / d, ignore_errors=True)
        swapper = subprocess.Popen(["bash", "swap.sh"], cwd=root)
        try:
            p = subprocess.run([sys.executable, "-m", "himalaya_shaderc", "build", "s", "--json", "-o", "race",
                                "--cache-dir", "cache", *jobs_arg], cwd=root, capture_output=True, text=True,
                               env=env, timeout=600)
        finally:
            (root / "stop").touch()
            swapper.wait(60)
            (root / "stop").unlink()
        if p.returncode != 0 or "Traceback" in p.stderr:
            failures.append(f"round {r}: the racing build: rc {p.returncode}: {p.stderr.strip()[-300:]}")
            continue
        unstored += sum(1 for s in json.loads(p.stdout)["shaders"] for d in s["diagnostics"]
                        if "changed while" in d["message"])
        (root / "s/h.glsl").write_text(RACE_A)
        for meta in (root / "cache").glob("*/*.meta"):
            doc = json.loads(meta.read_bytes())
            version = version_of.get(recorded(meta))
            spv = meta.with_suffix(".spv")
            want = refs[version].get(Path(doc["source"]).name + ".spv") if version else None
            if want is None or not spv.exists() or spv.read_bytes() != want:
                poisoned += 1
        here("build", "s", "-q", "-o", "after", "--cache-dir", "cache", cwd=root)
        got = {f.name: f.read_bytes() for f in (root / "after").glob("*.spv")}
        bad = sorted(k for k in refs["A"] if got.get(k) != refs["A"][k])
        differing += len(bad)
        if bad:
            failures.append(f"round {r}: {len(bad)} outputs differ from a clean build, e.g. {bad[:3]}")
        v = json.loads(here("cache", "verify", "--json", "--cache-dir", "cache", cwd=root).stdout)
        removed += v["removed"]
    if poisoned:
        failures.append(f"{poisoned} entries hold a module that is not their recorded header's")
    if removed:
        failures.append(f"cache verify removed {removed} entries")
    return {"trials": rounds, "shaders": shaders, "jobs": jobs, "differing": differing, "poisoned": poisoned,
            "verify_removed": removed, "not_stored": unstored, "failures": failures}
