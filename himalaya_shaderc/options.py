"""The option table: every build option written once.

Each ``Option`` row is the one source of an option's config key, the TOML
types the config file may give it, its default, its choices, and its
command-line spelling and help. ``config.py`` validates and fills defaults
from it, ``cli/`` generates its click options from it, and
``CompileOptions.from_config`` takes every row marked ``compile``.

Adding a compile flag: one row here (``compile=True``), a field of
``CompileOptions`` with its entry in ``CompileOptions.flags()`` (which the
cache key, the ``.meta`` and the build index all use), and the code that
acts on it (an engine, or the optimiser call).

Stdlib only (and ``stages``) and cheap to import: ``--help`` builds its options from this
module, so it imports no click and nothing of ``compile/``.
"""
from __future__ import annotations

import dataclasses
import os
import re
from typing import Any, Callable

from .stages import ShaderStage

TARGET_ENVS = ("vulkan1.0", "vulkan1.1", "vulkan1.2", "vulkan1.3", "vulkan1.4")
PROFILES = ("debug", "release")
OPTIMIZE = ("performance", "size", "none")
# engine name -> "module:class", imported only when that engine is loaded
ENGINES = {
    "glslang": "himalaya_shaderc.compile.glslang_lib:GlslangLibEngine",
    "glslangValidator": "himalaya_shaderc.compile.glslang_validator:GlslangValidatorEngine",
}
OUTPUT_NAMES = ("keep", "strip-glsl")
DEFAULT_TARGET_ENV = "vulkan1.3"
DEFAULT_PROFILE = "release"
DEFAULT_ENGINE = "glslang"
DEFAULT_OUTPUT_NAMES = "keep"
STAGES = tuple(s.value for s in ShaderStage)
DEFAULT_DEVICE = "lavapipe"                 # the Vulkan device of `pipelines` and `watch --pipelines`
DEFAULT_NAMESPACE = "himalaya-shaderc"      # the remote cache's key prefix
REMOTE_ENV = "HIMALAYA_SHADERC_REMOTE"
REMOTE_KEY_ENV = "HIMALAYA_SHADERC_REMOTE_KEY_FILE"
REMOTE_SIGNING_KEY_ENV = "HIMALAYA_SHADERC_REMOTE_SIGNING_KEY_FILE"
REMOTE_VERIFY_KEY_ENV = "HIMALAYA_SHADERC_REMOTE_VERIFY_KEY_FILE"
# every environment variable and the config key it sets: it beats the config
# file, and the command line beats it (read once, in config.merged)
ENV_KEYS = {REMOTE_ENV: "remote", REMOTE_KEY_ENV: "remote_key_file",
            REMOTE_SIGNING_KEY_ENV: "remote_signing_key_file", REMOTE_VERIFY_KEY_ENV: "remote_verify_key_file"}
# the remote cache's keys, of which a config may set at most one (docs/cache.md, "The trust model")
REMOTE_KEY_OPTIONS = ("remote_key_file", "remote_signing_key_file", "remote_verify_key_file")
NAMESPACE_RE = re.compile(r"^[A-Za-z0-9_.:-]{1,64}$")


def _at_least_one(v: Any) -> str | None:
    return None if v >= 1 else "must be at least 1"


MAX_SECONDS = 3600      # a longer wait is a mistake (inf), and would overflow a socket's timeout


def _positive_seconds(v: Any) -> str | None:
    return None if 0 < v <= MAX_SECONDS else f"must be a positive number of seconds, at most {MAX_SECONDS}"


def _namespace(v: Any) -> str | None:
    return None if NAMESPACE_RE.match(v) else "must be 1 to 64 letters, digits, '_', '.', ':' or '-'"


@dataclasses.dataclass(frozen=True)
class Option:
    """One option. ``key`` is its config key and its keyword on the command
    function; ``types`` empty means the command line alone takes it.

    ``cli`` says how the command line takes it: "" (not at all), "argument"
    (the SRC paths), "path", "paths" (repeatable), "text", "texts"
    (repeatable), "choice", "count" (a whole number >= 1), "switch"
    (``--x/--no-x``), "flag" (unset is None, so the config decides), or
    "output" (a plain flag of the command's output). In ``help``,
    ``{default}`` stands for the default."""

    key: str
    types: tuple[type, ...] = ()
    default: Any = None
    flags: tuple[str, ...] = ()
    cli: str = ""
    help: str = ""
    choices: tuple[str, ...] = ()
    metavar: str | None = None
    check: Callable[[Any], str | None] | None = None     # the config value's extra rule: why it is bad, or None
    compile: bool = False                                # a field of CompileOptions of the same name
    path: bool = False                                   # a config value relative to the config file's folder

    @property
    def in_config(self) -> bool:
        return bool(self.types)

    def help_text(self, help: str | None = None) -> str:
        return (self.help if help is None else help).replace("{default}", str(self.default))


OPTIONS: tuple[Option, ...] = (
    Option("src", (str, list), ["shaders"], cli="argument", path=True),
    Option("out", (str,), "build/shaders", ("-o", "--out"), "path", "output folder [{default}]", path=True),
    Option("cache_dir", (str,), "cache", ("--cache-dir",), "path", "cache folder [{default}]", path=True),
    Option("include", (str, list), [], ("-I",), "paths", "include root (repeatable; default: the source root)",
           path=True),
    Option("define", (list, dict), [], ("-D",), "texts", "NAME[=VALUE] (repeatable)"),
    Option("profile", (str,), DEFAULT_PROFILE, ("--profile",), "choice",
           "release: optimised, debug info stripped [default]; debug: unoptimised with debug info",
           choices=PROFILES, compile=True),
    Option("target_env", (str,), DEFAULT_TARGET_ENV, ("--target-env",), "choice", "[{default}]", choices=TARGET_ENVS,
           compile=True),
    Option("engine", (str,), DEFAULT_ENGINE, ("--engine",), "choice",
           "glslang: in-process [default]; glslangValidator: the system binary", choices=tuple(ENGINES)),
    Option("jobs", (int,), os.cpu_count() or 1, ("-j", "--jobs"), "count",
           "parallel compiles: worker processes (threads in watch); at most one per core "
           "and one per shader [number of cores]", check=_at_least_one),
    Option("keep_going", (bool,), True, ("--keep-going/--fail-fast",), "switch", "attempt every shader [keep-going]"),
    Option("optimize", (str,), None, ("--optimize",), "choice", "override the profile", choices=OPTIMIZE,
           compile=True),
    Option("strip", (bool,), None, ("--strip/--no-strip",), "switch", "strip debug info (override the profile)",
           compile=True),
    Option("depfile", (bool,), False, ("--depfile",), "flag",
           "write OUT/<rel>.spv.d and OUT/manifest.json.d (the whole tree) for make and ninja"),
    Option("report_size", flags=("--report-size",), cli="flag",
           help="with --strip/--optimize: also build with the profile's defaults and report bytes saved"),
    Option("stamp", flags=("--stamp",), cli="path",
           help="touch PATH after every successful build (a make target that settles)"),
    Option("remote", (str,), None, ("--remote",), "text",
           "shared cache: redis://[user:password@]host:port/db, rediss:// (TLS) or file:///folder "
           f"[${REMOTE_ENV}]", metavar="URL"),
    Option("allow_outside_sources", (bool,), False, ("--allow-outside-sources",), "flag",
           "build a shader file that resolves (through a link) outside its SRC folder"),
    Option("remote_read_only", (bool,), False, ("--remote-read-only",), "flag", "read the remote cache, never write it"),
    Option("scene", (str,), None, ("--scene",), "path",
           "a pipelines TOML: build exactly the shader variants its pipelines use", path=True),
    Option("stage", flags=("--stage",), cli="choice", choices=STAGES,
           help="the stage of shader files named on the command line (e.g. a stage-less .glsl)"),
    Option("output_names", (str,), DEFAULT_OUTPUT_NAMES, ("--output-names",), "choice",
           "keep: x.comp.glsl -> x.comp.glsl.spv [default]; strip-glsl: x.comp.glsl -> x.comp.spv",
           choices=OUTPUT_NAMES),
    Option("config_file", flags=("--config",), cli="path", help="the config file [found upward from the sources]"),
    Option("project_dir", flags=("--project-dir",), cli="path",
           help="the project folder paths in keys and the manifest are relative to [the config file's "
                "folder, else the VCS root, else the working folder]"),
    Option("as_json", flags=("--json",), cli="output", help="one JSON document on stdout, nothing else"),
    Option("quiet", flags=("-q", "--quiet"), cli="output",
           help="nothing on success; errors, warnings and the summary otherwise"),
    Option("verbose", flags=("-v", "--verbose"), cli="output", help="every shader, and warnings"),
    # the config file alone sets these
    Option("permutations", (dict,), {}),
    Option("max_variants", (int,), 10_000, check=_at_least_one),   # the most jobs permutations may make
    Option("compile_timeout", (int, float), 300, check=_positive_seconds),   # seconds one compile may take
    Option("compile_memory", (str, int), "2G"),      # address space one compile worker may add to what it inherits
    Option("max_size", (str, int), "2G"),
    Option("remote_timeout", (int, float), 1.0, check=_positive_seconds),
    Option("remote_budget", (int, float), 10.0, check=_positive_seconds),
    Option("remote_namespace", (str,), DEFAULT_NAMESPACE, check=_namespace),
    # the remote cache's keys (docs/cache.md, "The trust model"): a shared HMAC secret, an
    # Ed25519 private key that signs, or the Ed25519 public key that only verifies
    Option("remote_key_file", (str,), None, path=True),
    Option("remote_signing_key_file", (str,), None, path=True),
    Option("remote_verify_key_file", (str,), None, path=True),
    Option("files", (dict,), {}),
)

BY_KEY: dict[str, Option] = {o.key: o for o in OPTIONS}
CONFIG_KEYS: tuple[str, ...] = tuple(o.key for o in OPTIONS if o.in_config)
COMPILE_KEYS: tuple[str, ...] = tuple(o.key for o in OPTIONS if o.compile)
PATH_KEYS: tuple[str, ...] = tuple(o.key for o in OPTIONS if o.path)
BUILD_CLI: tuple[Option, ...] = tuple(o for o in OPTIONS if o.cli)     # build, watch and reflect take these


def defaults() -> dict[str, Any]:
    """A fresh copy of every config key's default."""
    import copy

    return {o.key: copy.copy(o.default) for o in OPTIONS if o.in_config}
