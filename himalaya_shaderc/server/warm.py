"""Warming the build server up: what a build does the first time in a
process is done before any request, once in the server (imports, the
libraries, glslang's symbol tables of every stage) and once more in each
spare child (one tiny build, so its copy-on-write and first-use costs are
paid before it is handed a request)."""
from __future__ import annotations

import io
import time
from pathlib import Path

# Stages compiled at start-up, so that glslang's symbol tables for them are
# built in the parent and shared by every forked build (copy-on-write).
WARM = {
    "vert": "void main() { gl_Position = vec4(0); }",
    "frag": "layout(location = 0) out vec4 o; void main() { o = vec4(1); }",
    "comp": "layout(local_size_x = 1) in; void main() {}",
    "geom": "layout(points) in; layout(points, max_vertices = 1) out; void main() { EmitVertex(); }",
    "tesc": "layout(vertices = 1) out; void main() {}",
    "tese": "layout(triangles) in; void main() { gl_Position = vec4(0); }",
    "rgen": "#extension GL_EXT_ray_tracing : require\nvoid main() {}",
    "rchit": "#extension GL_EXT_ray_tracing : require\nvoid main() {}",
    "rahit": "#extension GL_EXT_ray_tracing : require\nvoid main() {}",
    "rmiss": "#extension GL_EXT_ray_tracing : require\nvoid main() {}",
    "rint": "#extension GL_EXT_ray_tracing : require\nvoid main() {}",
    "rcall": "#extension GL_EXT_ray_tracing : require\nvoid main() {}",
    "mesh": "#extension GL_EXT_mesh_shader : require\nlayout(local_size_x = 1) in;\n"
            "layout(triangles, max_vertices = 3, max_primitives = 1) out; void main() {}",
    "task": "#extension GL_EXT_mesh_shader : require\nlayout(local_size_x = 1) in; void main() {}",
}


def warm_up() -> dict[str, float]:
    """Import what a build imports and build glslang's tables for every
    stage, in this process, before any fork."""
    import concurrent.futures.thread  # noqa: F401
    import difflib  # noqa: F401
    import multiprocessing.connection  # noqa: F401
    import tempfile
    import tomllib  # noqa: F401

    import rich.progress  # noqa: F401  (a build on a terminal shows a progress bar)

    from .. import cli  # noqa: F401
    from .. import config, procpool  # noqa: F401
    from ..builder import index, outputs, plan, runner, workers  # noqa: F401
    from ..cache import manage  # noqa: F401
    from ..cli import build  # noqa: F401
    from ..compile import ShaderCompiler

    times: dict[str, float] = {}
    start = time.perf_counter()
    compiler = ShaderCompiler()
    compiler.warm()
    times["load_s"] = time.perf_counter() - start
    with tempfile.TemporaryDirectory(prefix="himalaya-shaderc-warm-") as d:
        for version in (450, 460):
            for stage, body in WARM.items():
                p = Path(d) / f"warm{version}.{stage}"
                p.write_text(f"#version {version}\n{body}\n")
                compiler.compile_from_file(p)    # a stage a version lacks just fails
        times["tables_s"] = time.perf_counter() - start
        warm_build(Path(d))
    times["warm_s"] = time.perf_counter() - start
    return times


def warm_build(folder: Path) -> None:
    """One small build under ``folder``, cold then no-op, each with and
    without --json, so that what a build does the first time in a process
    (lazy imports, the regular expressions' cache, click's first parse, and
    in a fork the copy-on-write of every page a build touches) is done
    before a request, not during it. It leaves no state a later build could
    see: the paths display() memoised are dropped, it runs on threads (too
    few misses to fork workers) and joins them, and the caller deletes
    ``folder``."""
    import contextlib
    import threading

    from ..cli import main
    from ..paths import forget_paths

    tree = folder / "warm-tree"
    (tree / "s").mkdir(parents=True)
    (tree / "s/h.glsl").write_text("#define X 1.0\n")
    (tree / "s/a.frag").write_text('#version 450\n#include "h.glsl"\n'
                                   "layout(location = 0) out vec4 o; void main() { o = vec4(X); }\n")
    (tree / "s/b.comp").write_text("#version 450\nlayout(local_size_x = 1) in; void main() {}\n")
    sink = io.StringIO()
    with contextlib.redirect_stdout(sink), contextlib.redirect_stderr(sink):
        for extra in ([], [], ["--json"], ["--json"]):
            try:
                main(["build", str(tree / "s"), "-o", str(tree / "o"), "--cache-dir", str(tree / "c"), "-q",
                      "-j", "2", *extra], standalone_mode=False)
            except SystemExit:
                pass
    forget_paths()
    if threading.active_count() != 1:
        raise RuntimeError("the warm-up build left threads running; a fork would copy them")
