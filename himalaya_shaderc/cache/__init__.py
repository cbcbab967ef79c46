"""The content-hash cache: key, .meta sidecars, memory and disk tiers."""
from .key import FORMAT_VERSION, cache_key
from .store import CachedShaderCompiler, DiskCache

__all__ = ["FORMAT_VERSION", "cache_key", "CachedShaderCompiler", "DiskCache"]
