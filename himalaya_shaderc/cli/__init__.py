"""The click group. Only cli/ prints, colours and exits. A subcommand's
module is imported only when that command runs (or ``--help`` lists them
all), and imports its heavy modules lazily itself."""
from __future__ import annotations

import importlib
import sys

import click

from .. import __version__
from ..errors import EXIT_CODES, EXIT_FAILED, EXIT_INTERRUPTED

# every command's --help epilog; "\b" keeps click from rewrapping it
EXIT_TABLE = "\b\nExit codes:\n" + "\n".join(f"  {code}  {text}" for code, text in EXIT_CODES.items())


# command name -> the module of cli/ that defines it (with ``@main.command``)
COMMANDS = {"build": "build", "pipelines": "pipelines", "cache": "cache", "watch": "watch", "reflect": "reflect"}


class _LazyGroup(click.Group):
    """Imports a command's module when the command is asked for.
    ``pipelines init`` is a command of its own: ``pipelines`` takes a file
    argument, so it cannot be a click group."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(COMMANDS)

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        if cmd_name in COMMANDS and cmd_name not in self.commands:
            importlib.import_module(f"{__name__}.{COMMANDS[cmd_name]}")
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


def _wants_json(e: click.ClickException) -> bool:
    """Whether a usage error's command takes --json and the command line
    asked for it: its JSON document is then ``{"error": ...}``."""
    ctx = getattr(e, "ctx", None)
    if ctx is None or not any("--json" in getattr(p, "opts", ()) for p in ctx.command.params):
        return False
    args = sys.argv[1:]
    return "--json" in (args[:args.index("--")] if "--" in args else args)


def run() -> None:
    """Console-script entry point: click usage errors exit 2 as documented,
    an interrupt (Ctrl-C) exits 130."""
    try:
        main(standalone_mode=False)
    except click.exceptions.Abort as e:
        click.echo("Aborted!", err=True)
        sys.exit(EXIT_INTERRUPTED if isinstance(e.__cause__, KeyboardInterrupt) else EXIT_FAILED)
    except KeyboardInterrupt:
        click.echo("Aborted!", err=True)
        sys.exit(EXIT_INTERRUPTED)
    except click.exceptions.Exit as e:
        sys.exit(e.exit_code)
    except click.ClickException as e:
        if _wants_json(e):
            import json

            click.echo(json.dumps({"error": e.format_message()}))
        e.show()
        sys.exit(e.exit_code)
    except BrokenPipeError:
        # the reader went away (``| head``): say nothing more, as click's standalone mode does
        sys.stderr.close()
        sys.exit(EXIT_FAILED)
