"""A package's public names imported on first use (PEP 562)."""
from __future__ import annotations

import importlib

TYPE_CHECKING = False     # not typing's: this runs at every command's start
if TYPE_CHECKING:
    from typing import Any, Callable


def lazy_exports(namespace: dict[str, Any], public: dict[str, str]) -> tuple[Callable[[str], Any],
                                                                             Callable[[], list[str]]]:
    """The module ``__getattr__`` and ``__dir__`` of a package whose
    ``namespace`` (its ``globals()``) offers each name of ``public`` from the
    submodule mapped to it (relative to the package); a name is imported
    once, then kept in the namespace."""
    package = namespace["__name__"]

    def __getattr__(name: str) -> Any:
        module = public.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(module, package), name)
        namespace[name] = value
        return value

    def __dir__() -> list[str]:
        return sorted(set(namespace) | set(public))

    return __getattr__, __dir__
