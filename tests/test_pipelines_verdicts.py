"""Wrong verdicts found by describing a real renderer's pipelines: each test
here failed before its fix. Runs on lavapipe with the validation layer
(CI installs both; nothing skips)."""
from __future__ import annotations

import json
from pathlib import Path

from conftest import cli


def run_json(project: Path, *args: str, rc: int | None = None, env: dict[str, str] | None = None) -> dict:
    p = cli("pipelines", "shaders/pipelines.toml", "--json", *args, cwd=project, env=env, check_rc=rc)
    return json.loads(p.stdout)


def by_name(doc: dict) -> dict[str, dict]:
    return {p["name"]: p for p in doc["pipelines"]}


def edit(project: Path, old: str, new: str, count: int = 1) -> None:
    path = project / "shaders" / "pipelines.toml"
    text = path.read_text()
    assert old in text, old
    path.write_text(text.replace(old, new, count))


FORWARD_PUSH = 'push_constants = [{ stages = ["vertex", "fragment"], offset = 0, size = 68 }]\nvertex_bindings'


def test_two_colour_attachments_of_one_format_are_accepted(project: Path) -> None:
    edit(project, 'name = "forward"', 'name = "forward"\ncolor_formats = ["r16g16b16a16_sfloat", "r16g16b16a16_sfloat"]')
    edit(project, 'color_formats = ["r16g16b16a16_sfloat"]\ndepth_format = "d32_sfloat"\ndepth_compare_op',
         'depth_format = "d32_sfloat"\ndepth_compare_op')
    doc = by_name(run_json(project, "--only", "forward", rc=0))
    assert doc["forward"]["status"] == "ok", doc["forward"]


def test_per_stage_push_constant_ranges_cover_what_each_stage_uses(project: Path) -> None:
    # forward.vert reads pc.model (bytes 0..64), forward.frag pc.material_index (64..68)
    edit(project, FORWARD_PUSH, 'push_constants = [{ stages = ["vertex"], offset = 0, size = 64 }, '
                                '{ stages = ["fragment"], offset = 64, size = 4 }]\nvertex_bindings')
    doc = by_name(run_json(project, "--only", "forward", rc=0))
    assert doc["forward"]["status"] == "ok", doc["forward"]


def test_push_constant_member_outside_its_stage_range_fails(project: Path) -> None:
    # the fragment stage's material_index (64..68) is not in the fragment range
    edit(project, FORWARD_PUSH, 'push_constants = [{ stages = ["vertex"], offset = 0, size = 68 }, '
                                '{ stages = ["fragment"], offset = 0, size = 64 }]\nvertex_bindings')
    res = by_name(run_json(project, "--only", "forward", rc=1))["forward"]
    assert res["status"] == "failed"
    assert [m["message"] for m in res["messages"] if m["vuid"] == "himalaya-shaderc-interface"] == [
        "forward.frag: the fragment stage reads push constant member 1 at bytes 64..68, but the "
        "pipeline's push-constant ranges for fragment cover 0..64"], res
    # a debug build keeps the member's name
    res = by_name(run_json(project, "--only", "forward", "--profile", "debug", rc=1))["forward"]
    assert "forward.frag: the fragment stage reads push constant member 1 ('material_index') at bytes 64..68" in \
        res["messages"][0]["message"], res
