"""Click options generated from the option table (``himalaya_shaderc.options``)."""
from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, TypeVar

import click

from ..options import BUILD_CLI, BY_KEY, Option

F = TypeVar("F", bound=Callable[..., Any])


def click_param(option: Option, help: str | None = None) -> Callable[[F], F]:
    """The click argument or option of one table row; ``help`` replaces the
    row's help for a command that says it differently."""
    kind = option.cli
    if kind == "argument":
        return click.argument(option.key, nargs=-1, type=click.Path(path_type=Path))
    kw: dict[str, Any] = {"help": option.help_text(help)}
    if option.metavar:
        kw["metavar"] = option.metavar
    if kind == "path":
        kw["type"] = click.Path(path_type=Path)
    elif kind == "paths":
        kw.update(multiple=True, type=click.Path(path_type=Path))
    elif kind == "texts":
        kw["multiple"] = True
    elif kind == "choice":
        kw["type"] = click.Choice(option.choices)
    elif kind == "count":
        kw["type"] = click.IntRange(min=1)
    elif kind == "switch":
        kw["default"] = None
    elif kind == "flag":
        kw.update(is_flag=True, default=None)     # unset: the config file decides
    elif kind == "output":
        kw["is_flag"] = True
    elif kind != "text":
        raise ValueError(f"option {option.key}: unknown command-line kind {kind!r}")
    return click.option(*option.flags, option.key, **kw)


def table_options(*keys: str, **helps: str) -> Callable[[F], F]:
    """The click options of these table rows, in this order (``helps``:
    a command's own help for some of them)."""
    params = [click_param(BY_KEY[k], helps.get(k)) for k in keys]

    def decorate(f: F) -> F:
        for p in reversed(params):
            f = p(f)
        return f

    return decorate


# build, watch and reflect: every row the command line takes
common_build_options = table_options(*(o.key for o in BUILD_CLI))
