"""ShaderCompiler: one interface over the engines, plus optimisation and
validation, which are shared so both engines give the same bytes."""
from __future__ import annotations

import os
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import EnvironmentError_
from ..options import DEFAULT_ENGINE
from ..stages import ShaderStage, stage_of
from .includer import FileIncluder, SourceError, read_source
from .types import CompileOptions, CompileResult, Diagnostic

if TYPE_CHECKING:
    from .engine import Engine

__all__ = ["ShaderCompiler", "CompileOptions", "CompileResult", "Diagnostic", "FileIncluder"]


class ShaderCompiler:
    """Compiles GLSL files to validated SPIR-V with one engine.

    ``engine`` is "glslang" (in-process, default) or "glslangValidator".
    With ``fallback`` the in-process engine falls back to glslangValidator
    when it cannot load; ``warnings`` then says why.
    """

    def __init__(self, options: CompileOptions | None = None, engine: str = DEFAULT_ENGINE,
                 fallback: bool = True) -> None:
        # imported here, not at module level: engine imports this package's
        # modules, so a module-level import would be an import-time cycle
        from .engine import load_engine

        self.options = options or CompileOptions()
        self.warnings: list[str] = []
        try:
            self.engine: Engine = load_engine(engine)
        except EnvironmentError_ as e:
            if engine != "glslang" or not fallback:
                raise
            self.engine = load_engine("glslangValidator")
            self.warnings.append(f"in-process glslang unavailable ({e.message}); using glslangValidator")
        from .spirv_tools import spirv_tools

        self.tools = spirv_tools()
        self.warnings += self.tools.warnings
        roots = list(self.options.include_roots)
        self.includer = FileIncluder(roots, roots)
        self._lock = threading.Lock()

    @property
    def identity(self) -> str:
        """Engine, optimiser and validator versions: part of every cache key."""
        return f"{self.engine.name}|{self.engine.version}|{self.tools.version}"

    def warm(self) -> None:
        """Load the engine's and SPIRV-Tools' libraries now (before a fork)."""
        self.engine.warm()
        self.tools.warm()

    def compile_from_file(self, path: str | Path, stage: ShaderStage | str | None = None,
                          text: bytes | None = None, options: CompileOptions | None = None) -> CompileResult:
        """Compile one file (with ``options`` instead of the compiler's own,
        e.g. extra defines for one variant). Returns a CompileResult whose
        ``spirv`` is empty on failure, with the reasons in ``diagnostics``."""
        opts = options or self.options
        start = time.perf_counter()
        source = Path(os.path.abspath(path))      # as typed: diagnostics name it through a symlinked folder
        st = ShaderStage(stage) if stage is not None else stage_of(source)
        if st is None:
            return self._fail(source, ShaderStage.VERTEX, start,
                              "unknown shader extension: name the file <name>.<stage> or <name>.<stage>.glsl "
                              "with a stage of vert frag comp geom tesc tese rgen rchit rahit rmiss rint rcall mesh task")
        try:
            data = text if text is not None else read_source(source)
        except SourceError as e:
            return self._fail(source, st, start, e.message, e.line)
        includer = self._includer(source, opts)
        fe = self.engine.compile(source, data, st, opts, includer)
        # glslang repeats some messages (a shader log and a link log): each once
        diags = list({(d.file, d.line, d.severity, d.message): d for d in fe.diagnostics}.values())
        spirv = b""
        back_end_failed = fe.spirv is not None
        if fe.spirv is not None:
            opt, err = self.tools.optimize(fe.spirv, opts.target_env, opts.effective_optimize)
            if opt is None:
                diags.append(Diagnostic(str(source), None, "error", f"SPIR-V optimizer failed: {err}"))
            else:
                bad = self.tools.validate(opt, opts.target_env)
                if bad:
                    diags.append(Diagnostic(str(source), None, "error", f"invalid SPIR-V: {bad}"))
                else:
                    spirv, back_end_failed = opt, False
        _attach_source_lines(diags)
        return CompileResult(source, st, spirv, diags, fe.includes, fe.probes, time.perf_counter() - start,
                             back_end_failed=back_end_failed, read=fe.read)

    def dependencies(self, source: Path, stage: ShaderStage, text: bytes,
                     options: CompileOptions | None = None) -> tuple[list[Path], list[Path]]:
        """The includes and probes a compile of ``text`` (read from
        ``source``) would record, from a fresh preprocess where the engine
        has one."""
        opts = options or self.options
        return self.engine.dependencies(source, text, stage, opts, self._includer(source, opts))

    def _includer(self, source: Path, opts: CompileOptions) -> FileIncluder:
        """The includer of ``opts``' include roots (a job's own may differ
        from the compiler's: plan.job_options); with none, the source's folder."""
        if opts.include_roots != self.options.include_roots and opts.include_roots:
            roots = list(opts.include_roots)
            return FileIncluder(roots, roots)
        return self.includer if self.includer.roots else FileIncluder([source.parent])

    def _fail(self, source: Path, stage: ShaderStage, start: float, message: str,
              line: int | None = None) -> CompileResult:
        diag = Diagnostic(str(source), line, "error", message)
        _attach_source_lines([diag])
        return CompileResult(source, stage, b"", [diag], [], [], time.perf_counter() - start)


def _attach_source_lines(diags: list[Diagnostic]) -> None:
    cache: dict[str, list[str]] = {}
    for d in diags:
        if d.file is None or d.line is None or d.source_line is not None:
            continue
        if d.file not in cache:
            try:
                cache[d.file] = Path(d.file).read_text("utf-8", "replace").splitlines()
            except OSError:
                cache[d.file] = []
        lines = cache[d.file]
        if 0 < d.line <= len(lines):
            d.source_line = lines[d.line - 1]
