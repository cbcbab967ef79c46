"""Mesh, task, geometry and tessellation pipelines on lavapipe with the
validation layer: corpus samples described from their sources
(tests/data/pipeline_kinds/) and a matrix of planted mistakes
(tests/data/pipeline_mistakes/)."""
from __future__ import annotations

import json
import re
import shutil
import tomllib
from pathlib import Path

import pytest

from support import CORPUS, DATA, cli

KINDS = DATA / "pipeline_kinds"
MISTAKES = DATA / "pipeline_mistakes"
# corpus sample -> its pipelines' verdicts on lavapipe (which offers VK_EXT_mesh_shader with task shaders)
SAMPLES = {"meshshader": {"meshshader": "ok"}, "geometryshader": {"normal_debug": "ok"},
           "viewportarray": {"scene": "ok"}, "tessellation": {"pntriangles": "ok", "passthrough": "ok"},
           "displacement": {"displacement": "ok"}}


def verdicts(folder: Path, toml: str = "pipelines.toml", rc: int | None = None) -> dict[str, dict]:
    p = cli("pipelines", toml, "--json", "--force", cwd=folder, check_rc=rc)
    return {r["name"]: r for r in json.loads(p.stdout)["pipelines"]}


def corpus_sample(tmp_path: Path, sample: str) -> Path:
    """The sample's shaders (a temporary copy: a pipelines file names shaders
    inside its own folder) with its description from tests/data beside them."""
    if not CORPUS.is_dir():
        pytest.skip(f"{CORPUS} is absent (the shared corpus is not checked out beside the repo)")
    folder = tmp_path / sample
    shutil.copytree(CORPUS / sample, folder)
    shutil.copy(KINDS / sample / "pipelines.toml", folder / "pipelines.toml")
    return folder


@pytest.mark.parametrize("sample", sorted(SAMPLES))
def test_corpus_sample_described_from_its_sources_is_ok(tmp_path: Path, sample: str) -> None:
    res = verdicts(corpus_sample(tmp_path, sample), rc=0)
    assert {n: r["status"] for n, r in res.items()} == SAMPLES[sample], res
    assert all(not r["messages"] for r in res.values()), res


def test_mesh_pipeline_enables_mesh_and_task_shaders(tmp_path: Path) -> None:
    folder = corpus_sample(tmp_path, "meshshader")
    p = cli("pipelines", "pipelines.toml", "--json", "--force", cwd=folder, check_rc=0)
    enabled = json.loads(p.stdout)["summary"]["enabled"]
    assert {"mesh.meshShader", "mesh.taskShader"} <= set(enabled["features"])
    assert "VK_EXT_mesh_shader" in enabled["extensions"]


CASES = sorted(p.name for p in MISTAKES.iterdir() if p.is_dir() and not p.name.startswith("_"))


@pytest.mark.parametrize("case", CASES)
def test_planted_mistake(tmp_path: Path, case: str) -> None:
    """tests/data/pipeline_mistakes/CASE: the verdict and the message of expect.toml."""
    expect = tomllib.loads((MISTAKES / case / "expect.toml").read_text())
    assert set(expect) <= {"verdict", "pipeline", "message"}, expect
    shutil.copytree(MISTAKES / "_shaders", tmp_path, dirs_exist_ok=True)
    shutil.copy(MISTAKES / case / "pipelines.toml", tmp_path / "pipelines.toml")
    verdict, name = expect["verdict"], expect["pipeline"]
    if verdict == "refused":
        err = cli("pipelines", "pipelines.toml", cwd=tmp_path, check_rc=2).stderr
        assert re.search(rf"pipelines\.toml:\d+: pipeline '{name}', key '\w+': ", err), err
        assert expect["message"] in err, err
        return
    res = verdicts(tmp_path, rc=0 if verdict == "ok" else 1)
    assert res[name]["status"] == verdict, res
    texts = [m["message"] for m in res[name]["messages"] if m["severity"] == "error"]
    if verdict == "ok":
        assert texts == [], res
    else:
        assert any(t.endswith(expect["message"]) for t in texts), texts
        if verdict == "failed":   # known invalid: never given to the driver
            assert res[name]["driver_seconds"] == 0.0
