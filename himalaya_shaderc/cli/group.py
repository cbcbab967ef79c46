"""The click group: the commands of ``COMMANDS``, each imported when asked for."""
from __future__ import annotations

import importlib

import click

from .. import __version__
from . import COMMANDS, EXIT_TABLE


class _LazyGroup(click.Group):
    """Imports a command's module when the command is asked for.
    ``pipelines init`` is a command of its own: ``pipelines`` takes a file
    argument, so it cannot be a click group."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(COMMANDS)

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        if cmd_name in COMMANDS and cmd_name not in self.commands:
            importlib.import_module(f"{__package__}.{COMMANDS[cmd_name]}")
        return super().get_command(ctx, cmd_name)

    def resolve_command(self, ctx, args):  # type: ignore[no-untyped-def]
        if args[:2] == ["pipelines", "init"]:
            from .reflect import pipelines_init

            return "pipelines init", pipelines_init, args[2:]
        return super().resolve_command(ctx, args)


@click.group(cls=_LazyGroup, context_settings={"help_option_names": ["-h", "--help"]}, epilog=EXIT_TABLE)
@click.version_option(__version__, prog_name="himalaya-shaderc")
def main() -> None:
    """A GLSL to SPIR-V build and cache tool for Vulkan renderers."""
