"""The shared MIT corpus: every shader compiles but the known few."""
from __future__ import annotations

import pytest

from support import CORPUS, cli

# SOURCE.md lists three that need extensions newer than Debian's glslc. The
# in-process glslang 13.1.1 lacks GL_EXT_descriptor_heap too, but it does
# support GL_EXT_ray_tracing_position_fetch, so closesthit.rchit compiles.
EXPECTED_FAILURES = {"descriptorheapuntyped/cube.frag", "descriptorheapuntyped/cube.vert"}


@pytest.mark.parametrize("engine", ["glslang"])
def test_corpus_builds_all_but_known(tmp_path, engine):
    if not CORPUS.is_dir():
        pytest.skip(f"{CORPUS} is absent (the shared corpus is not checked out beside the repo)")
    import json

    p = cli("build", str(CORPUS), "-o", "out", "--cache-dir", "c", "--json", "--engine", engine, cwd=tmp_path)
    assert p.returncode == 1, p.stderr
    doc = json.loads(p.stdout)
    failed = {s["source"].split("saschawillems-vulkan-glsl/", 1)[1] for s in doc["shaders"] if s["status"] == "failed"}
    assert failed == EXPECTED_FAILURES
    for s in doc["shaders"]:
        if s["status"] == "failed":
            assert s["diagnostics"] and s["diagnostics"][0]["line"], s
    assert doc["summary"]["compiled"] == 345
    assert len(list((tmp_path / "out").rglob("*.spv"))) == 345
