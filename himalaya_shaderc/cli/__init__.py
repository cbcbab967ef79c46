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
  3  build --check: a shader failed to compile (1: only changes)
  130  interrupted (Ctrl-C)"""


@click.group(context_settings={"help_option_names": ["-h", "--help"]}, epilog=EXIT_TABLE)
@click.version_option(__version__, prog_name="himalaya-shaderc")
def main() -> None:
    """A GLSL to SPIR-V build and cache tool for Vulkan renderers."""


from . import build as _build  # noqa: E402,F401
from . import pipelines as _pipelines  # noqa: E402,F401
from . import cache as _cache  # noqa: E402,F401
from . import watch as _watch  # noqa: E402,F401
from . import server as _server  # noqa: E402,F401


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
