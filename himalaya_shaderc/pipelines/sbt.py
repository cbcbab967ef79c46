"""Shader binding table layout: the alignment arithmetic, free of Vulkan.

Group handles are laid out region by region (raygen, miss, hit, callable).
Each region starts at a multiple of ``shaderGroupBaseAlignment``; inside a
region the stride is the handle size rounded up to
``shaderGroupHandleAlignment``; the raygen region's size must equal its
stride (VUID-vkCmdTraceRaysKHR-size-04023). Everything is checked against
``maxShaderGroupStride``.
"""
from __future__ import annotations

import dataclasses

from ..errors import SBTError

REGIONS = ("raygen", "miss", "hit", "callable")


@dataclasses.dataclass(frozen=True)
class SBTLimits:
    handle_size: int
    handle_alignment: int
    base_alignment: int
    max_stride: int


@dataclasses.dataclass(frozen=True)
class Region:
    name: str
    offset: int        # bytes from the start of the buffer
    stride: int
    size: int
    first_group: int   # index of its first group in the pipeline's group list
    count: int


@dataclasses.dataclass(frozen=True)
class SBTLayout:
    regions: tuple[Region, ...]
    total_size: int

    def region(self, name: str) -> Region:
        return next(r for r in self.regions if r.name == name)

    def to_json(self) -> dict[str, dict[str, int]]:
        return {r.name: {"offset": r.offset, "stride": r.stride, "size": r.size, "groups": r.count}
                for r in self.regions}


def align_up(value: int, alignment: int) -> int:
    return (value + alignment - 1) // alignment * alignment


def _power_of_two(n: int) -> bool:
    return n > 0 and n & (n - 1) == 0


def layout_sbt(limits: SBTLimits, raygen: int, miss: int, hit: int, callable_: int = 0,
               record_data: int = 0) -> SBTLayout:
    """Offsets, strides and sizes of the four regions for the given group
    counts, with ``record_data`` bytes of shader-record data after each
    handle. Raises SBTError when the limits make it impossible."""
    if raygen != 1:
        raise SBTError(f"a ray tracing pipeline needs exactly one raygen group, not {raygen}")
    for name, v in (("handle alignment", limits.handle_alignment), ("base alignment", limits.base_alignment)):
        if not _power_of_two(v):
            raise SBTError(f"device reports a {name} of {v}, which is not a power of two")
    if limits.handle_size <= 0:
        raise SBTError(f"device reports a group handle size of {limits.handle_size}")
    if min(miss, hit, callable_, record_data) < 0:
        raise SBTError("group counts and record data cannot be negative")
    stride = align_up(limits.handle_size + record_data, limits.handle_alignment)
    if stride > limits.max_stride:
        raise SBTError(f"a shader group record of {stride} bytes (handle {limits.handle_size} + data "
                       f"{record_data}, aligned to {limits.handle_alignment}) exceeds the device's "
                       f"maxShaderGroupStride of {limits.max_stride}")
    regions = []
    offset = 0
    first = 0
    for name, count in zip(REGIONS, (raygen, miss, hit, callable_)):
        if name == "raygen":
            size = align_up(stride, limits.base_alignment)
            region_stride = size   # raygen: size == stride
            if region_stride > limits.max_stride:
                raise SBTError(f"the raygen record of {region_stride} bytes (aligned to the base alignment "
                               f"{limits.base_alignment}) exceeds maxShaderGroupStride {limits.max_stride}")
        else:
            size = align_up(stride * count, limits.base_alignment) if count else 0
            region_stride = stride if count else 0
        offset = align_up(offset, limits.base_alignment)
        regions.append(Region(name, offset if count else 0, region_stride, size, first, count))
        offset += size
        first += count
    return SBTLayout(tuple(regions), offset)


def fill_sbt(layout: SBTLayout, handles: bytes, handle_size: int) -> bytes:
    """The table's bytes: each group's handle copied to its record.
    ``handles`` holds every group's handle, in group order."""
    out = bytearray(layout.total_size)
    for r in layout.regions:
        for i in range(r.count):
            g = r.first_group + i
            src = handles[g * handle_size:(g + 1) * handle_size]
            pos = r.offset + i * r.stride
            out[pos:pos + handle_size] = src
    return bytes(out)
