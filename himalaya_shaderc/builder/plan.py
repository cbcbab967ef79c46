"""Which shaders a build compiles, and where their outputs go.

A job is one source with one set of extra defines (a variant). Output
naming rule, documented in the README (``variant.output_tag`` makes the tag):

    <rel>.spv                                   no extra defines
    <rel>.<NAME>-<VALUE>[.<NAME>-<VALUE>...].spv  defines sorted by name;
                                                a define without value is .<NAME>
    <rel>.v-<16 hex>.spv                        when a value holds anything but
                                                letters, digits and '_', or the
                                                readable tag would pass 96 characters

so two variants never share an output.
"""
from __future__ import annotations

import dataclasses
import functools
import itertools
import math
import os
from pathlib import Path
from typing import TYPE_CHECKING

from ..compile.types import CompileOptions
from ..errors import ConfigError, UsageError
from ..paths import display, folder_prefix, lexical
from ..stages import ShaderStage, stage_of
from ..variant import Defines, ordered, output_tag
from .rules import FileFlags, FileRules, with_flags

if TYPE_CHECKING:
    from .settings import BuildSettings

SKIP_DIRS = {".git", ".hg", ".svn", "__pycache__", "node_modules", ".venv"}


# cli/build.py names a failed variant with it
variant_tag = output_tag


@dataclasses.dataclass(frozen=True)
class ShaderJob:
    source: Path        # absolute
    root: Path          # the source root it was found under
    rel: str            # path relative to root, POSIX
    stage: ShaderStage
    defines: Defines = ()   # extra defines of this variant
    target_env: str | None = None   # the file's own, from a config rule (None: the build's)
    file_defines: Defines = ()      # the file's own defines, from a config rule: not in the output name
    strip_glsl: bool = False        # output_names = "strip-glsl": bloom.comp.glsl -> bloom.comp.spv

    @functools.cached_property      # frozen, so computed once (cached_property bypasses __setattr__)
    def output_rel(self) -> str:
        rel = self.rel[:-5] if self.strip_glsl and self.rel.endswith(".glsl") else self.rel
        return rel + output_tag(self.defines) + ".spv"


def job_options(base: "CompileOptions", job: ShaderJob) -> "CompileOptions":
    """The compile options of ``job``: the build's, plus its file rule's
    defines and target env and its variant's defines. Its include roots are
    its own source root, then the build's ``-I`` roots: another SRC of the
    command line (a file's folder above a folder SRC) is none of them, so
    a shader's module and key do not depend on what else is built."""
    if base.extra_roots is not None:
        roots = tuple(dict.fromkeys((job.root, *base.extra_roots)))
        if roots != base.include_roots:
            base = dataclasses.replace(base, include_roots=roots)
    return with_flags(base, FileFlags(None, job.target_env, job.file_defines), job.defines)


def expand_permutations(jobs: list[ShaderJob], permutations: dict[str, dict[str, list[str]]],
                        limit: int | None = None, config: Path | None = None) -> list[ShaderJob]:
    """Each job whose ``rel`` has define axes becomes one job per
    combination of their values (the product). Raises ConfigError (naming
    ``config``) when they would make more than ``limit`` jobs, counted
    before any is made."""
    if limit is not None:
        counts = [(math.prod(len(v) for v in permutations[j.rel].values()), j) for j in jobs
                  if permutations.get(j.rel)]
        total = sum(n for n, _ in counts)
        if total > limit:
            n, j = max(counts, key=lambda c: c[0])
            raise ConfigError(f"permutations make {total:,} variants ({display(j.source)}: {n:,}), more than "
                              f"max_variants ({limit:,})", file=str(config) if config else None,
                              hint="remove axes or values, or raise max_variants in the config")
    out = []
    for j in jobs:
        axes = permutations.get(j.rel)
        if not axes:
            out.append(j)
            continue
        names = sorted(axes)
        for values in itertools.product(*(axes[n] for n in names)):
            defs = ordered(set(j.defines) | set(zip(names, values)))
            out.append(dataclasses.replace(j, defines=defs))
    return out


def arrange_sources(sources: list[Path], trees: list[Path]) -> tuple[list[Path], dict[Path, Path], list[str]]:
    """The SRC a build walks, so that each shader is built once and named
    as its tree names it. A SRC inside another folder SRC (by real path:
    ``shaders/rt`` beside ``shaders``, in either order) is built once, as
    part of the outermost, with one note each: a folder is left out (the
    outer walk finds its shaders), a file is named from the outer folder.
    A file or folder inside one of ``trees`` (the config file's SRC
    folders) is built as part of that tree, as ``ninja
    build/shaders/rt/miss.rmiss.spv`` would: spelt under the tree's folder,
    which names its outputs and is its include root. Returns (the sources
    kept, the tree folder of each kept source named from one, the notes)."""
    reals = [os.path.realpath(s) for s in sources]
    tree_reals = [os.path.realpath(t) for t in trees]
    folders = [(i, r) for i, (s, r) in enumerate(zip(sources, reals)) if s.is_dir()]
    kept: list[Path] = []
    roots: dict[Path, Path] = {}
    notes: list[str] = []
    for i, (src, real) in enumerate(zip(sources, reals)):
        # the outermost folder SRC holding this one; of two that are one folder, the first given
        outer = min(((len(r), k) for k, r in folders if k != i and _holds(r, real) and (r != real or k < i)),
                    default=None)
        if outer is not None:
            where = display(sources[outer[1]])
            notes.append(f"{display(src)} lies inside {where}: each shader is built once, as part of {where}")
            if src.is_dir():
                continue
            holder = (lexical(sources[outer[1]]), reals[outer[1]])
        else:
            holding = [(len(r), r, t) for t, r in zip(trees, tree_reals) if _holds(r, real)]
            if not holding or min(holding)[1] == real:
                kept.append(src)
                continue
            holder = (lexical(min(holding)[2]), min(holding)[1])
        named = holder[0] / os.path.relpath(real, holder[1])      # as the outer tree's own build names it
        kept.append(named)
        roots[named] = holder[0]
    return kept, roots, notes


def _holds(folder: str, real: str) -> bool:
    """Whether the real path ``real`` is the real folder ``folder`` or lies inside it."""
    return real == folder or real.startswith(folder.rstrip("/") + "/")


def discover(sources: list[Path], exclude: list[Path], rules: "FileRules | None" = None,
             stage: ShaderStage | None = None, strip_glsl: bool = False,
             links: list[tuple[str, str]] | None = None, allow_outside: bool = False,
             tree_roots: dict[Path, Path] | None = None) -> list[ShaderJob]:
    """Every shader under the given folders, plus explicitly named files
    (``stage``: the ``--stage`` of files named one by one). ``rules`` give
    files their stage, target env and defines. Folder symlinks are not
    followed; ``links`` gets (path, kind) of each entry left out that a
    user may have meant: "link" (a folder symlink), "dangling" (a symlink
    named like a shader, to nothing) or "folder" (a folder named like a
    shader, whose contents are searched). ``exclude``: real folders to
    leave out (the output and cache folders, however the walk reaches
    them). Paths are kept as typed (a SRC that is a symlink is named
    through it). A source that resolves
    outside its root (a file symlink to ``~/secret.env``) is refused, as an
    include outside the include roots is, unless ``allow_outside``. A
    source in ``tree_roots`` (see arrange_sources) is named from its tree's
    folder instead of its own. Raises
    UsageError for a missing path, an explicit file that is not a shader,
    or a source outside its root."""
    jobs: dict[Path, ShaderJob] = {}
    excluded = _identities(exclude)
    outside: list[tuple[str, str, Path]] = []     # (source as found, its real path, its root)
    for src in sources:
        if not src.exists():
            raise UsageError(f"{src}: no such file or folder", hint="pass a shader folder or file")
        if src.is_file():
            path = lexical(src)
            flags = rules.flags(path) if rules else None
            st = stage or (flags.stage if flags else None) or stage_of(src)
            if st is None:
                raise UsageError(f"{src}: unknown shader extension '{src.suffix}'",
                                 hint="give its stage with --stage (e.g. --stage comp), or use .vert .frag .comp "
                                      ".geom .tesc .tese .rgen .rchit .rahit .rmiss .rint .rcall .mesh .task, or "
                                      "<name>.<stage>.glsl")
            real = os.path.realpath(path)
            if not allow_outside and not real.startswith(folder_prefix(path.parent.resolve())):
                outside.append((str(src), real, path.parent))
            tree = (tree_roots or {}).get(src)
            jobs[path] = _job(path, tree or path.parent, path.relative_to(tree).as_posix() if tree else path.name,
                              st, flags, strip_glsl)
            continue
        folder = lexical(src)
        root = (tree_roots or {}).get(src, folder)
        start = "" if root == folder else folder.relative_to(root).as_posix() + "/"
        inside = None if allow_outside else folder_prefix(folder.resolve())
        for found, rel, st, flags in _walk(str(folder), start, excluded, rules, links, inside, outside):
            p = Path(found)         # the walk's strings become Paths once, here
            if p not in jobs:
                jobs[p] = _job(p, root, rel, st, flags, strip_glsl)
    if outside:
        found, real, root = outside[0]
        found = os.path.join(display(os.path.dirname(found) or "."), os.path.basename(found))   # the link, not its target
        more = f" (and {len(outside) - 1} more)" if len(outside) > 1 else ""
        raise UsageError(f"{found}: resolves to {real}, outside its source folder {display(root)}{more}; "
                         "a source is read only inside the folders it is built from",
                         hint="move the file into the tree, or pass --allow-outside-sources "
                              "(config: allow_outside_sources = true)")
    return sorted(jobs.values(), key=lambda j: (str(j.root), j.rel))


def _job(path: Path, root: Path, rel: str, stage: ShaderStage, flags: "FileFlags | None",
         strip_glsl: bool) -> ShaderJob:
    if flags is None:
        return ShaderJob(path, root, rel, stage, strip_glsl=strip_glsl)
    return ShaderJob(path, root, rel, stage, target_env=flags.target_env, file_defines=flags.defines,
                     strip_glsl=strip_glsl)


def _identities(folders: list[Path]) -> set[tuple[int, int]]:
    """(device, inode) of each of ``folders`` that exists: a folder is
    left out by what it is, whatever path the walk reaches it by."""
    out = set()
    for f in folders:
        try:
            st = os.stat(f)
        except OSError:
            continue
        out.add((st.st_dev, st.st_ino))
    return out


def _walk(folder: str, rel: str, excluded: set[tuple[int, int]], rules: "FileRules | None" = None,
          links: list[tuple[str, str]] | None = None, inside: str | None = None,
          outside: list[tuple[str, str, Path]] | None = None) -> list[tuple[str, str, ShaderStage, "FileFlags | None"]]:
    """(path, path relative to the root, stage, rule flags) of every shader
    under ``folder``, sorted by name per folder; hidden and SKIP_DIRS
    folders, ``excluded`` folders, folder symlinks and dangling links left
    out (``links`` gets those a user may have meant, as for discover). A
    file symlink whose real path does not start with ``inside`` (the real
    root, ``/``-terminated; None: anywhere) goes to ``outside``."""
    out: list[tuple[str, str, ShaderStage, FileFlags | None]] = []
    try:
        entries = sorted(os.scandir(folder), key=lambda e: e.name)
    except OSError:
        return out
    subdirs = []
    for e in entries:
        if e.name.startswith("."):
            continue
        try:
            if e.is_dir(follow_symlinks=False):
                st_dir = e.stat(follow_symlinks=False)
                if e.name not in SKIP_DIRS and (st_dir.st_dev, st_dir.st_ino) not in excluded:
                    subdirs.append(e)
                    if links is not None and stage_of(e.name) is not None:
                        links.append((e.path, "folder"))
                continue
            st = stage_of(e.name)
            if e.is_symlink() and e.is_dir():
                if links is not None and e.name not in SKIP_DIRS:
                    links.append((e.path, "link"))
                continue
            flags = None
            if rules:
                flags = rules.flags(e.path)
                st = flags.stage or st
            if st is None:
                continue
            if e.is_symlink():
                if not os.path.exists(e.path):
                    if links is not None:
                        links.append((e.path, "dangling"))
                    continue
                real = os.path.realpath(e.path)
                if inside is not None and outside is not None and not real.startswith(inside):
                    outside.append((e.path, real, Path(inside)))
                    continue
        except OSError:
            continue
        out.append((e.path, rel + e.name, st, flags))
    for d in subdirs:
        out += _walk(d.path, rel + d.name + "/", excluded, rules, links, inside, outside)
    return out


def stageless_files(folder: Path, excluded: list[Path]) -> int:
    """How many ``.glsl`` files under ``folder`` (real) have no stage, not
    counting ``excluded`` real folders (for the warning of a folder where
    nothing is a shader)."""
    n = 0
    skip = {str(e) for e in excluded}
    for dirpath, dirnames, names in os.walk(folder):
        dirnames[:] = [d for d in dirnames if not d.startswith(".") and d not in SKIP_DIRS
                       and os.path.join(dirpath, d) not in skip]
        n += sum(1 for f in names if f.endswith(".glsl") and stage_of(f) is None)
    return n


def scene_jobs(scene_file: Path, rules: "FileRules | None" = None, strip_glsl: bool = False) -> list[ShaderJob]:
    """Exactly the shader variants the pipelines of ``scene_file`` use,
    rooted at the scene file's folder, with the file rules' target env and
    defines (the stage is the description's) and the build's output names.
    Raises ConfigError for a bad file."""
    from ..pipelines.schema import load_pipeline_file

    desc = load_pipeline_file(scene_file)
    root = desc.path.parent
    jobs = []
    for ref in desc.shaders():
        rel = ref.path.relative_to(root).as_posix()
        flags = rules.flags(ref.path) if rules else FileFlags()
        jobs.append(ShaderJob(ref.path, root, rel, ref.stage, ref.defines, target_env=flags.target_env,
                              file_defines=flags.defines, strip_glsl=strip_glsl))
    return sorted(jobs, key=lambda j: (j.rel, j.defines))


def plan_jobs(settings: BuildSettings, notes: list[str] | None = None) -> list[ShaderJob]:
    """Every job of a full build of ``settings`` (scene, or tree + permutations);
    ``notes`` gets a warning per folder symlink left out."""
    if settings.scene is not None:
        jobs = scene_jobs(settings.scene, settings.rules, settings.output_names == "strip-glsl")
    else:
        excluded = [settings.out_dir.resolve(), settings.cache_dir.resolve()]
        links: list[tuple[str, str]] = []
        jobs = expand_permutations(discover(settings.sources, excluded, settings.rules, settings.stage,
                                            settings.output_names == "strip-glsl", links,
                                            settings.allow_outside_sources, settings.tree_roots),
                                   settings.permutations, settings.max_variants, settings.config_file)
        if notes is not None:
            notes += [left_out(p, kind) for p, kind in links]
    if notes is not None:
        from .unmatched import unmatched_keys

        notes += unmatched_keys(settings, jobs)
    first: dict[str, ShaderJob] = {}
    for j in jobs:
        other = first.setdefault(j.output_rel, j)
        if other is not j:
            raise UsageError(f"{display(other.source)} and {display(j.source)} would both be written to "
                             f"{display(settings.out_dir / j.output_rel)}",
                             hint="build them into different output folders (-o), or rename one")
    return jobs


def left_out(path: str, kind: str) -> str:
    """The warning for an entry named like a shader (or a folder symlink) that the walk left out."""
    if kind == "link":
        return f"{display(path)}: a symlink to a folder, not followed (name its target as a SRC to build it)"
    if kind == "folder":
        return f"{display(path)}: a folder named like a shader; searched for shaders, not built"
    try:
        target = os.readlink(path)
    except OSError:
        target = "?"
    return f"{display(path)}: a symlink to {target}, which does not exist; not built"


def empty_warning(settings: BuildSettings, src: Path) -> str:
    """The warning for a source folder where no shader was found; where it
    holds stage-less ``.glsl`` files (a tree like FSR2's), how to give them one."""
    real = src.resolve()
    n = stageless_files(real, [settings.out_dir.resolve(), settings.cache_dir.resolve()]) if src.is_dir() else 0
    if not n:
        return f"{display(src)}: no shaders found; nothing built or removed there"
    # a rule as the config in use spells it, its glob relative to that file's folder (where rules match)
    config = settings.config_file or settings.options.project_dir / "himalaya-shaderc.toml"
    table = "[tool.himalaya-shaderc.files]" if config.name == "pyproject.toml" else "[files]"
    glob = Path(os.path.relpath(lexical(src), lexical(config).parent)).as_posix() + "/*.glsl"   # rules match as typed
    where = display(config) + ("" if settings.config_file else " (a new file)")
    return (f"{display(src)}: none of its {n} .glsl files has a shader stage, so nothing was built or removed "
            "there; name them <name>.<stage>.glsl, or give their stage in a rule of the config, e.g. "
            f'in {where}, {table} "{glob}" = {{ stage = "comp" }}')
