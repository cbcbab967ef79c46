"""The group's ``--help``, printed without importing click.

Listing the commands is the most common first command, and importing
click costs more than the interpreter's own start. This is the text click
renders for the group at 80 columns or more (its widest layout);
tests/test_startup.py holds the two equal, so a change to a command's
first help paragraph, an option of the group or the exit table fails there
until this text follows. Anything else (a narrower terminal, ``python -m``,
another program name) goes through click.
"""
from __future__ import annotations

import os
import sys

from ..errors import EXIT_CODES

PROG = "himalaya-shaderc"

_HEAD = f"""\
Usage: {PROG} [OPTIONS] COMMAND [ARGS]...

  A GLSL to SPIR-V build and cache tool for Vulkan renderers.

Options:
  --version   Show the version and exit.
  -h, --help  Show this message and exit.

Commands:
  build      Compile every shader under SRC (default shaders/) to SPIR-V.
  cache      Inspect and bound the shader cache.
  pipelines  Prove every pipeline of a TOML file builds on a Vulkan device.
  reflect    Bindings, push constants, inputs and outputs of every shader.
  watch      Build SRC, then rebuild what each change affects until Ctrl-C.

  Exit codes:
"""


def text() -> str:
    """The whole --help, as click prints it (with its final newline)."""
    return _HEAD + "".join(f"    {code}  {what}\n" for code, what in EXIT_CODES.items())


def _columns() -> int:
    """The terminal width as shutil.get_terminal_size, which click asks, finds it."""
    try:
        columns = int(os.environ.get("COLUMNS", "0"))
    except ValueError:
        columns = 0
    if columns <= 0:
        try:
            columns = os.get_terminal_size(sys.__stdout__.fileno()).columns  # type: ignore[union-attr]
        except (AttributeError, ValueError, OSError):
            columns = 0
    return columns or 80


def applies(argv: list[str]) -> bool:
    """Whether ``argv`` asks for the group's help in the layout above: the
    console script by its own name (click names the program after argv[0],
    or ``python -m`` for a module), and 80 columns or more."""
    main = sys.modules.get("__main__")
    return (argv[1:] in (["--help"], ["-h"]) and os.path.basename(argv[0]) == PROG
            and getattr(main, "__package__", None) in (None, "") and _columns() >= 80)
