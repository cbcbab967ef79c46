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
