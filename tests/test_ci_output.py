"""What CI scripts read: --check exit codes, one report per error, JUnit
that always parses, -q that is quiet."""
from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from pathlib import Path

from conftest import cli, write
from himalaya_shaderc.pipelines.check import CheckReport, PipelineResult

FRAG = "#version 450\n#include \"common.glsl\"\nlayout(location = 0) out vec4 o;\nvoid main() {{ o = vec4({e}); }}\n"


def tree(root: Path) -> Path:
    return write(root, {"shaders/common.glsl": "float f() { return 1.0; }\n",
                        **{f"shaders/s{i}.frag": FRAG.format(e=f"f() * {i}.0") for i in range(3)},
                        "shaders/alone.frag": "#version 450\nlayout(location = 0) out vec4 o;\n"
                                              "void main() { o = vec4(0.5); }\n"})


# ------------------------------------------------------------------ JUnit

def test_junit_is_valid_xml_whatever_a_name_holds():
    hostile = "a\x01b\x1b[31m<&\"'>]]>\ud800"
    r = CheckReport(Path("p.toml"), [PipelineResult(hostile, "graphics", "failed",
                                                     messages=[{"severity": "error", "message": hostile}]),
                                     PipelineResult("ok", "compute", "ok")], 0.5, None, None, [])
    root = ET.fromstring(r.junit().encode())
    case = next(root.iter("testcase"))
    assert case.get("name") == "a\\u0001b\\u001b[31m<&\"'>]]>\\ud800"
    assert case.find("failure").get("message") == case.get("name")
    assert root.get("tests") == "2" and root.get("failures") == "1"


def test_junit_is_written_for_a_description_error(tmp_path):
    write(tmp_path, {"p.toml": '[[graphics]]\nname = "x\n'})
    p = cli("pipelines", "p.toml", "--junit", "out/report.xml", cwd=tmp_path, check_rc=2)
    root = ET.parse(tmp_path / "out/report.xml").getroot()
    assert (root.get("tests"), root.get("failures")) == ("1", "1")
    failure = next(root.iter("failure"))
    assert "TOML syntax error" in failure.get("message") and "p.toml:2" in failure.get("message"), p.stderr
