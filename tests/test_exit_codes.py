"""One exit-code table: errors.EXIT_CODES is what --help prints and what the CLI exits with."""
from __future__ import annotations

from click.testing import CliRunner

from himalaya_shaderc import errors
from himalaya_shaderc.cli import main


def test_help_prints_the_errors_exit_table() -> None:
    out = CliRunner().invoke(main, ["--help"]).output
    for code, text in errors.EXIT_CODES.items():
        assert f"  {code}  {text}" in out


def test_the_table_keeps_its_codes() -> None:
    assert list(errors.EXIT_CODES) == [0, 1, 2, 3, 130]
    assert errors.HimalayaError.exit_code == errors.EXIT_USAGE == 2
    assert errors.CompileError.exit_code == errors.SBTError.exit_code == errors.EXIT_FAILED == 1


def test_every_error_derives_from_the_root() -> None:
    from himalaya_shaderc.pipelines.sbt import SBTError

    assert SBTError is errors.SBTError
    assert issubclass(SBTError, errors.HimalayaError)
