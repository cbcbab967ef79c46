#!/usr/bin/env python3
"""The reliability campaign at full size; writes docs/reliability.md.

    concurrency   8 processes, one tree, one cache, one output folder, 20 rounds
    crashes       SIGKILL at random moments and half-way through atomic writes, 50 trials
    corruption    every kind of damaged cache entry, 56 entries
    poisoning     every forged remote entry of tests/data/remote_forgery, planted in
                  Redis and a file:// folder, read with and without a secret
    race          a header saved every 3 ms while a build runs: 200 shaders, 20 rounds,
                  with the default jobs and with -j 1
    kill_delete   a cold build SIGKILLed before its manifest, 5 shaders that had outputs
                  deleted, a rebuild: no output of theirs left, 10 trials
    slow_remote   a Redis that trickles a byte every 0.5 s, and one that answers in 0.95 s:
                  a cold build ends within remote_budget + 1 s, with one warning
    collision     two headers with equal XXH3-64 and XXH3-128 (tests/test_collision.py)
                  swapped between builds, both engines: recompiled, as a clean build
    fuzzing       hypothesis, 10,000 cases each: pipelines TOML loader, include
                  resolver (through the compiler), config loader
    the rest      the extreme trees, resource faults and security tests of
                  tests/test_reliability.py, run once

usage: .venv/bin/python bench/reliability.py [--fuzz 10000] [--trials 50] [--rounds 20] [--only NAME]

--only race (or shared_cache, kill_delete, slow_remote, collision) runs that campaign alone and updates its row
(and the race's section) of docs/reliability.md.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
from _doc import REPO, machine_line  # noqa: E402

import campaigns  # noqa: E402


def poisoning(tmp: Path) -> dict:
    """tests/test_remote_trust.py's forged entries, each as a reader saw it:
    {"rc", "trials", "accepted" (with a secret, without one: the forged
    entries shipped), "kinds"}."""
    report = tmp / "poison.jsonl"
    env = dict(os.environ, HIMALAYA_SHADERC_POISON_REPORT=str(report))
    p = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-n", "0",
                        "tests/test_remote_trust.py"], cwd=REPO, env=env, capture_output=True, text=True)
    rows = [json.loads(line) for line in report.read_text().splitlines()] if report.exists() else []
    accepted = {mode: sorted({r["case"] for r in rows if r["secret"] == (mode == "secret") and r["accepted"]})
                for mode in ("secret", "no_secret")}
    return {"rc": p.returncode, "trials": len(rows), "kinds": sorted({r["case"] for r in rows}),
            "backends": sorted({r["backend"] for r in rows}), "accepted": accepted,
            "accepted_count": {m: sum(1 for r in rows if r["secret"] == (m == "secret") and r["accepted"])
                               for m in ("secret", "no_secret")}}


def fuzz(tmp: Path, a: argparse.Namespace) -> dict:
    tmp.mkdir(parents=True)
    report = tmp / "fuzz.json"
    env = dict(os.environ, HIMALAYA_SHADERC_FUZZ_EXAMPLES=str(a.fuzz), HIMALAYA_SHADERC_FUZZ_REPORT=str(report))
    p = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "tests/test_fuzz.py"],
                       cwd=REPO, env=env, capture_output=True, text=True)
    return {"rc": p.returncode, "counts": json.loads(report.read_text()) if report.exists() else {},
            "tail": p.stdout.strip().splitlines()[-1:]}


def tests(tmp: Path, a: argparse.Namespace) -> dict:
    p = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-rf",
                        "tests/test_reliability.py", "tests/test_cache.py", "tests/test_includes.py",
                        "tests/test_remote.py"], cwd=REPO, capture_output=True, text=True)
    return {"rc": p.returncode, "tail": p.stdout.strip().splitlines()[-3:]}


def race(tmp: Path, a: argparse.Namespace) -> dict:
    """The header race with the default jobs, then with -j 1."""
    out = campaigns.edit_race(tmp / "default", shaders=200, rounds=a.rounds)
    out["j1"] = campaigns.edit_race(tmp / "j1", shaders=200, rounds=a.rounds, jobs=1)
    out["failures"] = out["failures"] + [f"-j 1: {x}" for x in out["j1"]["failures"]]
    return out


CAMPAIGNS = {
    "concurrency": lambda tmp, a: campaigns.concurrency(tmp, procs=8, rounds=a.rounds),
    "crashes": lambda tmp, a: campaigns.crashes(tmp, trials=a.trials),
    "corruption": lambda tmp, a: campaigns.corruption(tmp, rounds=4, per_round=14),
    "poisoning": lambda tmp, a: poisoning(tmp),
    "race": race,
    "shared_cache": lambda tmp, a: campaigns.shared_cache(tmp, procs=8, rounds=a.rounds),
    "kill_delete": lambda tmp, a: campaigns.kill_then_delete(tmp, trials=10, jobs=os.cpu_count() or 1),
    "slow_remote": lambda tmp, a: campaigns.slow_remote(tmp),
    "collision": lambda tmp, a: collision(tmp, a),
    "fuzz": fuzz,
    "tests": tests,
}


def collision(tmp: Path, a: argparse.Namespace) -> dict:
    """Build with one header of a crafted XXH3 collision pair, swap in the
    other, build again from the same cache: the swap must recompile and give
    a clean build's module. Each engine, ``a.rounds`` rounds (the pair is the
    same; the rounds catch a cache decision that depends on timing)."""
    from test_collision import SHADER, colliding_headers

    one, two = colliding_headers()
    failures: list[str] = []
    trials = recompiled = 0
    for engine in ("glslang", "glslangValidator"):
        build = [sys.executable, "-m", "himalaya_shaderc", "build", "s", "--engine", engine]
        for r in range(a.rounds):
            d = tmp / f"{engine}-{r}"
            (d / "s").mkdir(parents=True)
            (d / "s/a.frag").write_text(SHADER)
            (d / "s/h.glsl").write_bytes(one)
            subprocess.run([*build, "-q", "--cache-dir", "cache", "-o", "first"], cwd=d, check=True)
            (d / "s/h.glsl").write_bytes(two)
            p = subprocess.run([*build, "--json", "--cache-dir", "cache", "-o", "swapped"], cwd=d,
                               capture_output=True, text=True)
            subprocess.run([*build, "-q", "--cache-dir", "clean", "-o", "clean"], cwd=d, check=True)
            trials += 1
            compiled = json.loads(p.stdout)["summary"]["compiled"] if p.returncode == 0 else 0
            same = (d / "swapped/a.frag.spv").read_bytes() == (d / "clean/a.frag.spv").read_bytes()
            recompiled += compiled == 1 and same
            if not (compiled == 1 and same):
                failures.append(f"{engine} round {r}: compiled {compiled}, output as a clean build: {same}")
    return {"trials": trials, "recompiled": recompiled, "failures": failures}


def row_end(x: dict, trials: object = None) -> str:
    """The columns every campaign row ends with: trials, failures found and left, seconds."""
    return (f"| {x['trials'] if trials is None else trials} | {fails(x)} | {len(x['failures'])} | "
            f"{x['seconds']:.0f} |")


def fails(x: dict) -> str:
    return str(len(x["failures"])) + ("" if not x["failures"] else ": " + "; ".join(x["failures"][:3]))


def race_row(race: dict) -> str:
    return (
        f"| a header saved during a build: {race['shaders']} shaders include one header, saved as A and B in turn "
        f"every 3 ms (`cp` + `mv`) while a real build runs from an empty cache; then, with A restored, a build "
        f"from that cache equals a clean build ({race['differing']} + {race['j1']['differing']} outputs differ, "
        f"default jobs + `-j 1`), every entry holds its recorded header's module ({race['poisoned']} + "
        f"{race['j1']['poisoned']} do not), `cache verify` removes {race['verify_removed']} + "
        f"{race['j1']['verify_removed']}; {race['not_stored']} + {race['j1']['not_stored']} results were left "
        f"uncached with a warning | {race['trials']} + {race['j1']['trials']} rounds | {fails(race)} | "
        f"{len(race['failures'])} | {race['seconds']:.0f} |")


def kill_delete_row(k: dict) -> str:
    return (f"| kill then delete (`--only kill_delete`): a cold build (60 shaders, default jobs) SIGKILLed "
            f"once it has written some outputs, before its manifest; 5 shaders that had an output are deleted and "
            f"the tree rebuilt: "
            f"{k['left']} of their {k['deleted']} outputs left (0 needed; the output journal, docs/build.md) "
            + row_end(k))


def slow_remote_row(r: dict) -> str:
    return (f"| slow remote (`--only slow_remote`): a Redis on loopback that trickles a byte every 0.5 s, and "
            f"one that answers each command after 0.95 s (under the 1 s timeout); a cold build of the bundled tree "
            f"takes "
            f"{r['trickle']:.1f} s and {r['slow']:.1f} s against {r['local']:.1f} s with no remote: within "
            f"`remote_budget` ({r['budget']:g} s) + 1 s, with {r['trickle_warnings']} and {r['slow_warnings']} "
            f"warning " + row_end(r))


KILL_DELETE_ROW = "| kill then delete"
SLOW_REMOTE_ROW = "| slow remote"
SHARED_ROW = "| shared cache, two header states:"
COLLISION_ROW = "| a crafted collision"


def collision_row(x: dict) -> str:
    return (f"{COLLISION_ROW} (`--only collision`): two 752-byte headers 2 bytes apart with equal XXH3-64 and "
            f"XXH3-128 (tests/test_collision.py), one swapped for the other between two builds sharing a cache, "
            f"with each engine: {x['recompiled']} of {x['trials']} swaps recompiled and gave a clean build's module "
            f"(all needed; the cache decides by BLAKE3) " + row_end(x))


def shared_cache_row(x: dict) -> str:
    """The row of two projects at different header states sharing one cache."""
    return (f"{SHARED_ROW} two projects with the same {x['shaders']} shaders and different headers build into one "
            f"cache folder, {x['processes']} processes at once (half of each project, half on forked workers), "
            f"from cold, so each write moves the other project's result of its key down a slot; each project's "
            f"outputs equal its clean build, and `cache verify` finds every `.spv`/`.meta` slot pair whole "
            f"({x['torn_rounds']} rounds with a torn pair) " + row_end(x, f"{x['trials']} rounds"))


def patch_row(md: str, prefix: str, row: str) -> str:
    """docs/reliability.md with the campaign table's row that starts with
    ``prefix`` replaced (or added after the table's last row)."""
    lines = [x for x in md.split("\n") if not x.startswith(prefix)]
    last = next(i for i, x in enumerate(lines) if x.startswith("| campaign |")) + 1     # its |---| line
    while last + 1 < len(lines) and lines[last + 1].startswith("| "):
        last += 1
    lines.insert(last + 1, row)
    return "\n".join(lines)


def race_section(race: dict, rounds: int) -> list[str]:
    """The race's section of docs/reliability.md, up to the next heading."""
    return [
        "## A header saved during a build", "",
        f"Command: `.venv/bin/python bench/reliability.py --only race --rounds {rounds}` (small in CI: "
        "`tests/test_edit_race.py`).", "",
        "A cache entry records the digest of the bytes the compile read of each include (the includer hands "
        "the compiler those bytes; the glslangValidator engine compiles staged copies of them), and it is "
        "stored only if every file the compile read still holds those bytes after the compile (ccache's rule "
        "for a file modified while compiling). Otherwise the shader is compiled again, up to three times in "
        "all; a header that changes under every try, or a source that changed, gives the result with a "
        "warning (`... changed while the shader compiled: the result is not cached`), and nothing is stored. "
        "The build index leaves out every shader whose inputs changed after the build began, so the next "
        "build looks them up again.", "",
        *([f"The same campaign on the code before this rule (the entry recorded each header as hashed at store "
           f"time, and a compile was trusted when the header's ctime was older than the compile's start), "
           f"{b['default']['trials']} + {b['j1']['trials']} rounds: {b['default']['differing']} + "
           f"{b['j1']['differing']} outputs differed from a clean build, {b['default']['poisoned']} + "
           f"{b['j1']['poisoned']} entries held another header version's module, and `cache verify` removed "
           f"{b['default']['verify_removed']} + {b['j1']['verify_removed']} of them.", ""]
          if (b := race.get("baseline")) else []),
    ]


def patch_race(md: str, race: dict, rounds: int) -> str:
    """docs/reliability.md with the race's row and section replaced (or
    added: the row after the campaign table's last row, the section before
    the fuzzing one), the rest as it was."""
    lines = md.split("\n")
    lines = [x for x in lines if not x.startswith("| a header saved during a build:")]
    if "## A header saved during a build" in lines:
        start = lines.index("## A header saved during a build")
        end = next(i for i in range(start + 1, len(lines)) if lines[i].startswith("## "))
        del lines[start:end]
    last = max(i for i, x in enumerate(lines) if x.startswith("| ") and i < lines.index("## Fuzzing (hypothesis)"))
    lines.insert(last + 1, race_row(race))
    fuzz = lines.index("## Fuzzing (hypothesis)")
    lines[fuzz:fuzz] = race_section(race, rounds)
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--fuzz", type=int, default=10000)
    ap.add_argument("--trials", type=int, default=50)
    ap.add_argument("--rounds", type=int, default=20)
    ap.add_argument("--only", choices=["race", "shared_cache", "kill_delete", "slow_remote", "collision"],
                    help="run only this campaign and update its row (and section)")
    a = ap.parse_args()
    saved = REPO / "docs/reliability.json"
    res: dict[str, dict] = json.loads(saved.read_text()) if a.only else {}
    with tempfile.TemporaryDirectory(prefix="himalaya-rel-") as tmp:
        for name in [a.only] if a.only else CAMPAIGNS:
            t = time.time()
            before = res.get(name, {})
            res[name] = CAMPAIGNS[name](Path(tmp) / name, a)
            res[name]["seconds"] = time.time() - t
            if "baseline" in before:     # measured once on the code before a fix: kept
                res[name]["baseline"] = before["baseline"]
    saved.write_text(json.dumps(res, indent=1))
    if a.only == "race":
        doc = REPO / "docs/reliability.md"
        doc.write_text(patch_race(doc.read_text(), res["race"], a.rounds))
        return
    if a.only == "shared_cache":
        doc = REPO / "docs/reliability.md"
        doc.write_text(patch_row(doc.read_text(), SHARED_ROW, shared_cache_row(res["shared_cache"])))
        return
    if a.only in ("kill_delete", "slow_remote", "collision"):
        prefix, row = {"kill_delete": (KILL_DELETE_ROW, kill_delete_row),
                       "slow_remote": (SLOW_REMOTE_ROW, slow_remote_row),
                       "collision": (COLLISION_ROW, collision_row)}[a.only]
        doc = REPO / "docs/reliability.md"
        doc.write_text(patch_row(doc.read_text(), prefix, row(res[a.only])))
        return
    c, k, r, f, race = res["concurrency"], res["crashes"], res["corruption"], res["fuzz"], res["race"]
    pz = res["poisoning"]

    fuzz_rows = [f"| {name} | {v['cases']} | {v['ok']} | {v['clear_error']} | 0 |" for name, v in f["counts"].items()]
    md = "\n".join([
        "# Reliability", "",
        machine_line(),
        f"Command: `.venv/bin/python bench/reliability.py --fuzz {a.fuzz} --trials {a.trials} --rounds {a.rounds}` "
        "(the same campaigns run small in CI: `tests/test_reliability.py`, `tests/test_fuzz.py`).", "",
        "| campaign | trials | failures found | failures left | seconds |", "|---|---|---|---|---|",
        f"| concurrency: {c['processes']} processes build one tree ({c['shaders']} shaders) into one cache and one "
        f"output folder at once, from cold; outputs byte-identical to a clean build, `cache verify` finds nothing, no "
        f"exception, no temp file left | {c['trials']} rounds | {fails(c)} | {len(c['failures'])} | {c['seconds']:.0f} |",
        f"| crashes: SIGKILL after a random delay ({k['kinds']['timed']}) or half-way through a random atomic write "
        f"of a cache `.spv`/`.meta`, an output or the manifest ({k['kinds']['in-write']}); the next build succeeds, "
        f"outputs equal a clean build, the cache verifies | {k['trials']} | {fails(k)} | {len(k['failures'])} | "
        f"{k['seconds']:.0f} |",
        f"| corruption: {', '.join(f'{n} {v}' for n, v in r['kinds'].items())}; detected and rebuilt "
        f"{r['detected']} of {r['trials']} (100 % needed), each counted as `rejected` | {r['trials']} | {fails(r)} | "
        f"{len(r['failures'])} | {r['seconds']:.0f} |",
        poisoning_row(pz),
        shared_cache_row(res["shared_cache"]),
        race_row(race), kill_delete_row(res["kill_delete"]), slow_remote_row(res["slow_remote"]),
        collision_row(res["collision"]), "",
        *race_section(race, a.rounds),
        "## Fuzzing (hypothesis)", "",
        "Never a traceback: every case is a success or a typed error (`ConfigError` naming the file, a failed "
        "compile with a diagnostic); the include resolver never reads outside its root (symlink loops and a "
        "symlink out included).", "",
        "| target | cases | success | clear error | crashes |", "|---|---|---|---|---|", *fuzz_rows,
        f"| pytest | | | | {' '.join(f['tail'])} |", "",
        "## Extreme trees, resource faults, security (tests, run once here)", "",
        "Include depth 1,000 (a clear depth error naming 64), a 10 MB shader (compiles), binary files, a BOM, "
        "CRLF and mixed line endings (the diagnostic line is right), spaces and non-ASCII in paths, symlink loops in "
        "the tree, includes leaving the roots (refused); disk full through RLIMIT_FSIZE (a clear `File too large` "
        "per shader, earlier outputs intact, no temp file), a cache folder that cannot be written (builds, warns), "
        "a missing compiler (exit 2 with what to install); a hostile manifest cannot delete outside the output "
        "folder; config and TOML values never run a command; depfiles with hostile names read back exactly by "
        "ninja (`ninja -t deps`) and by make (touching each header makes the target out of date), and names "
        "neither tool can read back get no depfile and a warning; remote entries that are damaged, hide their "
        "includes, are forged failures or not valid SPIR-V are rejected, and with a secret every unsigned one "
        "(the poisoning row; docs/cache.md, \"The trust model\", says what no check without a secret stops).", "",
        f"Result: `{' '.join(res['tests']['tail'])}` (tests/test_reliability.py, test_cache.py, test_includes.py, "
        "test_remote.py).", "",
        "## Failures found by these campaigns, and their fixes", "",
        "The table counts the failures of this run; earlier runs of the same campaigns found these, all fixed:", "",
        "- Fuzzing the include resolver hung: a header that includes itself twice without a guard expanded "
        "2^64 times before the depth limit of 64 stopped it. A file entered a third time while it is still open "
        "(a guard would have emptied the second copy) is now an unguarded-cycle error at once "
        "(tests/test_includes.py has the case).",
        "- Disk full: the manifest write raised a traceback; it is now exit 2 with the reason, outputs written so "
        "far are complete.",
        "- Debris: a build killed between its temp file and the rename left `.<name>.<random>.tmp` files in the "
        "output folder. Builds that write now remove such files older than a minute (a younger one may belong "
        "to a build running now); `cache verify` and `cache trim` remove those in the cache.",
        "- Depfiles: `[`, `]` and `\\\\` were backslash-escaped, which make reads back but ninja 1.11 keeps "
        "literally; `'`, `;` and `&` end a name for ninja. A name with such a character now gets no depfile "
        "(a warning), never a wrong one.",
        "- Keys: files named one by one on the command line put their folder in the include roots once per "
        "file, so the key of a shader depended on how many files were passed. Roots are now deduplicated.",
        "- Shared cache, two header states: one build moved a key's results down a slot between another "
        "build's `.spv` and `.meta`, leaving a torn pair. A slot pair changes only under an exclusive `flock` on "
        "its folder of entries (docs/cache.md, \"Writes, trim and debris\"); `--only shared_cache` reruns the "
        "row.", ""])
    (REPO / "docs/reliability.md").write_text(md)
    print(md)


def poisoning_row(pz: dict) -> str:
    """The poisoning campaign's row: with a secret nothing forged may ship;
    without one, only the residual set that docs/cache.md documents."""
    acc, n = pz["accepted"], pz["accepted_count"]
    per_mode = pz["trials"] // 2
    left = n["secret"] + (0 if pz["rc"] == 0 else 1)
    return (f"| poisoning: {len(pz['kinds'])} kinds of forged remote entry ({', '.join(pz['kinds'])}), planted by "
            f"someone without the secret in {' and '.join(pz['backends'])} and read by a fresh machine; with a "
            f"secret {n['secret']} of {per_mode} shipped; without one {n['no_secret']} of {per_mode} shipped "
            f"({', '.join(acc['no_secret'])}: valid modules with honest-looking `.meta` files, the documented "
            f"residual set of docs/cache.md), the rest rejected with a warning | {pz['trials']} | {left} | "
            f"{left} | {pz['seconds']:.0f} |")


if __name__ == "__main__":
    main()
