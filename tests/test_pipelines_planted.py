"""tests/data/planted_pipelines/CASE/case.toml: one planted mistake (or one
legal choice) per folder, with the verdict it must get. Replacing ``old``
by ``new`` in tests/data/pipelines_classic.toml (the folder's ``shaders/``
copied beside it) gives pipeline ``pipeline`` the status ``status``; where
the case names a ``message``, that pipeline has it with ``severity`` (error
by default), naming the pipeline, the TOML ``key`` and its line. A
``refused`` file is a schema error naming the key. Runs in-process on
lavapipe with the validation layer; one case runs the real CLI."""
from __future__ import annotations

import json
import re
import shutil
import tomllib
from pathlib import Path

import pytest

from support import cli
from pipelines_support import classic, edit, project  # noqa: F401  (fixtures)

CASES = Path(__file__).parent / "data" / "planted_pipelines"
CASE_KEYS = {"old", "new", "pipeline", "status", "severity", "key", "message"}


def plant(project: Path, case: str) -> dict:
    spec = tomllib.loads((CASES / case / "case.toml").read_text())
    assert set(spec) <= CASE_KEYS and {"old", "new", "pipeline", "status"} <= set(spec), spec
    if (CASES / case / "shaders").is_dir():
        shutil.copytree(CASES / case / "shaders", project / "shaders", dirs_exist_ok=True)
    edit(project, spec["old"], spec["new"])
    return spec


def check(project: Path, only: str) -> dict:
    """``pipelines --json --only ONLY`` in this process."""
    from himalaya_shaderc.cli.pipelines import _run

    return _run(Path("shaders/pipelines.toml"), "lavapipe", 1, (only,), None, None, None, None, 120.0,
                True).to_json()


@pytest.mark.parametrize("case", sorted(p.name for p in CASES.iterdir()))
def test_planted_mistake_gets_its_verdict(classic: Path, case: str, monkeypatch) -> None:
    from himalaya_shaderc.errors import ConfigError

    project = classic
    monkeypatch.chdir(project)
    spec = plant(project, case)
    name = spec["pipeline"]
    if spec["status"] == "refused":
        with pytest.raises(ConfigError) as e:
            check(project, name)
        assert f"pipeline '{name}'" in str(e.value) and f"key '{spec['key']}'" in str(e.value), str(e.value)
        assert spec["message"] in str(e.value)
        assert e.value.line is not None
        return
    res = next(r for r in check(project, name)["pipelines"] if r["name"].split("@")[0] == name)
    assert res["status"] == spec["status"], res
    ours = [m for m in res["messages"] if m.get("key")]
    if "message" not in spec:
        assert [m for m in ours if m["severity"] in ("error", "warning")] == [], res
        return
    hit = [m for m in ours if m["message"] == spec["message"]]
    assert hit, [m["message"] for m in res["messages"]]
    m = hit[0]
    assert m["severity"] == spec.get("severity", "error"), m
    assert (m["pipeline"], m["key"]) == (name, spec["key"]), m
    assert isinstance(m["line"], int) and m["line"] > 0, m
    text = (project / "shaders" / "pipelines.toml").read_text().splitlines()
    # the line is the key's, in the pipeline's table or in the layout it names
    assert re.match(rf"\s*(\[|{{|{re.escape(spec['key'])}\b|.*\b(binding|count|stages|location)\b)",
                    text[m["line"] - 1]), (m, text[m["line"] - 1])
    assert not m["vuid"], m      # no pseudo-VUID: this tool's findings are not the layer's


def test_a_planted_mistake_through_the_cli_names_the_file_line_pipeline_and_key(classic: Path) -> None:
    project = classic
    plant(project, "miss_index_out_of_range")
    p = cli("pipelines", "shaders/pipelines.toml", "--only", "path_tracing", cwd=project, check_rc=1)
    line = next(i for i, t in enumerate((project / "shaders" / "pipelines.toml").read_text().splitlines(), 1)
                if t.startswith("miss = "))
    assert (f"shaders/pipelines.toml:{line}: pipeline 'path_tracing', key 'miss': error: rt/closesthit.rchit: "
            "traceRayEXT uses miss index 1, but miss lists 1 shader(s) (0 = rt/miss.rmiss)") in p.stderr, p.stderr
    assert "himalaya-shaderc-interface" not in p.stderr
    assert "Traceback" not in p.stderr


def test_layer_messages_name_the_pipeline_key_and_line_and_keep_the_raw_text_for_verbose(classic: Path) -> None:
    """2^20 samplers pass the static check and the layer refuses the
    pipeline layout: each message names the key, with its VUID and one line
    of spec text; handles and MessageIDs only under -v."""
    project = classic
    edit(project, "count = 4096", "count = 1048576")
    p = cli("pipelines", "shaders/pipelines.toml", "--only", "forward", "--json", cwd=project, check_rc=1)
    res = json.loads(p.stdout)["pipelines"][0]
    errors = [m for m in res["messages"] if m["severity"] == "error"]
    assert res["status"] == "failed" and errors, res
    lines = (project / "shaders" / "pipelines.toml").read_text().splitlines()
    layouts = next(i for i, t in enumerate(lines, 1) if i > 60 and t.startswith("layouts = "))   # forward's
    for m in errors:
        assert m["vuid"].startswith("VUID-VkPipelineLayoutCreateInfo-"), m
        assert (m["pipeline"], m["key"], m["file"], m["line"]) == ("forward", "layouts", "shaders/pipelines.toml",
                                                                   layouts), m
        assert m["message"].startswith("vkCreatePipelineLayout(): ") and "MessageID" not in m["message"], m
        assert "\n" not in m["spec"] and "https://" not in m["spec"] and m["spec"].endswith(
            ("maxPerStageDescriptorUpdateAfterBindSamplers", "maxPerStageDescriptorUpdateAfterBindSampledImages",
             "maxDescriptorSetUpdateAfterBindSamplers", "maxDescriptorSetUpdateAfterBindSampledImages")), m
        assert "MessageID = 0x" in m["raw"], m
    text = cli("pipelines", "shaders/pipelines.toml", "--only", "forward", cwd=project, check_rc=1).stderr
    assert (f"  shaders/pipelines.toml:{layouts}: pipeline 'forward', key 'layouts': error: "
            f"{errors[0]['vuid']}: {errors[0]['message']}\n      the spec: {errors[0]['spec']}\n") in text, text
    assert "MessageID" not in text and "handle = " not in text, text
    verbose = cli("pipelines", "shaders/pipelines.toml", "--only", "forward", "-v", cwd=project, check_rc=1).stderr
    assert f"      layer: Validation Error: [ {errors[0]['vuid']} ] Object 0: handle = " in verbose, verbose


def test_every_failure_names_the_pipeline_and_the_key(classic: Path, monkeypatch) -> None:
    """A shader that does not compile fails its pipelines with messages on
    the key that names it (fragment here), the diagnostic kept whole."""
    project = classic
    monkeypatch.chdir(project)
    (project / "shaders" / "broken.frag").write_text("#version 460\nvoid main() { undefined_call(); }\n")
    edit(project, 'fragment = "tonemapping.frag"', 'fragment = "broken.frag"')
    res = next(r for r in check(project, "tonemapping")["pipelines"])
    assert res["status"] == "failed", res
    errors = [m for m in res["messages"] if m["severity"] == "error"]
    assert errors and all((m["pipeline"], m["key"]) == ("tonemapping", "fragment") for m in errors), errors
    line = next(i for i, t in enumerate((project / "shaders" / "pipelines.toml").read_text().splitlines(), 1)
                if t == 'fragment = "broken.frag"')
    assert {m["line"] for m in errors} == {line}, errors
    assert any("broken.frag:2:" in m["message"] and "undefined_call" in m["message"] for m in errors), errors


def test_unsupported_and_skipped_verdicts_name_the_key_that_asks(classic: Path, monkeypatch) -> None:
    project = classic
    monkeypatch.chdir(project)
    # lavapipe lacks extendedDynamicState3RasterizationStream and storageInputOutput16
    edit(project, 'name = "skybox"', 'name = "skybox"\ndynamic_states = ["viewport", "scissor", "rasterization_stream"]')
    edit(project, 'name = "tonemapping"', 'name = "tonemapping"\nrequires = ["storage_input_output16"]')
    res = {r["name"]: r for r in check(project, "skybox")["pipelines"] + check(project, "tonemapping")["pipelines"]}
    assert res["skybox"]["status"] == "unsupported"
    assert [(m["pipeline"], m["key"]) for m in res["skybox"]["messages"]] == [("skybox", "dynamic_states")], res
    assert res["tonemapping"]["status"] == "skipped"
    assert [(m["pipeline"], m["key"]) for m in res["tonemapping"]["messages"]] == [("tonemapping", "requires")], res
