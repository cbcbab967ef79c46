"""Every exception of himalaya-shaderc.

    HimalayaError            root; optional file, line, col; exit_code
    ├── UsageError           bad command line or option value       (exit 2)
    ├── ConfigError          bad config file or pipelines TOML      (exit 2)
    ├── EnvironmentError_    a compiler, driver or folder unusable  (exit 2)
    └── CompileError         one shader failed (raised only by the
                             *_or_raise helpers; builds collect these
                             as diagnostics instead)                (exit 1)

Per-shader failures are collected into results and reports, never raised
through a build.
"""
from __future__ import annotations


class HimalayaError(Exception):
    """Root of every error the tool reports to a user."""

    exit_code = 2

    def __init__(self, message: str, file: str | None = None, line: int | None = None,
                 col: int | None = None, hint: str | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.file = file
        self.line = line
        self.col = col
        self.hint = hint

    def __str__(self) -> str:
        """``file:line: message`` and the hint, paths as the user types them."""
        from .paths import display, display_text

        where = ""
        if self.file:
            where = display(self.file)
            if self.line is not None:
                where += f":{self.line}"
                if self.col is not None:
                    where += f":{self.col}"
            where += ": "
        text = f"{where}{self.message}"
        if self.hint:
            text += f"\n  hint: {self.hint}"
        return display_text(text)


class UsageError(HimalayaError):
    """The command line asked for something impossible."""


class ConfigError(HimalayaError):
    """A config file or pipeline description is invalid."""


class EnvironmentError_(HimalayaError):
    """A compiler, driver, library or folder the tool needs is unusable."""


class CompileError(HimalayaError):
    """A shader failed to compile."""

    exit_code = 1


# Exit-code table, written once (README and --help quote it).
EXIT_OK = 0
EXIT_FAILED = 1
EXIT_USAGE = 2
EXIT_CODES = {
    EXIT_OK: "every shader (or pipeline) succeeded",
    EXIT_FAILED: "one or more shaders (or pipelines) failed, or --check found a change",
    EXIT_USAGE: "usage, configuration or environment error",
}
