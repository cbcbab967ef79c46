#!/usr/bin/env python3
"""The shared corpus through `build` and through Debian's glslc, module by
module: which are byte-identical but for the generator word (the header's
third word). docs/glslc.md quotes its result.

usage: .venv/bin/python bench/glslc_corpus.py [CORPUS]
"""
from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
CORPUS = REPO.parent / "shared" / "corpus" / "saschawillems-vulkan-glsl"


def main() -> None:
    corpus = Path(sys.argv[1]) if len(sys.argv) > 1 else CORPUS
    tool = REPO / ".venv" / "bin" / "himalaya-shaderc"
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        subprocess.run([str(tool), "build", str(corpus), "-o", str(out / "tool"), "--cache-dir", str(out / "cache"),
                        "--project-dir", str(corpus), "-q"], stderr=subprocess.DEVNULL)
        outputs = json.loads((out / "tool/manifest.json").read_text())["outputs"]
        same, differ, glslc_failed = 0, [], []
        for rel, entry in sorted(outputs.items()):
            theirs = out / "glslc" / rel
            theirs.parent.mkdir(parents=True, exist_ok=True)
            p = subprocess.run(["glslc", "-O", "--target-env=vulkan1.3", "-I", str(corpus),
                                str(corpus / entry["source"]), "-o", str(theirs)], capture_output=True)
            if p.returncode:
                glslc_failed.append(rel)
                continue
            a, b = (out / "tool" / rel).read_bytes(), theirs.read_bytes()
            if a[:8] + a[12:] == b[:8] + b[12:]:
                same += 1
            else:
                differ.append(rel)
    print(f"{same} of {same + len(differ)} modules both compile are identical but for the generator word")
    print("differ:", ", ".join(differ) or "none")
    print("glslc fails:", ", ".join(glslc_failed) or "none")


if __name__ == "__main__":
    main()
