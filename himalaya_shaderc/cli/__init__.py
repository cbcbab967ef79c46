"""The click group. Only cli/ prints, colours and exits; subcommands import
their heavy modules lazily so ``--help`` stays fast."""
from __future__ import annotations

import sys

import click

from .. import __version__

EXIT_TABLE = """\b
Exit codes:
  0  every shader (or pipeline) succeeded
  1  one or more shaders (or pipelines) failed, or --check found a change
  2  usage, configuration or environment error
  130  interrupted (Ctrl-C)"""


class _Group(click.Group):
    """``pipelines init`` is a command of its own: ``pipelines`` takes a
    file argument, so it cannot be a click group."""

    def resolve_command(self, ctx, args):  # type: ignore[no-untyped-def]
        if args[:2] == ["pipelines", "init"]:
            from .reflect import pipelines_init

            return "pipelines init", pipelines_init, args[2:]
        return super().resolve_command(ctx, args)


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]}, epilog=EXIT_TABLE)
@click.version_option(__version__, prog_name="himalaya-shaderc")
def main() -> None:
    """A GLSL to SPIR-V build and cache tool for Vulkan renderers."""


from . import build as _build  # noqa: E402,F401
from . import pipelines as _pipelines  # noqa: E402,F401
from . import cache as _cache  # noqa: E402,F401
from . import watch as _watch  # noqa: E402,F401
from . import server as _server  # noqa: E402,F401
from . import reflect as _reflect  # noqa: E402,F401


def run() -> None:
    """Console-script entry point: click usage errors exit 2 as documented,
    an interrupt (Ctrl-C) exits 130."""
    try:
        main(standalone_mode=False)
    except click.exceptions.Abort as e:
        click.echo("Aborted!", err=True)
        sys.exit(130 if isinstance(e.__cause__, KeyboardInterrupt) else 1)
    except KeyboardInterrupt:
        click.echo("Aborted!", err=True)
        sys.exit(130)
    except click.exceptions.Exit as e:
        sys.exit(e.exit_code)
    except click.ClickException as e:
        e.show()
        sys.exit(e.exit_code)
    except BrokenPipeError:
        # the reader went away (``| head``): say nothing more, as click's standalone mode does
        sys.stderr.close()
        sys.exit(1)
