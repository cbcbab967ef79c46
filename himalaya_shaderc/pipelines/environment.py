"""The environment fingerprint: what decides which Vulkan driver and layer
a run gets, so that a recorded driver identity can be trusted without
starting the driver."""
from __future__ import annotations

import glob
import json
import os
from pathlib import Path
from typing import Any

import xxhash

from .. import __version__


def _stat_sig(path: str) -> list[Any]:
    try:
        st = os.stat(path)
        return [path, st.st_size, st.st_mtime_ns]
    except OSError:
        return [path, None]


def environment_fingerprint(device: str) -> str:
    """A digest of everything that decides which driver and layer a run
    gets: ICD and layer manifests and the libraries they name, the loader,
    the Vulkan and Mesa environment variables. Equal fingerprints mean the
    driver identity recorded last time still holds."""
    parts: list[Any] = [device, __version__]
    dirs = ["/usr/share/vulkan", "/etc/vulkan", "/usr/local/share/vulkan", os.path.expanduser("~/.local/share/vulkan")]
    for d in dirs:
        for manifest in sorted(glob.glob(f"{d}/*/*.json")):
            parts.append(_stat_sig(manifest))
            try:
                data = json.loads(Path(manifest).read_bytes())
                lib = (data.get("ICD") or data.get("layer") or {}).get("library_path")
                if lib:
                    parts.append(_stat_sig(lib if os.path.isabs(lib) else os.path.join(os.path.dirname(manifest), lib)))
            except (OSError, ValueError, AttributeError):
                pass
    for name in ("/lib/x86_64-linux-gnu/libvulkan.so.1", "/usr/lib/x86_64-linux-gnu/libvulkan.so.1"):
        parts.append(_stat_sig(os.path.realpath(name)))
    parts.append(sorted((k, v) for k, v in os.environ.items()
                        if k.startswith(("VK_", "MESA_", "LP_", "GALLIUM_", "__GLX", "NVIDIA_")) or k == "LD_LIBRARY_PATH"))
    return xxhash.xxh3_128_hexdigest(json.dumps(parts, sort_keys=True, default=str).encode())
