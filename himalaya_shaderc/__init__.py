"""himalaya-shaderc: a GLSL to SPIR-V build and cache tool for Vulkan renderers.

The public names are imported on first use (PEP 562), so a command that
needs none of them (a no-op build, ``--help``) does not pay for the
compiler and cache modules."""
from __future__ import annotations

from ._lazy import lazy_exports

TYPE_CHECKING = False     # not typing's: importing typing would slow every command's start

__version__ = "0.1.0"

_PUBLIC = {"ShaderCompiler": ".compile", "CompileOptions": ".compile.types", "CompileResult": ".compile.types",
           "Diagnostic": ".compile.types", "CachedShaderCompiler": ".cache.compiler", "ShaderStage": ".stages"}

__all__ = ["ShaderCompiler", "CachedShaderCompiler", "CompileOptions", "CompileResult", "Diagnostic",
           "ShaderStage", "__version__"]

if TYPE_CHECKING:
    from typing import Any

    from .cache.compiler import CachedShaderCompiler
    from .compile import ShaderCompiler
    from .compile.types import CompileOptions, CompileResult, Diagnostic
    from .stages import ShaderStage


__getattr__, __dir__ = lazy_exports(globals(), _PUBLIC)
