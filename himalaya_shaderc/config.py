"""Project config file + command line, precedence in one place.

``himalaya-shaderc.toml``, or the ``[tool.himalaya-shaderc]`` table of
``pyproject.toml``, in the project folder (found upward from the sources,
see ``find_project``) sets the same options as the command line; the
command line wins.
"""
from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any, Callable

from .define_values import (DEFINE_RE, define_value_problem, toml_define,  # noqa: F401 (imported from here too)
                            validate_define_table)
from .errors import ConfigError, UsageError
from .options import BY_KEY, CONFIG_KEYS, ENV_KEYS, PATH_KEYS, defaults
from .paths import display, lexical, path_problem
from .tomltext import key_lines, parse
from .variant import last_wins

DEFAULTS: dict[str, Any] = defaults()


def did_you_mean(word: str, choices: list[str] | tuple[str, ...], what: str = "keys") -> str:
    """The closest of ``choices`` to ``word``, else all of them, as ``known WHAT: ...``."""
    import difflib     # only for a bad key

    m = difflib.get_close_matches(word, list(choices), n=1)
    return f"did you mean '{m[0]}'?" if m else f"known {what}: {', '.join(choices)}"


CONFIG_NAME = "himalaya-shaderc.toml"
VCS_MARKERS = (".git", ".hg", ".svn")


def find_config(folder: Path) -> tuple[Path | None, dict[str, Any]]:
    """The config file in ``folder`` and its table (empty when none)."""
    own = folder / CONFIG_NAME
    py = folder / "pyproject.toml"
    table = _load(py, ("tool", "himalaya-shaderc")) if py.exists() else {}
    if own.exists():
        if table:
            raise ConfigError(f"both {own} and the [tool.himalaya-shaderc] table of {py} configure "
                              "himalaya-shaderc", hint="keep one of them")
        return own, _load(own, None)
    if table:
        return py, table
    return None, {}


def find_project(start: Path, config: Path | None = None, project_dir: Path | None = None,
                 fallback: Path | None = None) -> tuple[Path, Path | None, dict[str, Any]]:
    """(project folder, config file or None, its table), as black and ruff
    find theirs: ``config`` when given (its folder is the project unless
    ``project_dir`` says otherwise), else the nearest folder at or above
    ``start`` (or ``project_dir`` when given) holding ``himalaya-shaderc.toml``
    or a ``pyproject.toml`` with our table, else the nearest VCS root, else
    ``fallback`` (the working folder; ``start`` when not given)."""
    if config is not None:
        if not config.is_file():
            raise UsageError(f"--config {config}: no such file", hint="name a himalaya-shaderc.toml or pyproject.toml")
        table = _load(config, ("tool", "himalaya-shaderc") if config.name == "pyproject.toml" else None)
        return lexical(project_dir or config.parent), lexical(config), table
    if project_dir is not None:
        if not project_dir.is_dir():
            raise UsageError(f"--project-dir {project_dir}: not a folder")
        path, table = find_config(lexical(project_dir))
        return lexical(project_dir), path, table
    start = lexical(start)       # as typed: a SRC that is a link finds the project it was typed in
    folders = [start, *start.parents]
    for folder in folders:
        path, table = find_config(folder)
        if path is not None:
            return folder, path, table
    for folder in folders:
        if any((folder / m).exists() for m in VCS_MARKERS):
            return folder, None, {}
    return lexical(fallback or start), None, {}


def _project_holding(project: Path, sources: list[Path], notes: list[str]) -> Path:
    """The project for a config file in ``project`` whose sources lie
    outside it (``--config conf/shaders.toml`` with ``src = "../shaders"``):
    the nearest VCS root above it when that holds every source, so no
    absolute path enters a key; else ``project``, with a note in ``notes``."""
    outside = _outside(project, sources)
    if not outside:
        return project
    for folder in [project, *project.parents]:
        if any((folder / m).exists() for m in VCS_MARKERS):
            if all(s == folder or folder in s.parents for s in sources):
                return folder
            break
    _note_outside(project, outside, "the config file's folder", notes)
    return project


def _outside(project: Path, sources: list[Path]) -> list[Path]:
    """The sources that do not lie in ``project``."""
    return [s for s in sources if s != project and project not in s.parents]


def _note_outside(project: Path, outside: list[Path], what: str, notes: list[str]) -> None:
    """A note in ``notes`` when ``outside`` (sources outside ``project``;
    ``what`` says which folder that is) is not empty: their absolute paths
    would enter keys."""
    if not outside:
        return
    notes.append(f"{display(outside[0])} lies outside the project {display(project)} ({what}), "
                 "so its absolute path enters cache keys and the manifest; pass --project-dir with a folder that "
                 "holds both")


def _load(path: Path, table: tuple[str, ...] | None) -> dict[str, Any]:
    try:
        text = path.read_text("utf-8")
    except UnicodeDecodeError:
        raise ConfigError("not UTF-8 text", file=str(path)) from None
    except OSError as e:
        raise ConfigError(f"cannot read: {e.strerror}", file=str(path)) from None
    data = parse(text, path)
    if table:
        _check_table_name(data, table, path, text)
        for part in table:
            data = data.get(part, {}) if isinstance(data, dict) else {}
        if not data:
            return {}
    validate(data, path, text)
    return data


def _check_table_name(data: dict[str, Any], table: tuple[str, ...], path: Path, text: str) -> None:
    """A near miss of our table's name (``[tool.himalaya_shaderc]``) is an
    error, not a table silently ignored."""
    parent = data.get(table[0]) if len(table) == 2 else None
    if not isinstance(parent, dict):
        return
    import difflib     # only for a [tool] table with other names in it
    want = table[1]
    for name in parent:
        if name != want and (name.replace("_", "-").lower() == want
                             or difflib.get_close_matches(name, [want], n=1, cutoff=0.85)):
            line = next((i for i, ln in enumerate(text.splitlines(), 1)
                         if re.match(rf"^\s*\[+\s*{re.escape(table[0])}\s*\.\s*\"?{re.escape(name)}\b", ln)), None)
            raise ConfigError(f"unknown table [{table[0]}.{name}]; did you mean [{table[0]}.{want}]?",
                              file=str(path), line=line)


def validate(data: dict[str, Any], path: Path, text: str = "") -> None:
    """Every key of a config table against the option table: known, of its
    TOML type, one of its choices, its own rule; then the structured keys."""
    line_of = key_lines(text).get
    for key, value in data.items():
        line = line_of(key)
        option = BY_KEY.get(key)
        if option is None or not option.in_config:
            raise ConfigError(f"unknown key '{key}'; {did_you_mean(key, CONFIG_KEYS)}", file=str(path), line=line)
        types = option.types
        ok = bool in types if isinstance(value, bool) else isinstance(value, types)
        if not ok:
            names = " or ".join(t.__name__ for t in types)
            raise ConfigError(f"'{key}' must be {names}, not {type(value).__name__}", file=str(path), line=line)
        if option.choices and value not in option.choices:
            raise ConfigError(f"'{key}' must be one of {', '.join(option.choices)}", file=str(path), line=line)
        why = option.check(value) if option.check is not None else None
        if why is not None:
            raise ConfigError(f"'{key}' {why}", file=str(path), line=line)
        if option.path:
            _validate_paths(key, value, path, line)
        _validate_structure(key, value, path, line_of, line)


def _validate_paths(key: str, value: Any, path: Path, line: int | None) -> None:
    """A path key's value: strings that name a path the system calls can take."""
    for v in value if isinstance(value, list) else [value]:
        why = path_problem(v) if isinstance(v, str) else "must be a path or an array of paths (strings)"
        if why is not None:
            raise ConfigError(f"'{key}' {why}", file=str(path), line=line)


def _validate_structure(key: str, value: Any, path: Path, line_of: Callable[[str], int | None],
                        line: int | None) -> None:
    """The keys whose values have a shape of their own."""
    if key == "define":
        validate_defines(value, str(path), line)
    if key == "permutations":
        validate_permutations(value, str(path), line, lambda rel: line_of(rel) or line)
    if key == "files":
        from .builder.rules import parse_rules

        parse_rules(value, path.parent, str(path), lambda g: line_of(g) or line)
    if key == "remote" and value:
        from .cache.remote import SCHEME_HINT, scheme_problem

        why = scheme_problem(value)
        if why is not None:
            raise ConfigError(f"'{key}': {why}", file=str(path), line=line, hint=SCHEME_HINT)
    if key in ("max_size", "compile_memory"):
        try:
            parse_size(value)
        except UsageError as e:
            raise ConfigError(f"'{key}': {e.message}", file=str(path), line=line) from None


def validate_defines(value: dict[str, Any] | list[Any], file: str | None, line: int | None) -> None:
    """The top-level ``define``: a table ``{ NAME = value }`` (values as
    define_value_problem allows) or an array of ``"NAME[=VALUE]"`` strings."""
    if isinstance(value, dict):
        validate_define_table(value, file, line)
        return
    for item in value:
        if not isinstance(item, str):
            raise ConfigError(f"define: {item!r} is not a \"NAME[=VALUE]\" string; for typed values write a "
                              "table, e.g. define = { A = 1 }", file=file, line=line)
        try:
            parse_define(item)
        except UsageError as e:
            raise ConfigError(f"define: {e.message}", file=file, line=line) from None


def validate_permutations(value: dict[str, Any], file: str | None, line: int | None,
                          line_of: Callable[[str], int | None] | None = None) -> None:
    """``{"path/rel.frag": {"NAME": [values...]}}``: values as
    define_value_problem allows; every axis has at least one value."""
    for rel, axes in value.items():
        at = line_of(rel) if line_of else line
        if not isinstance(axes, dict) or not axes:
            raise ConfigError(f"permutations.'{rel}' must be a table of define axes, e.g. ALPHA_MASK = [0, 1]",
                              file=file, line=at)
        for name, values in axes.items():
            if not DEFINE_RE.match(name):
                raise ConfigError(f"permutations.'{rel}': '{name}' is not a C identifier", file=file, line=at)
            if not isinstance(values, list) or not values:
                raise ConfigError(f"permutations.'{rel}'.{name} must be a non-empty array of values",
                                  file=file, line=at)
            for v in values:
                why = define_value_problem(v)
                if why is not None:
                    raise ConfigError(f"permutations.'{rel}'.{name}: {v!r} {why}", file=file, line=at)


def permutation_axes(value: dict[str, Any]) -> dict[str, dict[str, list[str]]]:
    """Normalised axes: values as define strings (see toml_define)."""
    return {rel.removeprefix("./"): {n: [toml_define(v) for v in vals] for n, vals in axes.items()}
            for rel, axes in value.items()}


SIZE_RE = re.compile(r"([0-9]+)([KMGT]?)")      # the README's form: 4096, 200K, 2G (powers of 1024)
SIZE_FORM = "use a whole number of bytes, or one with a K, M, G or T suffix (powers of 1024), e.g. 200K or 2G"


def parse_size(text: str | int) -> int:
    """Bytes from ``4096``, ``200K``, ``2G`` (K, M, G, T: powers of 1024),
    or a TOML integer; anything else is refused."""
    if isinstance(text, bool):
        raise UsageError(f"bad size {text!r}: {SIZE_FORM}")
    if isinstance(text, int):
        if text < 0:
            raise UsageError(f"bad size {text}: cannot be negative")
        return text
    m = SIZE_RE.fullmatch(text)
    if not m:
        raise UsageError(f"bad size '{text}': {SIZE_FORM}")
    return int(m.group(1)) * 1024 ** " KMGT".index(m.group(2) or " ")


def parse_define(text: str) -> tuple[str, str | None]:
    """``NAME`` or ``NAME=VALUE`` (a ``-D``, or an entry of the config's
    ``define`` list) as a pair; raises UsageError for a bad one."""
    if not text.isascii() and any(0xdc80 <= ord(c) <= 0xdcff for c in text):   # argv bytes not UTF-8
        raise UsageError(f"bad define '{text}': not UTF-8 text")
    name, eq, value = text.partition("=")
    name = name.strip()
    if not DEFINE_RE.match(name):
        raise UsageError(f"bad define '{text}': the name must be a C identifier (NAME or NAME=VALUE)")
    if "\n" in value:
        raise UsageError(f"bad define '{text}': a value cannot contain a newline")
    if value.endswith("\\"):
        # the preamble is one '#define NAME VALUE' line per define: a trailing backslash would splice the next
        raise UsageError(f"bad define '{text}': a value cannot end with a backslash")
    return name, (value if eq else None)


def merged(cli: dict[str, Any], cwd: Path, start: Path | None = None, config: Path | None = None,
           project_dir: Path | None = None) -> tuple[dict[str, Any], Path | None]:
    """Defaults < config file < command line. ``cli`` holds only the options
    the user passed (None or empty means not passed). Defines combine by
    name, the last one winning (variant.last_wins): the config's ``define``,
    then ``-D`` in order; a ``-D`` also beats a ``files`` rule's define of
    its name, but not a permutation axis (its output name says its value;
    a note says so). The config is found
    from ``start`` (default ``cwd``) by ``find_project``; its paths are taken
    from the config file's folder, the command line's from ``cwd``, and the
    defaults from the project when a config file names it, else from
    ``cwd``. ``out["project_dir"]`` is the project folder."""
    project, path, table = find_project(start or cwd, config, project_dir, fallback=cwd)
    notes: list[str] = []
    if project_dir is None and path is not None:
        given = [(cwd, s) for s in cli.get("src") or []] or [
            (path.parent, s) for s in ([table["src"]] if isinstance(table.get("src"), str) else table.get("src", []))]
        project = _project_holding(project, [lexical(os.path.join(b, s)) for b, s in given], notes)
    elif project_dir is None:
        _note_outside(project, _outside(project, [lexical(os.path.join(cwd, s)) for s in cli.get("src") or []]),
                      "the working folder" if project == lexical(cwd) else "the version-control root", notes)
    out = dict(DEFAULTS)
    base = {k: (project if path is not None else cwd) for k in DEFAULTS}
    from_config: dict[str, tuple[Path, Any]] = {}    # key -> (config file, value as written) while it decides
    for k, v in table.items():
        out[k] = v
        base[k] = path.parent if path is not None else cwd
        if path is not None:
            from_config[k] = (path, v)
    out["trees"] = [os.path.join(base["src"], v) for v in (   # the config's own SRC (plan.arrange_sources)
        [out["src"]] if isinstance(out["src"], str) else out["src"])] if path is not None else []
    for var, k in ENV_KEYS.items():      # the environment beats the file, the command line both
        if os.environ.get(var):
            out[k] = os.environ[var]
            base[k] = cwd
            from_config.pop(k, None)
    for k, v in cli.items():
        if v is None or v == () or v == []:
            continue
        out[k] = v
        base[k] = cwd
        from_config.pop(k, None)
    for k in ("src", "include"):
        if isinstance(out[k], str):
            out[k] = [out[k]]
    for k in PATH_KEYS:
        if base[k] == cwd:
            continue                    # as given: the process resolves them from cwd
        if isinstance(out[k], list):
            out[k] = [os.path.join(base[k], v) for v in out[k]]
        elif out[k] is not None:
            out[k] = os.path.join(base[k], out[k])
    on_cli = [d if isinstance(d, tuple) else parse_define(str(d)) for d in cli.get("define") or []]
    own = table.get("define", [])
    own = [f"{k}={toml_define(v)}" for k, v in own.items()] if isinstance(own, dict) else own
    out["define"] = list(last_wins([parse_define(str(d)) for d in own] + on_cli))
    out["project_dir"] = project
    out["notes"] = notes
    out["from_config"] = from_config
    if out["files"]:
        from .builder.rules import parse_rules

        rules = parse_rules(out["files"], path.parent if path is not None else project, str(path))
        out["files"] = rules.without_defines({n for n, _ in on_cli})     # the command line beats the config file
    else:
        out["files"] = None
    _note_axes_decide(on_cli, out["permutations"], path, notes)
    return out, path


def config_error(cfg: dict[str, Any], key: str, problem: Callable[[Any], str]) -> ConfigError | None:
    """When the config file set ``key`` (``cfg`` from ``merged``), the
    error ``file:line: 'key': problem(value as written)``; None when the
    value came from the command line, the environment or the defaults (the
    caller keeps its own text)."""
    origin = cfg.get("from_config", {}).get(key)
    if origin is None:
        return None
    path, value = origin
    try:
        line = key_lines(path.read_text("utf-8")).get(key)
    except (OSError, UnicodeDecodeError):
        line = None
    return ConfigError(f"'{key}': {problem(value)}", file=str(path), line=line)


def _note_axes_decide(given: list[tuple[str, str | None]], permutations: dict[str, Any], path: Path | None,
                      notes: list[str]) -> None:
    """A note for each ``-D`` that names a permutation axis: the axis wins,
    since the variant's output name says its value."""
    for name, value in last_wins(given):
        for rel, axes in permutations.items():
            if name in axes:
                notes.append(f"-D {name}{'' if value is None else '=' + value} does not apply to {rel}: its "
                             f"permutation axis {name} in {display(path) if path else 'the config'} decides it "
                             "for each variant")
