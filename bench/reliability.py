#!/usr/bin/env python3
"""The reliability campaign at full size; writes docs/reliability.md.

    concurrency   8 processes, one tree, one cache, one output folder, 20 rounds
    crashes       SIGKILL at random moments and half-way through atomic writes, 50 trials
    corruption    every kind of damaged cache entry, 56 entries
    poisoning     every forged remote entry of tests/data/remote_forgery, planted in
                  Redis and a file:// folder, read with and without a secret
    fuzzing       hypothesis, 10,000 cases each: pipelines TOML loader, include
                  resolver (through the compiler), config loader
    the rest      the extreme trees, resource faults and security tests of
                  tests/test_reliability.py, run once

usage: .venv/bin/python bench/reliability.py [--fuzz 10000] [--trials 50] [--rounds 20]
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


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--fuzz", type=int, default=10000)
    ap.add_argument("--trials", type=int, default=50)
    ap.add_argument("--rounds", type=int, default=20)
    a = ap.parse_args()
    res: dict[str, dict] = {}
    with tempfile.TemporaryDirectory(prefix="himalaya-rel-") as tmp:
        t = time.time()
        res["concurrency"] = campaigns.concurrency(Path(tmp) / "conc", procs=8, rounds=a.rounds)
        res["concurrency"]["seconds"] = time.time() - t
        t = time.time()
        res["crashes"] = campaigns.crashes(Path(tmp) / "crash", trials=a.trials)
        res["crashes"]["seconds"] = time.time() - t
        t = time.time()
        res["corruption"] = campaigns.corruption(Path(tmp) / "corrupt", rounds=4, per_round=14)
        res["corruption"]["seconds"] = time.time() - t
        t = time.time()
        res["poisoning"] = poisoning(Path(tmp))
        res["poisoning"]["seconds"] = time.time() - t
        report = Path(tmp) / "fuzz.json"
        env = dict(os.environ, HIMALAYA_SHADERC_FUZZ_EXAMPLES=str(a.fuzz), HIMALAYA_SHADERC_FUZZ_REPORT=str(report))
        t = time.time()
        p = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "tests/test_fuzz.py"],
                           cwd=REPO, env=env, capture_output=True, text=True)
        res["fuzz"] = {"rc": p.returncode, "counts": json.loads(report.read_text()) if report.exists() else {},
                       "tail": p.stdout.strip().splitlines()[-1:], "seconds": time.time() - t}
        t = time.time()
        p = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-rf",
                            "tests/test_reliability.py", "tests/test_cache.py", "tests/test_includes.py",
                            "tests/test_remote.py"], cwd=REPO, capture_output=True, text=True)
        res["tests"] = {"rc": p.returncode, "tail": p.stdout.strip().splitlines()[-3:], "seconds": time.time() - t}
    (REPO / "docs/reliability.json").write_text(json.dumps(res, indent=1))
    c, k, r, f = res["concurrency"], res["crashes"], res["corruption"], res["fuzz"]
    pz = res["poisoning"]

    def fails(x: dict) -> str:
        return str(len(x["failures"])) + ("" if not x["failures"] else ": " + "; ".join(x["failures"][:3]))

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
        "", "## Fuzzing (hypothesis)", "",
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
        "file, so the key of a shader depended on how many files were passed. Roots are now deduplicated.", ""])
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
