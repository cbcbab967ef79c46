#!/usr/bin/env python3
"""What checking a remote entry's signature costs per hit: HMAC-SHA256
(remote_key_file) against Ed25519 (remote_verify_key_file), on the real
entries of the shared corpus (their key, .meta and module).

The corpus is compiled once into a fresh local cache; then every entry is
verified with each key, A (HMAC) and B (Ed25519) interleaved, ``--rounds``
times each. Also timed: what the first Ed25519 key costs a process
(importing cryptography and loading the key).

usage: .venv/bin/python bench/remote_signatures.py [--rounds 7]
"""
from __future__ import annotations

import argparse
import contextlib
import io
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
CORPUS = REPO.parent / "shared/corpus/saschawillems-vulkan-glsl"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=7)
    a = ap.parse_args()
    from himalaya_shaderc.cache.entry import SIGNATURE, Ed25519Signer, HmacKey
    from himalaya_shaderc.cli.group import main as cli

    with tempfile.TemporaryDirectory() as t:
        tmp = Path(t)
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
            try:
                cli(["build", str(CORPUS), "--project-dir", str(CORPUS), "-o", str(tmp / "out"),
                     "--cache-dir", str(tmp / "cache"), "-q"], standalone_mode=False)
            except SystemExit:
                pass
        entries = []
        for m in sorted((tmp / "cache").glob("??/*.meta")):
            meta = json.loads(m.read_text())
            if meta.get("failed") is True:
                continue
            entries.append((meta["key"], meta, m.with_suffix(".spv").read_bytes()))
    hmac_key, signer = HmacKey(b"s" * 32), Ed25519Signer(bytes(range(32)))
    kinds = {"hmac": (hmac_key, hmac_key), "ed25519": (signer, Ed25519Signer(bytes(range(32))))}
    signed = {k: [(key, meta | {SIGNATURE: s.sign(key, meta, spv)}, spv) for key, meta, spv in entries]
              for k, (s, _) in kinds.items()}
    per: dict[str, list[float]] = {k: [] for k in kinds}
    for _ in range(a.rounds):
        for k, (_, verifier) in kinds.items():
            t0 = time.perf_counter()
            for key, meta, spv in signed[k]:
                assert verifier.problem(key, meta, spv) is None
            per[k].append((time.perf_counter() - t0) / len(entries) * 1e6)
    first = []
    for _ in range(5):
        code = ("import time; t=time.perf_counter(); from himalaya_shaderc.cache.entry import Ed25519Verifier; "
                "Ed25519Verifier(bytes.fromhex('d75a980182b10ab7d54bfed3c964073a0ee172f3daa62325af021a68f707511a'));"
                "print((time.perf_counter()-t)*1e3)")
        first.append(float(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                                          check=True, cwd=REPO).stdout))
    sizes = [len(spv) for _, _, spv in entries]
    print(json.dumps({"entries": len(entries), "median_spv_bytes": statistics.median(sizes),
                      "us_per_hit_median": {k: round(statistics.median(v), 1) for k, v in per.items()},
                      "us_per_hit_rounds": {k: [round(x, 1) for x in v] for k, v in per.items()},
                      "first_ed25519_key_ms_median": round(statistics.median(first), 1)}, indent=1))


if __name__ == "__main__":
    main()
