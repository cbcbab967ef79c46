"""One owner of the cache folder's layout: cache/layout.py."""
from __future__ import annotations

import re
from pathlib import Path

from himalaya_shaderc.cache.layout import AUX_DIRS, SLOTS, CacheLayout

PACKAGE = Path(__file__).resolve().parent.parent / "himalaya_shaderc"
# a path built from a cache folder by hand: an auxiliary folder, the run log, or a key's folder
BY_HAND = re.compile(r'/ "(?:%s)"|"stats\.log"|\[:2\] /' % "|".join(AUX_DIRS))


def test_the_layout() -> None:
    layout = CacheLayout(Path("/c"))
    key = "ab" + "0" * 62
    assert layout.entry(key) == (Path(f"/c/ab/{key}.spv"), Path(f"/c/ab/{key}.meta"))
    assert layout.entry(key, SLOTS - 1) == (Path(f"/c/ab/{key}.{SLOTS - 1}.spv"), Path(f"/c/ab/{key}.{SLOTS - 1}.meta"))
    assert layout.stats_log == Path("/c/stats.log")
    assert [layout.builds, layout.pipelines, layout.reflect, layout.remote] == layout.aux_dirs()


def test_no_path_inside_a_cache_folder_is_built_elsewhere() -> None:
    owner = PACKAGE / "cache" / "layout.py"
    remote = PACKAGE / "cache" / "remote"     # a remote's own folder (file://) is not a cache folder
    found = [f"{p.relative_to(PACKAGE)}:{n}: {line.strip()}"
             for p in sorted(PACKAGE.rglob("*.py")) if p != owner and remote not in p.parents
             for n, line in enumerate(p.read_text().splitlines(), 1) if BY_HAND.search(line)]
    assert found == []
