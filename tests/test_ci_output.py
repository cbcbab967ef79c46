"""What CI scripts read: --check exit codes, one report per error, JUnit
that always parses, -q that is quiet."""
from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from pathlib import Path

from support import cli, write
from himalaya_shaderc.pipelines.report import CheckReport, PipelineResult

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


# ------------------------------------------------------------------ --check

def test_check_tells_would_change_from_failed_to_compile(tmp_path):
    tree(tmp_path)
    cli("build", cwd=tmp_path, check_rc=0)
    cli("build", "--check", cwd=tmp_path, check_rc=0)
    (tmp_path / "shaders/s1.frag").write_text(FRAG.format(e="f() * 7.0"))
    p = cli("build", "--check", cwd=tmp_path, check_rc=1)            # only would change
    assert "would change: build/shaders/s1.frag.spv" in p.stderr
    (tmp_path / "shaders/s2.frag").write_text("#version 450\nvoid main() { nope; }\n")
    p = cli("build", "--check", cwd=tmp_path, check_rc=3)            # failed to compile
    assert "s2.frag:2: error" in p.stderr
    doc = json.loads(cli("build", "--check", "--json", cwd=tmp_path, check_rc=3).stdout)["summary"]
    assert doc["failed"] == 1 and doc["would_change"] == ["manifest.json", "s1.frag.spv"]


def test_check_lists_a_deleted_shader_once(tmp_path):
    tree(tmp_path)
    cli("build", cwd=tmp_path, check_rc=0)
    (tmp_path / "shaders/alone.frag").unlink()
    p = cli("build", "--check", cwd=tmp_path, check_rc=1)
    assert p.stderr.count("alone.frag.spv") == 1, p.stderr
    assert "would remove: build/shaders/alone.frag.spv" in p.stderr
    doc = json.loads(cli("build", "--check", "--json", cwd=tmp_path, check_rc=1).stdout)["summary"]
    assert doc["removed"] == ["alone.frag.spv"] and doc["would_change"] == ["manifest.json"]


# ------------------------------------------------------------------ one error, one report

def test_a_header_typo_is_reported_once_with_its_dependents(tmp_path):
    tree(tmp_path)
    (tmp_path / "shaders/common.glsl").write_text("float f() { return 1.0 }\n")
    p = cli("build", cwd=tmp_path, check_rc=1)
    errors = [line for line in p.stderr.splitlines() if "error:" in line]
    assert len(errors) == 1 and errors[0].startswith("shaders/common.glsl:1: error:"), p.stderr
    assert "in 3 shaders: shaders/s0.frag, shaders/s1.frag, shaders/s2.frag" in p.stderr, p.stderr
    assert p.stderr.count("included from") == 1    # the first failing shader's chain, printed as it failed
    assert p.stderr.rstrip().splitlines()[-1].startswith("1 compiled, 0 cached, 3 failed")


# ------------------------------------------------------------------ -q

def test_quiet_prints_nothing_on_success(tmp_path):
    tree(tmp_path)
    p = cli("build", "-q", cwd=tmp_path, check_rc=0)
    assert (p.stdout, p.stderr) == ("", "")
    p = cli("build", "-q", cwd=tmp_path, check_rc=0)            # a no-op too
    assert (p.stdout, p.stderr) == ("", "")
    (tmp_path / "shaders/s0.frag").write_text("#version 450\nvoid main() { nope; }\n")
    p = cli("build", "-q", cwd=tmp_path, check_rc=1)            # a failure still says so
    assert "s0.frag:2: error" in p.stderr and "1 failed" in p.stderr


# ------------------------------------------------------------------ the README's CI script

def readme_ci_script() -> str:
    from support import REPO

    text = (REPO / "README.md").read_text()
    block = text.split("<!-- ci-script -->\n```bash\n", 1)[1].split("```", 1)[0]
    return block


def test_readme_ci_script_as_written(project):
    import os
    import subprocess
    import sys

    script = readme_ci_script()
    env = dict(os.environ, NO_COLOR="1")
    bin_dir = Path(sys.executable).parent
    env["PATH"] = f"{bin_dir}:{env['PATH']}"
    assert (bin_dir / "himalaya-shaderc").is_file()
    cli("build", cwd=project, check_rc=0)                       # the outputs are committed
    p = subprocess.run(["bash", "-c", script], cwd=project, env=env, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stdout + p.stderr
    root = ET.parse(project / "reports/pipelines.xml").getroot()
    assert root.get("failures") == "0" and int(root.get("tests")) > 5
    f = project / "shaders/skybox.frag"
    f.write_text(f.read_text().replace("void main()", "// edited\nvoid main()"))
    f.write_text(f.read_text().replace("out_color = ", "out_color = vec4(0.5) + "))
    p = subprocess.run(["bash", "-c", script], cwd=project, env=env, capture_output=True, text=True, timeout=600)
    assert p.returncode == 1 and "committed SPIR-V is out of date" in p.stdout, p.stdout + p.stderr
    f.write_text("#version 450\nvoid main() { nope; }\n")
    p = subprocess.run(["bash", "-c", script], cwd=project, env=env, capture_output=True, text=True, timeout=600)
    assert p.returncode == 1 and "a shader does not compile" in p.stdout, p.stdout + p.stderr
