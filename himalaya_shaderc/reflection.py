"""``reflect``: what each shader variant of a build needs, as one versioned
JSON document (schema in docs/reflect.md).

Every variant is compiled twice through the build cache: with the build's
own options (the module an engine loads; its resources are the statically
used ones, since the optimiser drops the rest) and binding-preserving, the
debug profile (unoptimised, names kept; it declares every resource of the
source). Both reflections come from ``spirv-cross --reflect``: the used one
through pipelines/reflect.py's Reflector (shared with ``pipelines``), the
declared one from spirv-cross's JSON, memoised on disk by the module's XXH3
digest like the Reflector's.
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
import subprocess
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import xxhash

from .builder.index import BuildIndex, fingerprint
from .builder.plan import ShaderJob, job_options
from .builder.runner import BuildSettings, _fingerprint, display, make_compiler, plan_jobs
from .cache.store import CachedShaderCompiler, atomic_write, file_digest
from .compile.types import CompileOptions
from .errors import EnvironmentError_
from .pipelines import enums
from .pipelines.features import FEATURE_STRUCTS, module_needs
from .pipelines.reflect import (RESOURCE_TYPES, InterfaceVar, Reflection, Reflector, _type_size, glsl_type,
                                header_info)
from .pipelines.spirv import ray_interfaces, workgroup_size
from .stages import ShaderStage

FORMAT = 1
CROSS_FORMAT = 1   # the memo of spirv-cross's JSON under <cache>/reflect/
ENTRY_FORMAT = 3   # a variant's entry under <cache>/reflect/entries/

# GLSL scalar type of an interface variable -> VkFormat component suffix and size
_COMPONENT = {"float": ("sfloat", 4), "int": ("sint", 4), "uint": ("uint", 4), "double": ("sfloat", 8)}
_CHANNELS = ("r", "g", "b", "a")


def vertex_format(glsl_type: str) -> tuple[str, int] | None:
    """(VkFormat name as in our TOML, size in bytes) of a vertex input of
    GLSL type ``glsl_type``; None for types without one (matrices, 64-bit
    integers, structs)."""
    base = {"": "float", "i": "int", "u": "uint", "d": "double"}
    if glsl_type in ("float", "int", "uint", "double"):
        kind, n = glsl_type, 1
    elif len(glsl_type) >= 4 and glsl_type[-4:-1] == "vec" and glsl_type[:-4] in base and glsl_type[-1] in "234":
        kind, n = base[glsl_type[:-4]], int(glsl_type[-1])
    else:
        return None
    suffix, size = _COMPONENT[kind]
    bits = size * 8
    return "".join(f"{c}{bits}" for c in _CHANNELS[:n]) + "_" + suffix, size * n


def format_class(glsl_type: str) -> str:
    """float | int | uint: the attachment format class a fragment output of
    GLSL type ``glsl_type`` needs."""
    base = InterfaceVar(0, glsl_type).base
    return base if base in ("int", "uint") else "float"


def descriptor_type(key: str, resource: dict[str, Any]) -> str:
    """The Vulkan descriptor type (our TOML's name) of one spirv-cross resource."""
    texel = str(resource.get("type", "")).endswith("Buffer")
    if key in ("textures", "separate_images") and texel:
        return "uniform_texel_buffer"
    if key == "images" and texel:
        return "storage_texel_buffer"
    return RESOURCE_TYPES[key][0]


@dataclasses.dataclass
class ReflectReport:
    shaders: list[dict[str, Any]]
    errors: list[dict[str, Any]]
    warnings: list[str]

    @property
    def return_code(self) -> int:
        return 1 if self.errors else 0

    def to_json(self) -> dict[str, Any]:
        return {"format": FORMAT, "shaders": self.shaders, "errors": self.errors}


def declared_options(options: CompileOptions) -> CompileOptions:
    """The binding-preserving compile: unoptimised, names kept."""
    return dataclasses.replace(options, profile="debug", optimize=None, strip=None)


class ShaderReflector:
    """Reflects compiled variants; one per run, shared by its threads."""

    def __init__(self, cached: CachedShaderCompiler, cache_dir: Path) -> None:
        self.cached = cached
        self.reflector = Reflector(cache_dir)
        self.dir = cache_dir / "reflect"
        self.exe = self.reflector.exe

    def cross_json(self, spirv: bytes) -> dict[str, Any]:
        """spirv-cross's own reflection of ``spirv``, memoised on disk."""
        digest = xxhash.xxh3_128_hexdigest(spirv)
        path = self.dir / f"{digest}.cross.json"
        try:
            d = json.loads(path.read_bytes())
            if isinstance(d, dict) and d.get("format") == CROSS_FORMAT:
                return d["cross"]
        except (OSError, ValueError, KeyError):
            pass
        if self.exe is None:
            raise EnvironmentError_("spirv-cross not found on PATH",
                                    hint="install it: apt-get install spirv-cross (scripts/setup.sh does)")
        proc = subprocess.run([self.exe, "-", "--reflect"], input=spirv, capture_output=True, timeout=60)
        if proc.returncode != 0:
            raise EnvironmentError_(f"spirv-cross --reflect failed: {proc.stderr.decode(errors='replace').strip()}")
        data = json.loads(proc.stdout)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            atomic_write(path, json.dumps({"format": CROSS_FORMAT, "cross": data}).encode())
        except OSError:
            pass
        return data

    def used(self, spirv: bytes, options: CompileOptions) -> Reflection:
        """The Reflector's reflection of the built module, with the same
        helpers ``pipelines`` passes (their results are memoised by digest,
        so they must be the same)."""
        tools = self.cached.compiler.tools
        env = options.target_env

        def used(module: bytes) -> bytes:
            if options.effective_optimize != "none":
                return module
            return tools.optimize(module, env, "performance")[0] or module

        def scalar_only(module: bytes) -> bool:
            return tools.validate_layout(module, env, scalar=False) is not None

        return self.reflector.reflect(spirv, scalar_only, used)

    def variant(self, job: ShaderJob, options: CompileOptions, output: str) -> dict[str, Any]:
        """One variant's entry of the document; raises _Failed with the
        diagnostics of a compile that failed."""
        return with_job(self.core(job, options)[0], job, output)

    def core(self, job: ShaderJob, options: CompileOptions) -> tuple[dict[str, Any], Any, Any]:
        """(the entry without the job's own fields, the built result, the
        binding-preserving result); raises _Failed for a failed compile."""
        built = self.cached.compile_from_file(job.source, job.stage, root=job.root, options=options)
        if not built.ok:
            raise _Failed(built.diagnostics)
        declared = built
        dopts = declared_options(options)
        if dopts != options:
            declared = self.cached.compile_from_file(job.source, job.stage, root=job.root, options=dopts)
            if not declared.ok:
                raise _Failed(declared.diagnostics)
        used = self.used(built.spirv, options)
        core = shader_entry(self.cross_json(declared.spirv), used, built.spirv, job.stage.value, declared.spirv)
        return core, built, declared


def with_job(core: dict[str, Any], job: ShaderJob, output: str) -> dict[str, Any]:
    """The document's entry: the job's own fields, then the reflection."""
    return {"source": display(job.source), "stage": enums.STAGE_OF_EXT[job.stage.value],
            "defines": {n: v for n, v in job.defines}, "output": output, **core}


class _Failed(Exception):
    def __init__(self, diagnostics: list[Any]) -> None:
        self.diagnostics = diagnostics


def glsl_array(v: dict[str, Any]) -> list[int]:
    """A variable's or member's array sizes in GLSL order (``float w[2][3]``:
    [2, 3]; spirv-cross lists them innermost first), 0 for runtime-sized."""
    return [int(n) for n in reversed(v.get("array") or [])]


def shader_entry(cross: dict[str, Any], used: Reflection, built: bytes, stage_ext: str,
                 declared: bytes) -> dict[str, Any]:
    """One variant's reflection, without its source, defines and output:
    ``cross`` is spirv-cross's JSON of the binding-preserving module
    ``declared``, ``used`` the Reflector's reflection of the ``built`` one."""
    types = cross.get("types", {})
    entry = (cross.get("entryPoints") or [{}])[0]
    stage = enums.STAGE_OF_EXT[stage_ext]
    used_keys = {(r.set, r.binding) for r in used.resources}
    bindings = []
    for key in RESOURCE_TYPES:
        for r in cross.get(key, []):
            arr = r.get("array") or []
            runtime = bool(arr) and arr[0] == 0
            sb = (int(r.get("set", 0)), int(r.get("binding", 0)))
            bindings.append({"set": sb[0], "binding": sb[1], "type": descriptor_type(key, r),
                             "count": 0 if runtime else (math.prod(arr) if arr else 1), "runtime_array": runtime,
                             "name": r.get("name", ""), "stages": [stage], "used": sb in used_keys})
    bindings.sort(key=lambda b: (b["set"], b["binding"]))

    push = None
    for pc in cross.get("push_constants", []):
        members = []
        for m in types.get(pc["type"], {}).get("members", []):
            members.append({"name": m.get("name", ""), "type": glsl_type(m["type"], types),
                            "array": glsl_array(m), "offset": m.get("offset", 0),
                            "size": _type_size(m["type"], m, types)})
        size = max((m["offset"] + m["size"] for m in members), default=0)
        ranges: list[list[int]] = []        # the bytes this stage reads: its used members, merged
        for m in sorted(used.push_constants, key=lambda m: m.offset):
            if ranges and m.offset <= ranges[-1][1]:
                ranges[-1][1] = max(ranges[-1][1], m.end)
            else:
                ranges.append([m.offset, m.end])
        push = {"name": pc.get("name", ""), "size": size, "members": members, "used_ranges": ranges}

    def interface(v: dict[str, Any], out: bool) -> dict[str, Any]:
        d: dict[str, Any] = {"location": int(v["location"]), "name": v.get("name", ""),
                             "type": glsl_type(v["type"], types), "array": glsl_array(v)}
        if out and stage == "fragment":
            d["format_class"] = format_class(v["type"])
        elif not out and stage == "vertex":
            f = vertex_format(v["type"])
            d["format"] = f[0] if f else None
        return d

    inputs = sorted((interface(v, False) for v in cross.get("inputs", []) if "location" in v),
                    key=lambda v: v["location"])
    outputs = sorted((interface(v, True) for v in cross.get("outputs", []) if "location" in v),
                     key=lambda v: v["location"])
    specs_by_id: dict[int, dict[str, Any]] = {}
    for s in cross.get("specialization_constants", []):   # gl_WorkGroupSize's may come twice
        if int(s["id"]) not in specs_by_id or s.get("name"):
            specs_by_id[int(s["id"])] = {"id": int(s["id"]), "name": s.get("name", ""), "type": s.get("type", ""),
                                         "default": s.get("default_value")}
    specs = [specs_by_id[i] for i in sorted(specs_by_id)]
    workgroup = None
    if "workgroup_size" in entry:
        is_spec = entry.get("workgroup_size_is_spec_constant_id") or [False] * 3
        sizes = entry["workgroup_size"]
        workgroup = {"size": [None if s else n for n, s in zip(sizes, is_spec)],
                     "spec_ids": [n if s else None for n, s in zip(sizes, is_spec)]}
        if any(is_spec):
            # spirv-cross gives 0 for the literal sizes beside a spec constant
            workgroup = workgroup_size(built) or workgroup
    elif stage in ("mesh", "task"):
        workgroup = workgroup_size(built)    # spirv-cross reports none for them

    caps, exts, modes = header_info(built)
    features, device_exts = module_needs(caps, modes)
    if used.scalar_layout:
        features.add("v12.scalarBlockLayout")
    if any(b["type"] == "acceleration_structure" for b in bindings):
        features.add("as.accelerationStructure")
    if ShaderStage(stage_ext).is_ray_tracing:
        features.add("rtp.rayTracingPipeline")
    for f in features:
        ext = FEATURE_STRUCTS.get(f.split(".", 1)[0], ("", "", None))[2]
        if ext:
            device_exts.add(ext)
    doc: dict[str, Any] = {
        "entry_point": entry.get("name", "main"),
        "bindings": bindings, "push_constants": push, "inputs": inputs, "outputs": outputs,
        "specialization": specs, "workgroup": workgroup,
        "ray_interfaces": ray_interfaces(declared) if ShaderStage(stage_ext).is_ray_tracing else [],
        "capabilities": sorted(caps), "extensions": sorted(exts),
        "features": {"features": sorted(features), "extensions": sorted(device_exts)},
    }
    return doc


def reflect_build(settings: BuildSettings) -> ReflectReport:
    """Reflect every variant ``settings`` would build. Per-shader failures
    go into the report; a missing spirv-cross raises.

    Like a no-op build, a warm run costs a stat per file: each variant's
    entry is kept in ``<cache>/reflect/entries/`` and the build index
    (builder/index.py, keyed by that folder) serves it while its source,
    includes and probes keep their recorded stats. Anything else goes
    through the build cache."""
    jobs = plan_jobs(settings)
    cached = make_compiler(settings)
    cached.new_run()
    refl = ShaderReflector(cached, settings.cache_dir)
    out_dir = settings.out_dir
    fp = fingerprint({"build": _fingerprint(settings, cached), "format": FORMAT, "entry": ENTRY_FORMAT,
                      "spirv-cross": _exe_sig(refl.exe)})
    entries = (settings.cache_dir / "reflect" / "entries" / fp[:16]).resolve()
    index = BuildIndex.load(settings.cache_dir.resolve(), entries, fp)
    run_start_ns = time.time_ns()
    results: list[tuple[dict[str, Any] | None, dict[str, Any] | None]] = [(None, None)] * len(jobs)
    spirv: dict[int, str] = {}          # job index -> digest of its built SPIR-V
    records: list[tuple[Any, ...]] = []
    misses: list[int] = []
    for i, job in enumerate(jobs):
        path = entries / (job.output_rel + ".json")
        e = index.lookup(job, path, False, cached._stat)
        if e is not None:
            try:
                stored = json.loads(path.read_bytes())
                core, spirv[i] = stored["entry"], stored["spirv"]
            except (OSError, ValueError, KeyError, TypeError):
                misses.append(i)
                continue
            results[i] = (with_job(core, job, display(out_dir / job.output_rel)), None)
            incs, probes = index.includes(e)
            records.append((job, path, e["key"], e["xxh3"], e["size"], [str(p) for p in incs],
                            [str(p) for p in probes], None, []))
        else:
            misses.append(i)

    def one(i: int) -> tuple[dict[str, Any] | None, dict[str, Any] | None, tuple[Any, ...] | None, str | None]:
        job = jobs[i]
        opts = job_options(settings.options, job)
        try:
            core, built, declared = refl.core(job, opts)
        except _Failed as e:
            diags = [d.to_json() for d in e.diagnostics]
            for d in diags:
                if d.get("file"):
                    d["file"] = display(d["file"])
            return None, {"source": display(job.source), "defines": {n: v for n, v in job.defines},
                          "diagnostics": diags or [{"message": "failed"}]}, None, None
        digest = file_digest(built.spirv)
        data = json.dumps({"spirv": digest, "entry": core}, separators=(",", ":")).encode()
        path = entries / (job.output_rel + ".json")
        record = None
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            atomic_write(path, data)
            incs = list(dict.fromkeys(str(p) for p in built.includes + declared.includes))
            probes = list(dict.fromkeys(str(p) for p in built.probes + declared.probes))
            record = (job, path, built.key, file_digest(data), len(data), incs, probes, None, [])
        except OSError:
            pass     # a read-only cache: the next run goes through the build cache again
        return with_job(core, job, display(out_dir / job.output_rel)), None, record, digest

    if misses:
        with ThreadPoolExecutor(max_workers=max(1, min(settings.jobs, len(misses)))) as pool:
            for i, (entry, error, record, digest) in zip(misses, pool.map(one, misses)):
                results[i] = (entry, error)
                if digest is not None:
                    spirv[i] = digest
                if record is not None:
                    records.append(record)
    if misses or index.dirty_outputs or set(index.jobs) != {r[0].output_rel for r in records}:
        index.write(run_start_ns, records, False)
    if settings.scene is not None:
        # `build --scene` writes one output per group of identical variants (manifest `same_as`)
        from .builder.identical import identical_groups

        for g in identical_groups(sorted(spirv), digest=spirv.get, job=jobs.__getitem__):
            for i in g[1:]:
                results[i][0]["output"] = display(out_dir / jobs[g[0]].output_rel)   # type: ignore[index]
    order = lambda d: (d["source"], sorted(d["defines"].items(), key=lambda kv: (kv[0], kv[1] or "")))  # noqa: E731
    shaders = sorted((s for s, _ in results if s is not None), key=order)
    errors = sorted((e for _, e in results if e is not None), key=order)
    return ReflectReport(shaders, errors, list(dict.fromkeys(cached.warnings)))


def _exe_sig(exe: str | None) -> list[Any]:
    """Which spirv-cross: its path and stat (a new version reflects afresh)."""
    if exe is None:
        return [None]
    try:
        st = os.stat(exe)
        return [exe, st.st_size, st.st_mtime_ns]
    except OSError:
        return [exe]


def write_document(path: Path, doc: dict[str, Any]) -> None:
    """``doc`` to ``path`` atomically."""
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, (json.dumps(doc, indent=1) + "\n").encode())


