"""What a pipeline's requirements say beyond its needs: which key of its
table asks for a requirement (where a device-decided verdict points), and
what the file's ``enables`` leaves out."""
from __future__ import annotations

from . import enums
from .features import Needs, requirement_names
from .model import PipelineDesc


def not_enabled(needs: Needs, enables: frozenset[str]) -> list[str]:
    """The features and extensions ``needs`` asks for that a renderer
    enabling ``enables`` does not (an extension Vulkan 1.4 made core counts
    as enabled by its 1.4 feature too)."""
    from .vulkan.vk14 import PROMOTED_1_4

    return sorted(k for k in needs.features | needs.extensions
                  if k not in enables and PROMOTED_1_4.get(k, k) not in enables)


def need_key(p: PipelineDesc, key: str) -> str:
    """The TOML key of ``p`` that asks for requirement ``key``: where a
    verdict the device decides points (a shader's own need: its table)."""
    if key.startswith("samples:"):       # a sample-count set's expansion requires its count
        return "samples"
    if key.startswith("format:"):        # a swapchain expansion requires its format
        return "color_formats" if key.startswith("format:color:") else "depth_format"
    if key in p.requires or "!" + key in p.requires:
        return "requires"
    if key.startswith("ray_recursion:"):
        return "max_recursion_depth"
    for state in getattr(p, "dynamic_states", ()):
        if key in enums.DYNAMIC_STATE_NEEDS.get(state, ()):
            return "dynamic_states"
    return "name"


def requirement_name(key: str) -> str:
    """The name ``requires`` and ``enables`` write for a requirement key."""
    if key.startswith("VK_"):
        return key
    return next((n for n, k in requirement_names().items() if k == key), key)
