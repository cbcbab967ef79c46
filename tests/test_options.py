"""The option table is the one source of the CLI options, the config
validation and the defaults (black's Mode, one owner per option)."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import click
import pytest

from himalaya_shaderc import config, options
from himalaya_shaderc.errors import ConfigError


def _commands() -> dict[str, click.Command]:
    from himalaya_shaderc.cli import build, pipelines, reflect, watch  # noqa: F401  (registers the commands)
    from himalaya_shaderc.cli import main

    cmds = {name: main.commands[name] for name in ("build", "watch", "reflect", "pipelines")}
    cmds["pipelines init"] = reflect.pipelines_init
    return cmds


def test_every_command_offers_a_table_option_as_the_table_says() -> None:
    """A choice list or flag spelling restated by hand drifts: `pipelines
    init --target-env` once lacked vulkan1.4."""
    seen = 0
    for cmd_name, cmd in _commands().items():
        for p in cmd.params:
            o = options.BY_KEY.get(p.name or "")
            if o is None or not o.cli:
                continue
            seen += 1
            if o.cli == "argument":
                continue
            assert set(o.flags[0].split("/")) <= set(p.opts + p.secondary_opts), (cmd_name, o.key)
            if o.choices:
                assert isinstance(p.type, click.Choice) and tuple(p.type.choices) == o.choices, (cmd_name, o.key)
    assert seen >= 3 * len(options.BUILD_CLI)


def test_build_watch_and_reflect_take_every_command_line_row() -> None:
    keys = {o.key for o in options.BUILD_CLI}
    for name in ("build", "watch", "reflect"):
        assert keys <= {p.name for p in _commands()[name].params}, name


@pytest.mark.parametrize("option", [o for o in options.OPTIONS if o.choices and o.in_config], ids=lambda o: o.key)
def test_the_config_refuses_a_value_outside_the_choices(option: options.Option, tmp_path: Path) -> None:
    config.validate({option.key: option.choices[0]}, tmp_path / "x.toml")
    with pytest.raises(ConfigError, match=f"'{option.key}' must be one of {', '.join(option.choices)}"):
        config.validate({option.key: "no-such-choice"}, tmp_path / "x.toml")


@pytest.mark.parametrize("key,bad,message", [
    ("jobs", 0, "'jobs' must be at least 1"),
    ("remote_timeout", 0, "'remote_timeout' must be a positive number of seconds"),
    ("remote_namespace", "a b", "'remote_namespace' must be 1 to 64 letters"),
    ("depfile", "yes", "'depfile' must be bool, not str"),
    ("jobs", True, "'jobs' must be int, not bool"),
    ("stamp", "x", "unknown key 'stamp'"),        # a command-line-only row is no config key
])
def test_the_config_applies_each_rows_rule(key: str, bad: object, message: str, tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=message):
        config.validate({key: bad}, tmp_path / "x.toml")


def test_merged_defaults_are_the_tables(tmp_path: Path) -> None:
    cfg, path = config.merged({}, tmp_path, project_dir=tmp_path)
    assert path is None
    for o in options.OPTIONS:
        if o.in_config and o.key not in ("files", "define", "src", "include"):
            assert cfg[o.key] == o.default, o.key
    assert cfg["src"] == ["shaders"] and cfg["files"] is None


def test_the_table_and_the_factories_agree() -> None:
    from himalaya_shaderc.cache.remote import DEFAULT_NAMESPACE
    from himalaya_shaderc.compile import engine, types
    from himalaya_shaderc.stages import ShaderStage

    assert engine.ENGINES is options.ENGINES
    assert types.TARGET_ENVS is options.TARGET_ENVS
    assert options.STAGES == tuple(s.value for s in ShaderStage)
    assert DEFAULT_NAMESPACE == options.DEFAULT_NAMESPACE


def test_the_table_imports_no_click_and_no_compiler() -> None:
    """``--help`` reads the table: it must stay cheap to import."""
    code = ("import sys, himalaya_shaderc.options; "
            "bad = [m for m in sys.modules if m == 'click' or m.startswith(('himalaya_shaderc.compile', "
            "'himalaya_shaderc.cache', 'himalaya_shaderc.builder', 'xxhash'))]; print(bad)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
