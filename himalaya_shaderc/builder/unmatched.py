"""The config file's ``permutations`` keys and ``[files]`` globs that
match no shader: a warning each (a typo silently drops variants or a
rule), not an error, since a glob may match nothing on some branches."""
from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import HimalayaError
from ..paths import display, lexical
from ..tomltext import key_lines
from .plan import ShaderJob, discover

if TYPE_CHECKING:
    from .settings import BuildSettings


def unmatched_keys(settings: BuildSettings, jobs: list[ShaderJob]) -> list[str]:
    """A warning for each ``permutations`` key and ``[files]`` glob of the
    config file that matches no shader of this build nor of the config's
    own trees (``settings.trees``): a typo, or a shader not on this
    branch. A key for a shader outside what this build scans (a subfolder,
    a scene) matches one of the trees, so it is no warning. The trees are
    walked only when a key matches nothing this build has."""
    rules = settings.rules.rules if settings.rules else ()
    perms = [k for k in settings.permutations if not any(j.rel == k for j in jobs)]
    globs = [(g, rx) for g, rx, _ in rules if not any(rx.match(_rule_rel(settings, j.source)) for j in jobs)]
    if not (perms or globs) or settings.config_file is None:
        return []
    trees = [t for t in settings.trees if t.exists()]
    if set(trees) - {lexical(s) for s in settings.sources}:
        excluded = [settings.out_dir.resolve(), settings.cache_dir.resolve()]
        try:
            more = discover(trees, excluded, settings.rules, None, False, None, True)
        except HimalayaError:
            more = []
        perms = [k for k in perms if not any(j.rel == k for j in more)]
        globs = [(g, rx) for g, rx in globs if not any(rx.match(_rule_rel(settings, j.source)) for j in more)]
    config = settings.config_file
    text = config.read_text(errors="replace")
    lines = key_lines(text)
    under = ", ".join(display(t) + "/" for t in settings.trees) or "the source folders"
    example = display(settings.trees[0]) + "/" if settings.trees else ""
    base = display(config.parent) if config.parent != Path.cwd() else "."
    out = []

    def at(key: str, table: str) -> str:
        line = lines.get(key) or lines.get(table)
        return display(config) + (f":{line}" if line else "")

    for k in perms:
        out.append(f"{at(k, 'permutations')}: permutations key '{k}' matches no shader under {under}, so it makes "
                   "no variants; a key is the shader's path relative to its source folder (e.g. 'fx/blur.frag' "
                   f"for {example}fx/blur.frag): check its spelling")
    for g, _ in globs:
        out.append(f"{at(g, 'files')}: [files] glob '{g}' matches no shader under {under}, so its rule "
                   f"applies to nothing; a glob is a path relative to the config file's folder ({base}): check its "
                   "spelling")
    return out


def _rule_rel(settings: BuildSettings, source: Path) -> str:
    """``source`` as the config's rules match it: relative to their base."""
    assert settings.rules is not None
    return os.path.relpath(source, settings.rules.base).replace(os.sep, "/")
