"""The build's progress bar on a narrow terminal: the done/total count stays,
the rate goes first, then the time left, the bar, the word."""
from __future__ import annotations

import io

import pytest


def render(width: int) -> str:
    from rich.console import Console

    from himalaya_shaderc.cli import build, output

    console = Console(width=width, file=io.StringIO(), force_terminal=True, color_system=None)
    output.live_console = console
    try:
        bar = build._bar()
    finally:
        output.live_console = None
    bar.add_task("compiling", total=345, completed=120, rate="123 shaders/s")
    console.print(bar.get_renderable())
    return console.file.getvalue()


def test_wide_shows_everything():
    line = render(120)
    assert "compiling" in line and "━" in line and "120/345" in line and "123 shaders/s" in line and "ETA" in line


@pytest.mark.parametrize("width", [50, 40])
def test_narrow_keeps_the_count_and_drops_the_rate_first(width):
    line = render(width)
    assert "120/345" in line, line
    assert "shaders/s" not in line, line
    assert len(line.rstrip("\n")) <= width, line


def test_a_rate_is_shown_where_it_fits():
    assert "123 shaders/s" in render(80)


def test_very_narrow_keeps_only_the_count():
    line = render(12)
    assert line.strip() == "120/345", line
