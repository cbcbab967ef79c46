"""Shader binding table arithmetic over extreme device limits."""
from __future__ import annotations

import itertools
import random

import pytest
from hypothesis import given, settings, strategies as st

from himalaya_shaderc.pipelines.sbt import SBTError, SBTLimits, align_up, fill_sbt, layout_sbt



def check_layout(handle: int, align: int, base: int, max_stride: int, miss: int, hit: int, call: int,
                 data: int) -> None:
    """One case: the layout fails only on maxShaderGroupStride, or every
    region is aligned, within the stride, disjoint, and the filled table
    has every handle at its record."""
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


ALIGNS = [1 << i for i in range(0, 9)]                  # 1 .. 256
BASES = [1 << i for i in range(0, 17)]                  # 1 .. 65536
STRIDES = [64, 4096, 16384, 1 << 20]


def test_regions_aligned_disjoint_and_within_stride() -> None:
    """Every combination of alignment, base alignment and maximum stride,
    each with the smallest, a middle and the largest handle and record
    data, and group counts that include none, one and many."""
    rng = random.Random(5)
    cases = 0
    for align, base, max_stride in itertools.product(ALIGNS, BASES, STRIDES):
        for handle, data in itertools.product((8, 32, 64), (0, 24, 64)):
            miss, hit, call = (rng.choice((0, 1, rng.randint(2, 40), 40)) for _ in range(3))
            try:
                check_layout(handle, align, base, max_stride, miss, hit, call, data)
            except AssertionError as e:
                raise AssertionError(f"handle={handle} align={align} base={base} max_stride={max_stride} "
                                     f"miss={miss} hit={hit} call={call} data={data}: {e}") from e
            cases += 1
    assert cases == len(ALIGNS) * len(BASES) * len(STRIDES) * 9


@pytest.mark.slow
@settings(max_examples=300, deadline=None)
@given(handle=st.integers(8, 64), align=st.sampled_from(ALIGNS), base=st.sampled_from(BASES),
       max_stride=st.sampled_from(STRIDES), miss=st.integers(0, 40), hit=st.integers(0, 40), call=st.integers(0, 40),
       data=st.integers(0, 64))
def test_random_counts_handles_and_record_data(handle: int, align: int, base: int, max_stride: int, miss: int,
                                               hit: int, call: int, data: int) -> None:
    check_layout(handle, align, base, max_stride, miss, hit, call, data)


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
