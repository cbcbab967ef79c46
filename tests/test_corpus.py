"""The shared MIT corpus: every shader compiles but the known few."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

# SOURCE.md lists three that need extensions newer than Debian's glslc. The
# in-process glslang 13.1.1 lacks GL_EXT_descriptor_heap too, but it does
# support GL_EXT_ray_tracing_position_fetch, so closesthit.rchit compiles.
EXPECTED_FAILURES = {"descriptorheapuntyped/cube.frag", "descriptorheapuntyped/cube.vert"}


@pytest.mark.xdist_group("corpus")
def test_corpus_builds_all_but_known(corpus_release: tuple[Path, dict[str, Any]]) -> None:
    folder, doc = corpus_release     # a cold build with the default engine (glslang)
    failed = {s["source"].split("saschawillems-vulkan-glsl/", 1)[1] for s in doc["shaders"] if s["status"] == "failed"}
    assert failed == EXPECTED_FAILURES
    for s in doc["shaders"]:
        if s["status"] == "failed":
            assert s["diagnostics"] and s["diagnostics"][0]["line"], s
    assert doc["summary"]["compiled"] == 345
    assert len(list((folder / "rel").rglob("*.spv"))) == 345
