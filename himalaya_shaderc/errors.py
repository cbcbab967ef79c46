"""Every exception of himalaya-shaderc.

    HimalayaError            root; optional file, line, col; exit_code
    ├── UsageError           bad command line or option value       (exit 2)
    ├── ConfigError          bad config file or pipelines TOML      (exit 2)
    ├── EnvironmentError_    a compiler, driver or folder unusable  (exit 2)
    ├── CompileError         one shader failed (raised only by the
    │                        *_or_raise helpers; builds collect these
    │                        as diagnostics instead)                (exit 1)
    └── SBTError             the device limits make a shader binding
                             table impossible                       (exit 1)

Per-shader failures are collected into results and reports, never raised
through a build. Foreign exceptions are converted to these at the boundary
(``raise ... from e``). ``EXIT_CODES`` below is the one exit-code table:
the CLI's ``--help`` prints it and exits with its codes.
"""
from __future__ import annotations


# The exit-code table, written once: the codes the CLI exits with, and the
# text its --help (and the README) shows for each.
EXIT_OK = 0
EXIT_FAILED = 1
EXIT_USAGE = 2
EXIT_CHECK_COMPILE_FAILED = 3
EXIT_INTERRUPTED = 130
EXIT_HANGUP = 129           # 128 + SIGHUP, as a shell reports a command the signal ended
EXIT_TERMINATED = 143       # 128 + SIGTERM
EXIT_CODES = {
    EXIT_OK: "every shader (or pipeline) succeeded",
    EXIT_FAILED: "one or more shaders (or pipelines) failed, or --check found a change",
    EXIT_USAGE: "usage, configuration or environment error",
    EXIT_CHECK_COMPILE_FAILED: "build --check: a shader failed to compile (1: only changes)",
    EXIT_HANGUP: "interrupted by SIGHUP, as by Ctrl-C",
    EXIT_INTERRUPTED: "interrupted (Ctrl-C)",
    EXIT_TERMINATED: "interrupted by SIGTERM, as by Ctrl-C",
}
# The cache commands' codes (their --help): the same numbers, their own meanings.
CACHE_EXIT_CODES = {
    EXIT_OK: "done",
    EXIT_USAGE: EXIT_CODES[EXIT_USAGE] + " (a --cache-dir that is no cache folder)",
    **{k: EXIT_CODES[k] for k in (EXIT_HANGUP, EXIT_INTERRUPTED, EXIT_TERMINATED)},
}
VERIFY_EXIT_CODES = {
    EXIT_OK: "done: every entry was sound",
    EXIT_FAILED: "cache verify: bad entries were found and removed",
    **{k: v for k, v in CACHE_EXIT_CODES.items() if k != EXIT_OK},
}


class HimalayaError(Exception):
    """Root of every error the tool reports to a user."""

    exit_code = EXIT_USAGE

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

    exit_code = EXIT_FAILED


class SBTError(HimalayaError):
    """The device limits make the requested shader binding table impossible."""

    exit_code = EXIT_FAILED


class BuildInterrupted(KeyboardInterrupt):
    """Ctrl-C during a build, after ``done`` of its ``total`` shaders were
    finished (their outputs written and listed in the manifest)."""

    def __init__(self, done: int, total: int) -> None:
        super().__init__(f"{done} of {total} shaders done")
        self.done, self.total = done, total
