"""A variant's names and the define order: one owner (himalaya_shaderc.variant)."""
from __future__ import annotations

from pathlib import Path

from himalaya_shaderc.variant import define_key, label, ordered, output_tag


def test_the_define_order_is_by_name_then_value_no_value_first() -> None:
    defs = (("B", "2"), ("A", "x"), ("B", None), ("A", "1"))
    assert ordered(defs) == (("A", "1"), ("A", "x"), ("B", None), ("B", "2"))
    assert sorted([["B", None], ["A", "1"]], key=define_key) == [["A", "1"], ["B", None]]   # records as lists


def test_both_names_of_a_variant_follow_the_define_order() -> None:
    defs = (("B", None), ("A", "1"))
    assert output_tag(defs) == ".A-1.B"
    assert label("post/bloom.comp.glsl", defs) == "post/bloom.comp.glsl[A=1,B]"
    assert label("post/bloom.comp.glsl", ()) == "post/bloom.comp.glsl"
    assert output_tag(()) == ""


def test_a_pipeline_shader_and_a_build_job_name_a_variant_alike(tmp_path: Path) -> None:
    from himalaya_shaderc.builder.plan import ShaderJob
    from himalaya_shaderc.pipelines.model import ShaderRef
    from himalaya_shaderc.stages import ShaderStage

    defs = (("A", "1"), ("B", None))
    ref = ShaderRef(tmp_path / "x.frag", "x.frag", ShaderStage.FRAGMENT, defs)
    job = ShaderJob(tmp_path / "x.frag", tmp_path, "x.frag", ShaderStage.FRAGMENT, defs)
    assert ref.variant == "x.frag[A=1,B]"
    assert job.output_rel == "x.frag.A-1.B.spv"
