"""What a new user's description of a real renderer found in `pipelines`:
verdicts stricter than Vulkan, line numbers, messages and paths. Each test
here failed before its fix. Runs on lavapipe with the validation layer
(CI installs both; nothing skips)."""
from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

from support import cli


def run_json(project: Path, *args: str, rc: int | None = None) -> dict:
    p = cli("pipelines", "shaders/pipelines.toml", "--json", *args, cwd=project, check_rc=rc)
    return json.loads(p.stdout)


def by_name(doc: dict) -> dict[str, dict]:
    return {p["name"]: p for p in doc["pipelines"]}


def edit(project: Path, old: str, new: str) -> None:
    path = project / "shaders" / "pipelines.toml"
    text = path.read_text()
    assert text.count(old) == 1, old
    path.write_text(text.replace(old, new))


def messages(res: dict, severity: str) -> list[str]:
    return [m["message"] for m in res["messages"] if m["severity"] == severity]


GBUFFER = 'color_formats = ["r8g8b8a8_srgb", "r16g16b16a16_sfloat", "r16g16b16a16_sfloat"]'


def test_specialization_of_an_undeclared_constant_is_a_warning(project: Path) -> None:
    # Vulkan ignores map entries whose id the shader does not declare
    edit(project, "specialization = { 0 = 3, 1 = 6 }", "specialization = { 0 = 3, 1 = 6, 7 = 3 }")
    res = by_name(run_json(project, "--only", "gtao", rc=0))["gtao"]
    assert res["status"] == "ok", res
    assert messages(res, "warning") == [
        "gtao.comp: specialization constant 7 is not declared by the shader (it declares ids: 0, 1): "
        "Vulkan ignores it"], res
    assert messages(res, "error") == []


def test_fragment_output_without_an_attachment_is_a_warning(project: Path) -> None:
    # gbuffer.frag writes locations 0..2; a write without an attachment is discarded
    edit(project, GBUFFER, 'color_formats = ["r8g8b8a8_srgb", "r16g16b16a16_sfloat"]')
    res = by_name(run_json(project, "--only", "gbuffer", rc=0))["gbuffer"]
    assert res["status"] == "ok", res           # created, and the validation layer reported no error
    assert messages(res, "warning") == [
        "gbuffer.frag: writes colour output location 2 (vec4), but the pipeline has 2 colour attachment(s): "
        "Vulkan discards that write"], res
    assert messages(res, "error") == []


def test_an_attachment_no_output_writes_is_accepted_with_a_note(project: Path) -> None:
    edit(project, GBUFFER, GBUFFER.replace('"]', '", "r16g16b16a16_sfloat"]'))
    res = by_name(run_json(project, "--only", "gbuffer", rc=0))["gbuffer"]
    assert res["status"] == "ok", res
    assert messages(res, "info") == [
        "gbuffer.frag: colour attachment 3 (r16g16b16a16_sfloat) is not written by the shader"], res
    assert messages(res, "error") == []


def test_this_tools_warnings_show_without_verbose(project: Path) -> None:
    edit(project, "specialization = { 0 = 3, 1 = 6 }", "specialization = { 0 = 3, 1 = 6, 7 = 3 }")
    err = cli("pipelines", "--only", "gtao", real=True, cwd=project, check_rc=0).stderr
    line = _line_of(project, "specialization = { 0 = 3, 1 = 6, 7 = 3 }")
    # the file, the line, the pipeline and the key; no pseudo-VUID
    assert (f"  shaders/pipelines.toml:{line}: pipeline 'gtao', key 'specialization': warning: gtao.comp: "
            "specialization constant 7 is not declared by the shader (it declares ids: 0, 1): Vulkan ignores it\n"
            ) in err, err
    assert "warning" not in cli("pipelines", "--only", "gtao", "-q", cwd=project, check_rc=0).stderr


def _line_of(project: Path, text: str) -> int:
    lines = (project / "shaders" / "pipelines.toml").read_text().splitlines()
    return next(i for i, t in enumerate(lines, 1) if text in t)


def _append(project: Path, text: str) -> int:
    """Append ``text`` to the bundled description; the line it starts on."""
    path = project / "shaders" / "pipelines.toml"
    old = path.read_text()
    path.write_text(old + "\n" + text)
    return len(old.splitlines()) + 2


def test_an_unknown_top_level_table_is_reported_at_its_own_line(project: Path) -> None:
    for text, key, hint in [
        ('[[computes]]\nname = "x"\nshader = "gtao.comp"\n', "computes", "compute"),
        ('[template.x]\nvertex = "forward.vert"\n', "template", "templates"),
        ('[ "templatez" . x ]\nvertex = "forward.vert"\n', "templatez", "templates"),
    ]:
        fresh = project.parent / f"p_{key}"
        shutil.copytree(project, fresh)
        line = _append(fresh, text)
        p = cli("pipelines", "shaders/pipelines.toml", cwd=fresh, check_rc=2)
        assert p.stderr == (f"error: shaders/pipelines.toml:{line}: unknown key '{key}' in the pipelines file; "
                            f"did you mean '{hint}'?\n"), p.stderr
    # a plain key above the first table: its own line too
    path = project / "shaders" / "pipelines.toml"
    path.write_text('\n\nversion = 2\n' + path.read_text())
    p = cli("pipelines", "shaders/pipelines.toml", cwd=project, check_rc=2)
    assert p.stderr.startswith("error: shaders/pipelines.toml:3: unknown key 'version' in the pipelines file"), \
        p.stderr


def _summary(project: Path, *args: str, rc: int) -> str:
    return cli("pipelines", "shaders/pipelines.toml", *args, cwd=project, check_rc=rc).stderr.splitlines()[-1]


def test_the_summary_says_why_no_device_was_needed(project: Path) -> None:
    cli("pipelines", "shaders/pipelines.toml", "--only", "ibl_irradiance", cwd=project, check_rc=0)
    assert re.fullmatch(r"1 cached in \d+\.\d\d s no device needed \(all cached\)",
                        _summary(project, "--only", "ibl_irradiance", rc=0))
    # a set the shader uses is missing: failed by the static check, never created
    edit(project, 'shader = "gtao.comp"\nlayouts = ["global", "bindless", "render_targets"]',
         'shader = "gtao.comp"\nlayouts = ["global", "bindless"]')
    assert re.fullmatch(r"1 failed in \d+\.\d\d s no device needed \(all failed before creation\)",
                        _summary(project, "--only", "gtao", rc=1))
    last = _summary(project, "--only", "gtao", "--only", "ibl_irradiance", rc=1)
    assert re.fullmatch(r"1 cached, 1 failed in \d+\.\d\d s no device needed \(all cached or failed before "
                        r"creation\)", last), last


def test_compile_errors_name_files_as_build_does(project: Path) -> None:
    (project / "shaders" / "gtao.comp").write_text(
        "#version 460\nlayout(local_size_x = 8) in;\nvoid main() { undefined_fn(); }\n")
    build = cli("build", "shaders/gtao.comp", cwd=project, check_rc=1).stderr
    assert build.splitlines()[:2] == ["shaders/gtao.comp:3: error: 'undefined_fn' : no matching overloaded "
                                      "function found", "    void main() { undefined_fn(); }"], build
    assert "compilation terminated" not in build
    res = by_name(run_json(project, "--only", "gtao", rc=1))["gtao"]
    assert [m["message"] for m in res["messages"]] == [
        "shaders/gtao.comp:3: error: 'undefined_fn' : no matching overloaded function found\n"
        "    void main() { undefined_fn(); }"], res
    # from elsewhere, relative to where it is run, as build names it
    res = json.loads(cli("pipelines", "pipelines.toml", "--json", "--only", "gtao", cwd=project / "shaders",
                         check_rc=1).stdout)["pipelines"][0]
    assert res["messages"][0]["message"].startswith("gtao.comp:3: error: 'undefined_fn'"), res


def test_only_names_the_known_pipelines(project: Path) -> None:
    err = cli("pipelines", "--only", "nosuch", cwd=project, check_rc=2).stderr
    assert err.startswith("error: --only nosuch: no such pipeline in pipelines.toml; known pipelines: forward, "), err
    # the schema's other lists say what they list too
    edit(project, 'extends = "lit"\nfragment = "gbuffer.frag"', 'extends = "zzz"\nfragment = "gbuffer.frag"')
    err = cli("pipelines", cwd=project, check_rc=2).stderr
    assert "unknown template 'zzz'; known templates: mesh, lit" in err, err



def test_verbose_says_none_when_nothing_is_enabled(tmp_path: Path) -> None:
    # a compute pipeline that needs no feature, extension or Vulkan 1.x core feature
    (tmp_path / "sh").mkdir()
    (tmp_path / "sh" / "fill.comp").write_text(
        "#version 450\nlayout(local_size_x = 64) in;\n"
        "layout(set = 0, binding = 0) buffer Out { uint v[]; } o;\n"
        "void main() { o.v[gl_GlobalInvocationID.x] = 1u; }\n")
    (tmp_path / "p.toml").write_text(
        '[layouts.out]\nbindings = [{ binding = 0, type = "storage_buffer", stages = ["compute"] }]\n\n'
        '[[compute]]\nname = "fill"\nshader = "sh/fill.comp"\nlayouts = ["out"]\n')
    err = cli("pipelines", "p.toml", "-v", "--target-env", "vulkan1.0", cwd=tmp_path, check_rc=0).stderr
    lines = [x for x in err.splitlines() if x.startswith("enabled (Vulkan ")]
    assert len(lines) == 1 and lines[0].endswith("): none"), err


def _skybox_reads(project: Path, decl: str) -> None:
    path = project / "shaders" / "skybox.frag"
    text = path.read_text()
    assert "layout(location = 0) in vec3 in_direction;" in text
    path.write_text(text.replace("layout(location = 0) in vec3 in_direction;",
                                 f"layout(location = 0) in {decl} in_dir;\n#define in_direction in_dir.xyz"))


def test_a_fragment_input_wider_than_the_vertex_output_fails_before_creation(project: Path) -> None:
    # skybox.vert writes a vec3 at location 0
    _skybox_reads(project, "vec4")
    res = by_name(run_json(project, "--only", "skybox", rc=1))["skybox"]
    assert res["status"] == "failed" and res["driver_seconds"] == 0.0, res   # never created
    assert messages(res, "error") == [
        "skybox.frag: fragment input location 0 is vec4 (4 components), but skybox.vert writes vec3 (3): "
        "the fragment shader reads a component nothing writes"], res


def test_a_fragment_input_narrower_than_the_vertex_output_is_legal(project: Path) -> None:
    _skybox_reads(project, "vec3")
    path = project / "shaders" / "skybox.vert"
    text = path.read_text()
    assert text.count("out_direction") >= 2 and "out vec3 out_direction;" in text
    path.write_text(text.replace("out vec3 out_direction;", "out vec4 out_dir4;\n#define out_direction out_dir4.xyz"))
    res = by_name(run_json(project, "--only", "skybox", rc=0))["skybox"]
    assert res["status"] == "ok", res           # the validation layer agrees: no error


def test_outputs_packed_into_one_location_feed_a_wider_input(tmp_path: Path) -> None:
    (tmp_path / "sh").mkdir()
    (tmp_path / "sh" / "p.vert").write_text(
        "#version 460\nlayout(location = 0, component = 0) out vec2 a;\n"
        "layout(location = 0, component = 2) out vec2 b;\n"
        "void main() { a = vec2(1); b = vec2(2); gl_Position = vec4(0); }\n")
    (tmp_path / "sh" / "p.frag").write_text(
        "#version 460\nlayout(location = 0) in vec4 c;\nlayout(location = 0) out vec4 o;\nvoid main() { o = c; }\n")
    (tmp_path / "p.toml").write_text('[[graphics]]\nname = "packed"\nvertex = "sh/p.vert"\nfragment = "sh/p.frag"\n'
                                     'color_formats = ["r8g8b8a8_unorm"]\n')
    doc = json.loads(cli("pipelines", "p.toml", "--json", cwd=tmp_path, check_rc=0).stdout)
    assert doc["pipelines"][0]["status"] == "ok", doc


def test_the_table_goes_to_stderr_and_json_errors_to_stdout(project: Path) -> None:
    # as README's pipelines section says
    p = cli("pipelines", "--only", "gtao", cwd=project, check_rc=0)
    assert p.stdout == "" and p.stderr.startswith("pipeline "), p
    path = project / "shaders" / "pipelines.toml"
    path.write_text(path.read_text() + '\n[[computes]]\nname = "x"\n')
    p = cli("pipelines", "--json", cwd=project, check_rc=2)
    doc = json.loads(p.stdout)
    assert list(doc) == ["error"] and doc["error"].endswith("unknown key 'computes' in the pipelines file; "
                                                            "did you mean 'compute'?"), doc
    assert p.stderr == f"error: {doc['error']}\n", p.stderr
