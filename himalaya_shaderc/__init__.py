"""himalaya-shaderc: a GLSL to SPIR-V build and cache tool for Vulkan renderers."""
__version__ = "0.1.0"

from .compile import CompileOptions, CompileResult, Diagnostic, ShaderCompiler  # noqa: E402
from .cache import CachedShaderCompiler  # noqa: E402
from .stages import ShaderStage  # noqa: E402

__all__ = ["ShaderCompiler", "CachedShaderCompiler", "CompileOptions", "CompileResult", "Diagnostic",
           "ShaderStage", "__version__"]
