"""Phase 3 of a build, reconcile the output folder with what it built: the
manifest (this build's entries merged into the one on disk, under a lock,
so builds into one folder keep each other's entries), removal of outputs
whose shader is gone, the tree depfile, and --scene's one output per group
of identical variants."""
from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any

from ..cache.compiler import CachedShaderCompiler
from ..errors import EnvironmentError_, UsageError
from ..paths import depfile_of, display, folder_prefix, lexical, same_file
from .identical import identical_groups
from .journal import Journal, discard
from .outcome import ShaderOutcome
from .outputs import (MANIFEST, depfile_text, file_digest, load_manifest, manifest_bytes, needs_write,
                      read_manifest, remove_debris, remove_stale, tree_deps, write_if_changed)
from .plan import ShaderJob, empty_warning
from .settings import BuildSettings


@dataclasses.dataclass
class Reconciled:
    """What reconciling the output folder did (or, with --check, would do)."""
    removed: list[str]                  # outputs removed, relative to OUT
    check_changes: list[str]            # --check: outputs (and the manifest) that would change
    manifest_changed: bool
    groups: list[list[ShaderOutcome]]   # identical variants, each in output order
    same_as: dict[str, str]             # --scene: output -> the output written for it (relative to OUT)
    warnings: list[str]
    manifest_xxh3: str | None = None    # of the manifest this build left (None with --check)
    tree_depfile_xxh3: str | None = None    # of the manifest's depfile this build left


@dataclasses.dataclass(frozen=True)
class Scope:
    """Which manifest entries this build may drop: those whose source lies
    under one of ``prefixes`` (``/``-terminated folders, as the sources are spelt)."""
    prefixes: list[str]
    rels_of: dict[str, set[str]]        # source -> the stems of its output names now: its rel, and less .glsl
    scene: bool


def reconcile(settings: BuildSettings, cached: CachedShaderCompiler, out_dir: Path, outcomes: list[ShaderOutcome],
              every: list[ShaderJob], notes: list[str], tree_depfile: bool,
              previous: dict[str, tuple[str, str]] | None = None, journal: Journal | None = None) -> Reconciled:
    """Bring ``out_dir`` in line with ``outcomes``. ``every`` is every job
    that exists now (for a partial build, more than it built); ``notes``
    are the plan's warnings; ``previous`` is what the build index recorded
    of the outputs (output -> (source, XXH3)), used when the manifest on
    disk cannot be read; ``journal`` is this build's (journal.py): what it
    and killed builds wrote is folded into the manifest."""
    groups = identical_groups(outcomes, digest=lambda o: o.digest[0] if o.ok and o.digest else None,
                              job=lambda o: o.job) if any(o.job.defines for o in outcomes) else []
    same_as = _map_identical(groups, out_dir) if settings.scene is not None else {}
    scope, empty = _scope(settings, every)
    warnings = settings.notes + notes + [empty_warning(settings, s) for s in empty]
    if settings.stage is not None and settings.scene is None:
        warnings += [f"--stage {settings.stage.value} applies only to shader files named on the command "
                     f"line, not to the folder {display(s)}; give a folder's files a stage with a [files] "
                     "rule in the config" for s in settings.sources if s.is_dir()]
    done = _merge_manifest(settings, cached, out_dir, outcomes, every, scope, same_as, previous or {}, warnings,
                           journal)
    if tree_depfile:
        _tree_depfile(settings, every, outcomes, out_dir / MANIFEST, done, warnings)
    mapped = [rel for rel in same_as if (out_dir / rel).exists()]    # written before the mapping
    if not settings.check:
        _remove_mapped(out_dir, mapped, warnings)
        if done.manifest_changed or any(o.report.changed for o in outcomes):
            remove_debris(out_dir, {out_dir} | {(out_dir / o.job.output_rel).parent for o in outcomes})
    return dataclasses.replace(done, groups=groups, same_as=same_as, warnings=warnings)


def refuse_taken_outputs(cached: CachedShaderCompiler, out_dir: Path, jobs: list[ShaderJob]) -> None:
    """Raise UsageError, before anything is written, when a job's output is
    listed in the manifest as the output of another source that still
    exists, as ninja refuses two rules for one output: a second tree built
    into the folder, a copy of the tree at another path, a file or
    subfolder named on its own whose output name the tree gives another
    file. The same file by another path (the tree through a link to it,
    or recorded under another project) is no other source, and an output
    deleted by hand is no longer anyone's."""
    old = read_manifest(out_dir)["outputs"]
    taken: list[tuple[ShaderJob, Path]] = []
    for j in jobs:
        entry = old.get(j.output_rel)
        source = entry.get("source") if isinstance(entry, dict) else None
        if not isinstance(source, str) or source == cached.rel(j.source):
            continue
        other = cached.abs(source)
        if other.is_file() and not same_file(other, j.source) and (out_dir / j.output_rel).exists():
            taken.append((j, other))
    if taken:
        j, other = taken[0]
        n = len(taken) - 1
        more = f" (and {n} more output{'s' if n > 1 else ''} of other sources)" if n else ""
        raise UsageError(f"{display(j.source)} would be written to {display(out_dir / j.output_rel)}, which "
                         f"{display(out_dir / MANIFEST)} lists as the output of {display(other)}, and that file "
                         f"still exists{more}; nothing was written",
                         hint="build each tree into its own output folder with -o; or, if this source replaces "
                              f"that one, delete {display(other)} (or the output) first")


def _map_identical(groups: list[list[ShaderOutcome]], out_dir: Path) -> dict[str, str]:
    """--scene: one output per group; the others' reports name it."""
    same_as: dict[str, str] = {}
    for g in groups:
        first = g[0]
        for o in g[1:]:
            same_as[o.job.output_rel] = first.job.output_rel
            o.report.output = out_dir / first.job.output_rel
            o.report.changed = False
            if first.dep_digest is not None:
                o.dep_digest = first.dep_digest
    return same_as


def manifest_entry(cached: CachedShaderCompiler, job: ShaderJob, digest: tuple[str, int],
                   same_as: str | None = None) -> dict[str, Any]:
    """The manifest's entry for ``job``'s output of ``digest`` (xxh3, size)."""
    entry: dict[str, Any] = {"source": cached.rel(job.source), "stage": job.stage.value,
                             "xxh3": digest[0], "size": digest[1]}
    if job.defines:
        entry["defines"] = [list(d) for d in job.defines]
    if same_as is not None:
        entry["same_as"] = same_as
    if job.target_env:
        entry["target_env"] = job.target_env
    return entry


def _merge_manifest(settings: BuildSettings, cached: CachedShaderCompiler, out_dir: Path,
                    outcomes: list[ShaderOutcome], every: list[ShaderJob], scope: Scope,
                    same_as: dict[str, str], previous: dict[str, tuple[str, str]],
                    warnings: list[str], journal: Journal | None) -> Reconciled:
    """Merge this build's entries into the manifest on disk, under its lock;
    remove the outputs of entries that go. A failed shader keeps its last
    good output and its entry. A manifest that cannot be read is a
    warning; it is rebuilt from this build, and the outputs the build index
    recorded stand in for its entries when deciding what goes."""
    produced = {j.output_rel for j in every}
    manifest_path = out_dir / MANIFEST
    with _manifest_lock(out_dir, settings.check):
        data_on_disk, problem = load_manifest(out_dir)
        journaled, folded = ({}, []) if journal is None or settings.check else journal.fold(
            {o.job.output_rel for o in outcomes if o.ok})
        old = {**data_on_disk["outputs"], **journaled}
        kept = {rel: entry for rel, entry in old.items() if rel in produced or not _stale(cached, rel, entry, scope)}
        # an entry this build does not make whose file is gone (deleted by hand) lists nothing: it goes,
        # and so it is not among the removed
        gone = {rel for rel in kept if rel not in produced and not (out_dir / rel).exists()}
        new = {rel: entry for rel, entry in kept.items() if rel not in gone}
        for o in outcomes:
            if o.ok and o.digest is not None:
                new[o.job.output_rel] = manifest_entry(cached, o.job, o.digest, same_as.get(o.job.output_rel))
        if problem is not None:
            old = {**_recovered(cached, out_dir, previous, produced, scope), **journaled}
            warnings.append(f"{display(manifest_path)} was unreadable ({problem}); rebuilt from this build, "
                            + ("and outputs the build index recorded that this build no longer makes are removed"
                               if previous else "so outputs it listed that this build does not make stay "
                               "(nothing else records them); remove them by hand or rebuild into a clean folder"))
        removed = remove_stale(out_dir, old, set(new) | gone, settings.check)
        data = manifest_bytes(new)
        changed = needs_write(manifest_path, data)
        check_changes: list[str] = []
        if settings.check:
            mapped = [rel for rel in same_as if (out_dir / rel).exists()]
            check_changes = sorted([o.job.output_rel for o in outcomes if o.report.changed] + mapped
                                   + [o.job.output_rel + ".d" for o in outcomes if o.dep_changed]
                                   + ([MANIFEST] if changed else []))
        elif changed:
            try:
                write_if_changed(manifest_path, data)
            except OSError as e:
                raise EnvironmentError_(f"cannot write {display(manifest_path)}: {e.strerror} (outputs written so "
                                        "far are complete; the next build rewrites the manifest)",
                                        hint="free disk space or choose another output folder with -o") from e
        discard(folded)
    return Reconciled(removed, check_changes, changed, [], {}, [], None if settings.check else file_digest(data))


def _recovered(cached: CachedShaderCompiler, out_dir: Path, previous: dict[str, tuple[str, str]],
               produced: set[str], scope: Scope) -> dict[str, Any]:
    """The build index's outputs that this build would drop, as manifest
    entries for removal: only those whose file still holds the bytes the
    index recorded, so no file the tool did not write goes."""
    gone: dict[str, Any] = {}
    for rel, (source, digest) in previous.items():
        entry = {"source": cached.rel(Path(source))}
        if rel in produced or not _stale(cached, rel, entry, scope):
            continue
        try:
            if file_digest((out_dir / rel).read_bytes()) == digest:
                gone[rel] = entry
        except OSError:
            continue
    return gone


def _tree_depfile(settings: BuildSettings, jobs: list[ShaderJob], outcomes: list[ShaderOutcome],
                  manifest_path: Path, done: Reconciled, warnings: list[str]) -> None:
    """Write ``OUT/manifest.json.d`` (--check: say whether it would change):
    one make/ninja rule for the whole tree, whose prerequisites are the
    inputs and the outputs in place; none, with a warning, when a path
    cannot be written in it."""
    reports = [o.report for o in outcomes]
    extra = [p for p in (settings.config_file, settings.scene) if p is not None]
    extra += [s for s in settings.sources if s.is_dir()]
    deps = tree_deps([(j.source, j.root) for j in jobs], [i for r in reports for i in r.includes],
                     [p for r in reports for p in r.probes], [Path(os.path.abspath(p)) for p in extra])
    # the outputs in place too: make or ninja re-runs the tool when one is deleted or overwritten
    outputs = sorted(o.report.output for o in outcomes if o.ok)
    # the stamp first: ninja wants the depfile to name the edge's first output
    targets = ([str(settings.stamp)] if settings.stamp else []) + [settings.dep_path(manifest_path, output=True)]
    try:
        text = depfile_text(targets, [settings.dep_path(d) for d in deps]
                            + [settings.dep_path(p, output=True) for p in outputs]).encode()
    except ValueError as e:
        warnings.append(f"{display(manifest_path)}.d not written: {e}")
        return
    if not settings.check:
        write_if_changed(depfile_of(manifest_path), text)
        done.tree_depfile_xxh3 = file_digest(text)
    elif needs_write(depfile_of(manifest_path), text):
        done.check_changes = sorted(done.check_changes + [MANIFEST + ".d"])


def _remove_mapped(out_dir: Path, mapped: list[str], warnings: list[str]) -> None:
    """--scene: remove the outputs (and depfiles) written before their variant was mapped to another."""
    for rel in mapped:
        for path in (out_dir / rel, depfile_of(out_dir / rel)):
            try:
                path.unlink()
            except FileNotFoundError:
                pass
            except OSError as e:
                warnings.append(f"cannot remove {display(path)}: {e.strerror}")


def _scope(settings: BuildSettings, jobs: list[ShaderJob]) -> tuple[Scope, list[Path]]:
    """The folders whose outputs this build owns: the scene's folder, or
    each SRC folder in which it found a shader. Named files own nothing but
    their own outputs. Also the SRC folders with no shader at all (a
    warning; they own nothing)."""
    rels_of: dict[str, set[str]] = {}
    for j in jobs:
        # both stems, so an output named under the other --output-names is this source's too
        rels_of.setdefault(str(j.source), set()).update({j.rel, j.rel.removesuffix(".glsl")})
    if settings.scene is not None:
        return Scope([folder_prefix(settings.scene.resolve().parent)], rels_of, True), []
    found = list(rels_of)
    prefixes, empty = [], []
    for s in settings.sources:
        if not s.is_dir():
            continue
        prefix = folder_prefix(lexical(s))     # as the sources are named: typed
        if any(f.startswith(prefix) for f in found):
            prefixes.append(prefix)
        else:
            empty.append(s)
    return Scope(prefixes, rels_of, False), empty


def _stale(cached: CachedShaderCompiler, rel: str, entry: Any, scope: Scope) -> bool:
    """Whether an earlier manifest entry that this build does not produce
    goes: its source lies in the build's scope and is gone (or, for a
    scene, is not selected), or it is an output of a source built now,
    named from its rel under the same root, that this build no longer makes
    (a permutation dropped, --output-names changed). A source built now
    under another root (a subfolder named on its own) keeps its output."""
    source = entry.get("source") if isinstance(entry, dict) else None
    if not isinstance(source, str):
        return False
    path = str(cached.abs(source))
    if not any(path.startswith(prefix) for prefix in scope.prefixes):
        return False
    if scope.scene:
        return True
    rels = scope.rels_of.get(path)
    return not rels or any(rel.startswith(r + ".") for r in rels)


OLD_LOCK = ".manifest.lock"


class _manifest_lock:
    """An exclusive lock on the output folder itself (flock on the folder's
    descriptor) while a build merges its entries into the manifest, so the
    lock leaves no file in a folder of the user's (for an in-place build,
    the source folder). A file system that cannot lock a folder (flock on
    NFS needs a descriptor open for writing) locks ``OUT/.manifest.lock``
    instead, which then stays. None for --check, which writes nothing."""

    def __init__(self, out_dir: Path, check: bool) -> None:
        self.out_dir = None if check else out_dir
        self.fd: int | None = None

    def __enter__(self) -> None:
        if self.out_dir is None:
            return
        import errno
        import fcntl

        path = self.out_dir
        try:
            self.fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
            try:
                fcntl.flock(self.fd, fcntl.LOCK_EX)
            except OSError as e:
                if e.errno not in (errno.EBADF, errno.ENOLCK, errno.EOPNOTSUPP, errno.EINVAL):
                    raise
                os.close(self.fd)
                self.fd = None
                path = self.out_dir / OLD_LOCK
                self.fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o666)
                fcntl.flock(self.fd, fcntl.LOCK_EX)
                return
        except OSError as e:
            if self.fd is not None:
                os.close(self.fd)
                self.fd = None
            raise EnvironmentError_(f"cannot lock {display(path)}: {e.strerror}",
                                    hint="fix the output folder's permissions or choose another with -o") from e
        _remove_old_lock(self.out_dir / OLD_LOCK)

    def __exit__(self, *exc: object) -> None:
        if self.fd is not None:
            os.close(self.fd)      # closing releases the lock
            self.fd = None


def _remove_old_lock(path: Path) -> None:
    """Remove the empty lock file that builds before the folder lock left in
    every output folder (a file that is not empty is not ours)."""
    try:
        if path.lstat().st_size == 0 and path.is_file() and not path.is_symlink():
            path.unlink()
    except OSError:
        pass
