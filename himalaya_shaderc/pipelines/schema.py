"""pipelines.toml: raw TOML -> validated, frozen pipeline descriptions.

Every error names the file, the line, the pipeline and the key, says what
was expected, and suggests the closest known name for a typo. Shader paths
are relative to the TOML file and must stay inside its folder.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from ..config import did_you_mean
from ..errors import ConfigError
from ..tomltext import parse
from .model import PipelineDesc, PipelineFile
from .raw import TOP_KEYS, Ctx, read_requires, tname, typed
from .readers import BUILDERS, read_layouts


def load_pipeline_file(path: str | Path) -> PipelineFile:
    """Parse and validate a pipelines TOML file. Raises ConfigError."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise ConfigError("no such pipelines file", file=str(path),
                          hint="pass the path of a pipelines TOML file (default shaders/pipelines.toml)") from None
    except IsADirectoryError:
        raise ConfigError("is a folder, not a pipelines TOML file", file=str(path)) from None
    except OSError as e:
        raise ConfigError(f"cannot read: {e.strerror}", file=str(path)) from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        line = raw[:e.start].count(b"\n") + 1
        raise ConfigError("not UTF-8 text", file=str(path), line=line) from None
    data = parse(text, path)
    ctx = Ctx(path, text)
    return _build(ctx, data)


Template = tuple[dict[str, Any], list[tuple[str, int]]]   # merged keys, (name, line) nearest first


def _templates(ctx: Ctx, data: dict[str, Any]) -> dict[str, Template]:
    """``[templates.NAME]``: keys shared by the pipelines (and templates) that
    say ``extends = "NAME"``; the extending table's own keys win."""
    raw = data.get("templates", {})
    if not isinstance(raw, dict):
        raise ctx.error(f"'templates' must be a table of named templates, not {tname(raw)}",
                        ctx.key_line("templates", 1))
    lines: dict[str, int] = {}
    for name, table in raw.items():
        line = ctx.header_line(f"templates.{name}", 0) or ctx.key_line(name, 1) or 1
        if not isinstance(table, dict):
            raise ctx.error(f"template '{name}' must be a table, not {tname(table)}", line)
        if "name" in table:
            raise ctx.error(f"template '{name}' cannot set 'name'", ctx.key_line("name", line),
                            hint="templates hold shared keys; each pipeline names itself")
        lines[name] = line
    out: dict[str, Template] = {}

    def resolve(name: str, chain: tuple[str, ...]) -> Template:
        if name in out:
            return out[name]
        table, line = raw[name], lines[name]
        keys = {k: v for k, v in table.items() if k != "extends"}
        origin = [(name, line)]
        if "extends" in table:
            parent = table["extends"]
            if not isinstance(parent, str) or parent not in raw:
                raise ctx.error(f"template '{name}' extends unknown template {parent!r}; "
                                f"{did_you_mean(str(parent), tuple(raw), 'templates')}", ctx.key_line("extends", line))
            if parent in chain:
                raise ctx.error(f"templates extend each other in a loop: {' -> '.join(chain + (name, parent))}",
                                ctx.key_line("extends", line))
            shared, parents = resolve(parent, chain + (name,))
            keys = {**shared, **keys}
            origin += parents
        out[name] = (keys, origin)
        return out[name]

    for name in raw:
        resolve(name, ())
    return out


def _enables(ctx: Ctx, data: dict[str, Any]) -> frozenset[str] | None:
    """``enables = ["buffer_device_address", "VK_KHR_push_descriptor", ...]``:
    every device feature and extension the renderer enables, as ``requires``
    names them; None when the file does not say."""
    from .raw import read_requires

    if "enables" not in data:
        return None
    line = ctx.top_line("enables")
    keys = read_requires(ctx, {"requires": data["enables"]}, line, None, key="enables")
    if any(k.startswith("!") for k in keys):
        raise ctx.error("lists what the renderer enables: a negated name ('!...') has no meaning here", line,
                        key="enables")
    return frozenset(keys)


def _target_env(ctx: Ctx, data: dict[str, Any]) -> str | None:
    """``target_env = "vulkan1.3"``: the Vulkan version the renderer targets."""
    from ..options import TARGET_ENVS
    from .raw import enum

    if "target_env" not in data:
        return None
    return enum(ctx, data, "target_env", TARGET_ENVS, ctx.top_line("target_env"), None)


def _swapchain_formats(ctx: Ctx, data: dict[str, Any]) -> tuple[str, ...]:
    """``swapchain_formats = ["b8g8r8a8_srgb", ...]``: the formats the renderer
    picks its swapchain's from, in its order of preference; each is checked."""
    from . import enums
    from .raw import SWAPCHAIN_FORMATS, enum_list

    if "swapchain_formats" not in data:
        return SWAPCHAIN_FORMATS
    line = ctx.top_line("swapchain_formats")
    out = enum_list(ctx, data, "swapchain_formats", enums.format_names(), line, None)
    if not out:
        raise ctx.error("cannot be empty: list the formats the renderer picks from", line, key="swapchain_formats")
    for f in out:
        if f == "undefined" or f in enums.DEPTH_FORMATS or f in enums.STENCIL_FORMATS:
            raise ctx.error(f"'{f}' is a depth/stencil format, not a colour format" if f != "undefined"
                            else "'undefined' is not a format", line, key="swapchain_formats")
    return out


def _build(ctx: Ctx, data: dict[str, Any]) -> PipelineFile:
    for k in data:
        if k not in TOP_KEYS:
            raise ctx.error(f"unknown key '{k}' in the pipelines file; {did_you_mean(k, TOP_KEYS)}", ctx.top_line(k))
    ctx.swapchain_formats = _swapchain_formats(ctx, data)
    layouts = read_layouts(ctx, data)
    templates = _templates(ctx, data)
    pipelines: list[PipelineDesc] = []
    names: dict[str, int | None] = {}
    for kind in ("graphics", "compute", "ray_tracing"):
        raw = data.get(kind, [])
        if not isinstance(raw, list):
            raise ctx.error(f"'{kind}' must be an array of tables ([[{kind}]]), not {tname(raw)}",
                            ctx.key_line(kind, 1))
        for i, t in enumerate(raw):
            line = ctx.header_line(kind, i)
            if not isinstance(t, dict):
                raise ctx.error(f"every [[{kind}]] entry must be a table", line)
            name = t.get("name")
            if not isinstance(name, str) or not name.strip():
                raise ctx.error(f"every [[{kind}]] pipeline needs a non-empty string 'name'", line, key="name")
            if "@" in name:
                raise ctx.error(f"'@' is reserved for expanded names (NAME@4x, NAME@b8g8r8a8_srgb)", line, name,
                                "name")
            if name in names:
                raise ctx.error(f"duplicate pipeline name '{name}' (first at line {names[name]})", line, name,
                                "name", hint="pipeline names must be unique across graphics, compute and ray_tracing")
            names[name] = line
            ctx.templates = []
            if "extends" in t:
                parent = typed(ctx, t, "extends", (str,), line, name)
                if parent not in templates:
                    raise ctx.error(f"unknown template '{parent}'; "
                                    f"{did_you_mean(parent, tuple(templates), 'templates') if templates else 'no templates are declared'}",
                                    ctx.key_line("extends", line), name, "extends")
                shared, ctx.templates = templates[parent]
                t = {**shared, **{k: v for k, v in t.items() if k != "extends"}}   # the pipeline's keys win
            try:
                built = BUILDERS[kind](ctx, t, line, name, layouts)
                requires = read_requires(ctx, t, line, name)
            finally:
                ctx.templates = []
            for p in built if isinstance(built, list) else [built]:
                extra = tuple(k for lay in p.layouts for k in lay.requires)
                pipelines.append(dataclasses.replace(p, group=name,
                                                     requires=tuple(dict.fromkeys(requires + extra + p.requires))))
    return PipelineFile(ctx.path.resolve(), layouts, tuple(pipelines), _target_env(ctx, data), _enables(ctx, data))
