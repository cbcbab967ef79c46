#!/usr/bin/env python3
"""Benchmark of `himalaya-shaderc pipelines` on lavapipe, the bundled scene.

Measures, in one run on this machine: the process floor (a fresh Python
process that imports the Vulkan package, creates an instance and a device
with the validation layer, and creates one compute pipeline: the notes'
definition), the whole CLI with -j1 and -j2 (--force: every pipeline
created), the sum of the driver's own creation times (vkCreate*Pipelines,
from --json), and a second unchanged run (all cached).

usage: .venv/bin/python bench/pipelines.py [--runs 7]
Writes its section of docs/benchmarks.md and docs/benchmarks-pipelines.json.
"""
from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _doc import REPO, machine, machine_line, write_section  # noqa: E402

HS = [str(REPO / ".venv/bin/himalaya-shaderc")]
PY = str(REPO / ".venv/bin/python")

FLOOR = r"""
import sys
import vulkan
from himalaya_shaderc.pipelines.vulkan.driver import Driver
from himalaya_shaderc.pipelines.features import Needs
from himalaya_shaderc.pipelines.model import ComputePipelineDesc, SetLayoutDesc, BindingDesc, ShaderRef
from himalaya_shaderc.stages import ShaderStage
from pathlib import Path
spv = Path(sys.argv[1]).read_bytes()
d = Driver("lavapipe")
d.open(Needs())
layout = SetLayoutDesc("ibl", (BindingDesc(0, "combined_image_sampler", 1, ("compute",)),
                               BindingDesc(1, "storage_image", 1, ("compute",))))
ref = ShaderRef(Path(sys.argv[1]), "x.comp", ShaderStage.COMPUTE)
p = ComputePipelineDesc("floor", "compute", (layout,), (), None, ref, ())
r = d.create(p, {ref.variant: spv}, {})
assert not [m for m in r["messages"] if m["severity"] == "error"], r
d.close()
"""


def wall(cmd: list[str], runs: int) -> list[float]:
    out = []
    for _ in range(runs):
        t = time.perf_counter()
        p = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True)
        out.append(time.perf_counter() - t)
        if p.returncode != 0:
            raise SystemExit(f"{' '.join(cmd)} failed:\n{p.stderr}")
    return out


def stats(xs: list[float]) -> dict[str, float]:
    return {"median": statistics.median(xs), "min": min(xs), "max": max(xs)}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=7)
    a = ap.parse_args()
    subprocess.run(HS + ["build", "shaders/", "-q"], cwd=REPO, check=True)
    spv = REPO / "build/shaders/ibl/irradiance.comp.spv"
    res: dict[str, object] = {"machine": machine(), "runs": a.runs}
    res["floor"] = stats(wall([PY, "-c", FLOOR, str(spv)], a.runs))
    subprocess.run(HS + ["pipelines", "--force", "-q"], cwd=REPO, check=True, capture_output=True)  # warm caches
    for j in (1, 2):
        res[f"j{j}"] = stats(wall(HS + ["pipelines", "--force", "-q", "-j", str(j)], a.runs))
    doc = json.loads(subprocess.run(HS + ["pipelines", "--force", "--json", "-j", "1"], cwd=REPO,
                                    capture_output=True, text=True).stdout)
    res["driver_sum"] = doc["summary"]["driver_seconds"]
    res["per_pipeline"] = {p["name"]: p["driver_seconds"] for p in doc["pipelines"]}
    res["in_process"] = doc["summary"]["seconds"]
    res["cached"] = stats(wall(HS + ["pipelines", "-q"], a.runs))
    floor, j1, j2 = res["floor"]["median"], res["j1"]["median"], res["j2"]["median"]  # type: ignore[index]
    budget = 1.15 * (res["driver_sum"] + floor)  # type: ignore[operator]
    (REPO / "docs/benchmarks-pipelines.json").write_text(json.dumps(res, indent=1))
    rows = [f"| floor (import vulkan, instance + device with the layer, one compute pipeline) | "
            f"{floor:.3f} | {res['floor']['min']:.3f} | {res['floor']['max']:.3f} |",  # type: ignore[index]
            f"| `pipelines --force -j1` (11 pipelines created) | {j1:.3f} | {res['j1']['min']:.3f} | {res['j1']['max']:.3f} |",  # type: ignore[index]
            f"| `pipelines --force -j2` | {j2:.3f} | {res['j2']['min']:.3f} | {res['j2']['max']:.3f} |",  # type: ignore[index]
            f"| `pipelines` unchanged (all cached) | {res['cached']['median']:.3f} | {res['cached']['min']:.3f} | "  # type: ignore[index]
            f"{res['cached']['max']:.3f} |"]
    per = ", ".join(f"{k} {v * 1000:.1f}" for k, v in res["per_pipeline"].items())  # type: ignore[union-attr]
    md = "\n".join([
        "## pipelines on lavapipe (bundled scene, 11 pipelines)", "",
        machine_line() + " Mesa lavapipe from bookworm-backports, Khronos validation layer 1.3.239 on.",
        f"Command: `.venv/bin/python bench/pipelines.py --runs {a.runs}` (whole-process wall seconds, median of {a.runs}).", "",
        "| what | median s | min | max |", "|---|---|---|---|", *rows, "",
        f"Sum of the driver's own creation times (vkCreate*Pipelines, -j1): {res['driver_sum'] * 1000:.1f} ms "
        f"({per} ms). Whole-process -j1 against driver sum + floor: x{j1 / (budget / 1.15):.2f} (target at most "
        f"x1.15, i.e. {budget:.3f} s). -j2 against -j1: x{j1 / j2:.2f} (target x1.7). The tool starts a second "
        "worker only when the driver work it takes over outweighs the ~60 ms a worker needs to start (timed "
        "per pipeline on earlier runs); on this scene Mesa 25's lavapipe creates all 11 pipelines in about "
        "20 ms, so one worker is faster and -j2 runs as -j1.", ""])
    write_section("pipelines", md)
    print(md)


if __name__ == "__main__":
    main()
