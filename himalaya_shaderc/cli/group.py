"""The click group: the commands of ``COMMANDS``, each imported when asked for."""
from __future__ import annotations

import importlib

import click

from .. import __version__
from . import COMMANDS, EXIT_TABLE, Interrupted

# Each command's short help, which the group's --help lists, so that it
# imports no command's module (tests/test_startup.py checks that each
# command's own short_help is this one).
COMMAND_HELP = {
    "build": "Compile every shader under SRC (default shaders/) to SPIR-V.",
    "cache": "Inspect and bound the shader cache.",
    "pipelines": "Prove every pipeline of a TOML file builds on a Vulkan device.",
    "reflect": "Bindings, push constants, inputs and outputs of every shader.",
    "watch": "Build SRC, then rebuild what each change affects until Ctrl-C.",
}


class _LazyGroup(click.Group):
    """Imports a command's module when the command is asked for.
    ``pipelines init`` is a command of its own: ``pipelines`` takes a file
    argument, so it cannot be a click group."""

    listing = False     # formatting --help: a command not imported yet is its COMMAND_HELP

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(COMMANDS)

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        if self.listing and cmd_name in COMMAND_HELP and cmd_name not in self.commands:
            return click.Command(cmd_name, short_help=COMMAND_HELP[cmd_name])
        if cmd_name in COMMANDS and cmd_name not in self.commands:
            importlib.import_module(f"{__package__}.{COMMANDS[cmd_name]}")
        return super().get_command(ctx, cmd_name)

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        self.listing = True
        try:
            super().format_commands(ctx, formatter)
        finally:
            self.listing = False

    def invoke(self, ctx: click.Context) -> object:
        try:
            return super().invoke(ctx)
        except KeyboardInterrupt as e:      # past click's main, which would print a blank line first
            raise Interrupted() from e

    def resolve_command(self, ctx, args):  # type: ignore[no-untyped-def]
        if args[:2] == ["pipelines", "init"]:
            from .reflect import pipelines_init

            return "pipelines init", pipelines_init, args[2:]
        return super().resolve_command(ctx, args)


@click.group(cls=_LazyGroup, context_settings={"help_option_names": ["-h", "--help"]}, epilog=EXIT_TABLE)
@click.version_option(__version__, prog_name="himalaya-shaderc")
def main() -> None:
    """A GLSL to SPIR-V build and cache tool for Vulkan renderers."""
