"""Shader binding table arithmetic over extreme device limits."""
from __future__ import annotations

import pytest
from hypothesis import given, settings, strategies as st

from himalaya_shaderc.pipelines.sbt import SBTError, SBTLimits, align_up, fill_sbt, layout_sbt

POW2 = st.sampled_from([1 << i for i in range(0, 9)])              # 1 .. 256
BASE = st.sampled_from([1 << i for i in range(0, 17)])             # 1 .. 65536


@pytest.mark.slow
@settings(max_examples=3000, deadline=None)
@given(handle=st.integers(8, 64), align=POW2, base=BASE, max_stride=st.sampled_from([64, 4096, 16384, 1 << 20]),
       miss=st.integers(0, 40), hit=st.integers(0, 40), call=st.integers(0, 40), data=st.integers(0, 64))
def test_regions_aligned_disjoint_and_within_stride(handle: int, align: int, base: int, max_stride: int, miss: int,
                                                    hit: int, call: int, data: int) -> None:
    limits = SBTLimits(handle, align, base, max_stride)
    stride = align_up(handle + data, align)
    if stride > max_stride or align_up(stride, base) > max_stride:
        with pytest.raises(SBTError, match="maxShaderGroupStride"):
            layout_sbt(limits, 1, miss, hit, call, data)
        return
    layout = layout_sbt(limits, 1, miss, hit, call, data)
    spans = []
    for r in layout.regions:
        if not r.count:
            assert r.size == 0 and r.stride == 0
            continue
        assert r.offset % base == 0, r
        assert r.stride % align == 0 and r.stride >= handle + data and r.stride <= max_stride
        assert r.size >= r.stride * r.count
        spans.append((r.offset, r.offset + r.size))
    raygen = layout.region("raygen")
    assert raygen.size == raygen.stride            # VUID-vkCmdTraceRaysKHR-size-04023
    spans.sort()
    for (a0, a1), (b0, _) in zip(spans, spans[1:]):
        assert a1 <= b0, spans                     # no overlap
    assert layout.total_size >= spans[-1][1]
    # every handle lands at its record, nothing else is written
    handles = bytes(range(256)) * ((handle * (1 + miss + hit + call)) // 256 + 1)
    table = fill_sbt(layout, handles, handle)
    for r in layout.regions:
        for i in range(r.count):
            g = r.first_group + i
            assert table[r.offset + i * r.stride:][:handle] == handles[g * handle:(g + 1) * handle]


@pytest.mark.parametrize("limits,match", [
    (SBTLimits(32, 3, 32, 4096), "handle alignment of 3"),
    (SBTLimits(32, 16, 48, 4096), "base alignment of 48"),
    (SBTLimits(0, 16, 32, 4096), "handle size of 0"),
    (SBTLimits(64, 64, 65536, 4096), "raygen record"),
])
def test_impossible_limits_are_clear_errors(limits: SBTLimits, match: str) -> None:
    with pytest.raises(SBTError, match=match):
        layout_sbt(limits, 1, 2, 1)


def test_lavapipe_layout() -> None:
    # lavapipe: handle 32, handle alignment 16, base alignment 32 (../shared/notes/vulkan-python.md)
    layout = layout_sbt(SBTLimits(32, 16, 32, 16384), 1, 2, 1)
    assert layout.to_json() == {
        "raygen": {"offset": 0, "stride": 32, "size": 32, "groups": 1},
        "miss": {"offset": 32, "stride": 32, "size": 64, "groups": 2},
        "hit": {"offset": 96, "stride": 32, "size": 32, "groups": 1},
        "callable": {"offset": 0, "stride": 0, "size": 0, "groups": 0}}
    # a typical desktop GPU: base alignment 64
    layout = layout_sbt(SBTLimits(32, 32, 64, 4096), 1, 2, 1)
    assert [(r.offset, r.size) for r in layout.regions if r.count] == [(0, 64), (64, 64), (128, 64)]


def test_raygen_count_must_be_one() -> None:
    with pytest.raises(SBTError, match="exactly one raygen"):
        layout_sbt(SBTLimits(32, 16, 32, 4096), 0, 1, 1)
