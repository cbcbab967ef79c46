"""What a SPIR-V module uses: descriptors, push constants, vertex inputs,
fragment outputs, specialization constants (through ``spirv-cross
--reflect``), and its capabilities and extensions (read from the module
header, which spirv-cross does not report).

Reflections are memoised in memory and on disk (``<cache>/reflect/``) by the
module's BLAKE3 digest, so an unchanged shader is reflected once.
"""
from __future__ import annotations

import dataclasses
import json
import math
import re
import shutil
import subprocess
import threading
from pathlib import Path
from typing import Any, Callable


from ..cache.files import atomic_write, content_digest
from ..cache.layout import CacheLayout
from ..errors import EnvironmentError_
from .spirv import ShaderCall, stage_limits, static_use

REFLECT_FORMAT = 10

# spirv-cross resource list -> descriptor types it may bind to
RESOURCE_TYPES = {
    "ubos": ("uniform_buffer", "uniform_buffer_dynamic"),
    "ssbos": ("storage_buffer", "storage_buffer_dynamic"),
    "textures": ("combined_image_sampler",),
    "separate_images": ("sampled_image",),
    "separate_samplers": ("sampler",),
    "images": ("storage_image",),
    "acceleration_structures": ("acceleration_structure",),
    "subpass_inputs": ("input_attachment",),
}

SCALAR_SIZES = {"float": 4, "int": 4, "uint": 4, "bool": 4, "double": 8, "int64_t": 8, "uint64_t": 8,
                "float16_t": 2, "half": 2, "int16_t": 2, "uint16_t": 2, "int8_t": 1, "uint8_t": 1}
VEC_PREFIX = {"vec": 4, "ivec": 4, "uvec": 4, "bvec": 4, "dvec": 8, "i64vec": 8, "u64vec": 8, "f16vec": 2,
              "i16vec": 2, "u16vec": 2, "i8vec": 1, "u8vec": 1}


@dataclasses.dataclass(frozen=True)
class Resource:
    set: int
    binding: int
    kinds: tuple[str, ...]   # descriptor types that satisfy it
    count: int               # 0: runtime-sized array
    name: str


@dataclasses.dataclass(frozen=True)
class PushMember:
    """A push-constant block member the shader statically reads."""
    index: int
    name: str                # "" in stripped modules
    offset: int
    end: int

    @property
    def label(self) -> str:
        return f"push constant member {self.index}" + (f" ('{self.name}')" if self.name else "")


@dataclasses.dataclass(frozen=True)
class InterfaceVar:
    location: int
    type: str                # GLSL type name, e.g. vec3, uvec2

    @property
    def base(self) -> str:
        """float | int | uint | double | int64 | uint64 | bool"""
        t = self.type
        if t.startswith(("ivec", "int")) and not t.startswith(("int64", "int16", "int8")):
            return "int"
        if t.startswith(("uvec", "uint")) and not t.startswith(("uint64", "uint16", "uint8")):
            return "uint"
        if t.startswith(("dvec", "double", "dmat")):
            return "double"
        if t.startswith(("i64vec", "int64")):
            return "int64"
        if t.startswith(("u64vec", "uint64")):
            return "uint64"
        return "float"


@dataclasses.dataclass(frozen=True)
class Reflection:
    stage: str
    resources: tuple[Resource, ...]
    push_constants: tuple[PushMember, ...]   # members statically used, as the validation layer counts them
    inputs: tuple[InterfaceVar, ...]
    outputs: tuple[InterfaceVar, ...]
    spec_constants: tuple[tuple[int, str], ...]   # (id, type)
    capabilities: tuple[str, ...]
    extensions: tuple[str, ...]
    scalar_layout: bool = False   # valid only with scalar block layout
    calls: tuple[ShaderCall, ...] = ()   # traceRayEXT / executeCallableEXT calls
    execution_modes: tuple[str, ...] = ()   # those in EXECUTION_MODE_NAMES
    limits: tuple[tuple[str, int], ...] = ()   # spirv.stage_limits: execution-mode values the checks read

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> "Reflection":
        return cls(d["stage"], tuple(Resource(r["set"], r["binding"], tuple(r["kinds"]), r["count"], r["name"])
                                     for r in d["resources"]),
                   tuple(PushMember(**m) for m in d["push_constants"]),
                   tuple(InterfaceVar(**v) for v in d["inputs"]), tuple(InterfaceVar(**v) for v in d["outputs"]),
                   tuple((int(a), str(b)) for a, b in d["spec_constants"]), tuple(d["capabilities"]),
                   tuple(d["extensions"]), bool(d.get("scalar_layout", False)),
                   tuple(ShaderCall(**c) for c in d.get("calls", [])), tuple(d.get("execution_modes", ())),
                   tuple((str(k), int(v)) for k, v in d.get("limits", ())))


# ------------------------------------------------------------ SPIR-V header

# Capability enumerants that decide device features (SPIR-V spec, section 3.31)
CAPABILITY_NAMES = {
    0: "Matrix", 1: "Shader", 2: "Geometry", 3: "Tessellation", 8: "Float16Buffer", 9: "Float16",
    10: "Float64", 11: "Int64", 12: "Int64Atomics", 22: "Int16", 25: "ImageGatherExtended",
    27: "StorageImageMultisample", 28: "UniformBufferArrayDynamicIndexing",
    29: "SampledImageArrayDynamicIndexing", 30: "StorageBufferArrayDynamicIndexing",
    31: "StorageImageArrayDynamicIndexing", 32: "ClipDistance", 33: "CullDistance", 34: "ImageCubeArray",
    35: "SampleRateShading", 39: "Int8", 40: "InputAttachment", 41: "SparseResidency", 42: "MinLod",
    45: "SampledCubeArray", 48: "ImageMSArray", 49: "StorageImageExtendedFormats", 50: "ImageQuery",
    51: "DerivativeControl", 52: "InterpolationFunction", 53: "TransformFeedback", 54: "GeometryStreams",
    55: "StorageImageReadWithoutFormat", 56: "StorageImageWriteWithoutFormat", 57: "MultiViewport",
    61: "GroupNonUniform", 62: "GroupNonUniformVote", 63: "GroupNonUniformArithmetic",
    64: "GroupNonUniformBallot", 65: "GroupNonUniformShuffle", 66: "GroupNonUniformShuffleRelative",
    67: "GroupNonUniformClustered", 68: "GroupNonUniformQuad", 69: "ShaderLayer", 70: "ShaderViewportIndex",
    4427: "DrawParameters", 4433: "StorageBuffer16BitAccess", 4434: "UniformAndStorageBuffer16BitAccess",
    4435: "StoragePushConstant16", 4436: "StorageInputOutput16", 4439: "MultiView",
    4448: "StorageBuffer8BitAccess", 4449: "UniformAndStorageBuffer8BitAccess", 4450: "StoragePushConstant8",
    4472: "RayQueryKHR", 4478: "RayTraversalPrimitiveCullingKHR", 4479: "RayTracingKHR",
    5301: "ShaderNonUniform", 5302: "RuntimeDescriptorArray", 5303: "InputAttachmentArrayDynamicIndexing",
    5304: "UniformTexelBufferArrayDynamicIndexing", 5305: "StorageTexelBufferArrayDynamicIndexing",
    5306: "UniformBufferArrayNonUniformIndexing", 5307: "SampledImageArrayNonUniformIndexing",
    5308: "StorageBufferArrayNonUniformIndexing", 5309: "StorageImageArrayNonUniformIndexing",
    5310: "InputAttachmentArrayNonUniformIndexing", 5311: "UniformTexelBufferArrayNonUniformIndexing",
    5312: "StorageTexelBufferArrayNonUniformIndexing", 5336: "RayTracingPositionFetchKHR",
    5345: "VulkanMemoryModel", 5346: "VulkanMemoryModelDeviceScope", 5347: "PhysicalStorageBufferAddresses",
    5379: "DemoteToHelperInvocation", 4422: "FragmentShadingRateKHR", 5283: "MeshShadingEXT",
    5284: "FragmentBarycentricKHR",
}


# Execution modes that decide device features (SPIR-V spec, section 3.6)
EXECUTION_MODE_NAMES = {38: "LocalSizeId", 39: "LocalSizeHintId"}


def header_info(spirv: bytes) -> tuple[tuple[str, ...], tuple[str, ...], tuple[str, ...]]:
    """(capabilities, extensions, execution modes of EXECUTION_MODE_NAMES)
    declared by a SPIR-V module."""
    words = memoryview(spirv).cast("I")
    caps: list[str] = []
    exts: list[str] = []
    modes: list[str] = []
    i = 5
    n = len(words)
    while i < n:
        op = words[i] & 0xFFFF
        count = words[i] >> 16
        if count == 0 or i + count > n:
            break
        if op == 17:        # OpCapability
            c = words[i + 1]
            caps.append(CAPABILITY_NAMES.get(c, f"Capability{c}"))
        elif op == 10:      # OpExtension
            raw = bytes(words[i + 1:i + count]).split(b"\0", 1)[0]
            exts.append(raw.decode("ascii", "replace"))
        elif op in (16, 331) and count >= 3:   # OpExecutionMode, OpExecutionModeId: entry mode ...
            if words[i + 2] in EXECUTION_MODE_NAMES:
                modes.append(EXECUTION_MODE_NAMES[words[i + 2]])
        elif op not in (11, 14, 15):   # past OpExtInstImport, OpMemoryModel, OpEntryPoint: the header is done
            break
        i += count
    return tuple(dict.fromkeys(caps)), tuple(dict.fromkeys(exts)), tuple(dict.fromkeys(modes))


# ------------------------------------------------------------- spirv-cross

def _type_size(type_name: str, member: dict[str, Any], types: dict[str, Any], depth: int = 0) -> int:
    arrays = member.get("array") or []
    if arrays:
        # spirv-cross lists the dimensions innermost first, and array_stride is the outermost one's;
        # a runtime-sized array counts one element
        return member.get("array_stride", 0) * (arrays[-1] or 1)
    if member.get("physical_pointer"):
        return 8     # a buffer_reference pointer
    if type_name in SCALAR_SIZES:
        return SCALAR_SIZES[type_name]
    m = re.fullmatch(r"([a-z0-9]*?)vec([234])", type_name)
    if m and m.group(1) + "vec" in VEC_PREFIX:
        return VEC_PREFIX[m.group(1) + "vec"] * int(m.group(2))
    m = re.fullmatch(r"(d|f16)?mat([234])(?:x([234]))?", type_name)
    if m:
        cols = int(m.group(2))
        rows = int(m.group(3) or m.group(2))
        scalar = {"d": 8, "f16": 2}.get(m.group(1) or "", 4)
        stride = member.get("matrix_stride", rows * scalar)
        return (rows if member.get("row_major") else cols) * stride
    t = types.get(type_name)
    if t is not None and depth < 32:
        return max((mm.get("offset", 0) + _type_size(mm["type"], mm, types, depth + 1)
                    for mm in t.get("members", [])), default=0)
    return 8 if type_name.startswith("_") else 4   # a buffer_reference pointer, or unknown


def glsl_type(name: str, types: dict[str, Any]) -> str:
    """The GLSL name of a spirv-cross type: a struct or block is listed
    under an id (``_74``) in ``types``, with its GLSL name; ``struct`` when
    the module's names are stripped (spirv-cross then names it ``_74`` too)."""
    t = types.get(name)
    if not name.startswith("_") or not isinstance(t, dict):
        return name
    glsl = str(t.get("name") or "")
    return "struct" if not glsl or re.fullmatch(r"_\d+", glsl) else glsl


def _parse(data: dict[str, Any], spirv: bytes) -> Reflection:
    types = data.get("types", {})
    entry = (data.get("entryPoints") or [{}])[0]
    resources = []
    for key, kinds in RESOURCE_TYPES.items():
        for r in data.get(key, []):
            arr = r.get("array") or []
            count = 0 if (arr and arr[0] == 0) else (math.prod(arr) if arr else 1)
            kinds_here = kinds
            if key == "textures" and r.get("type", "").endswith("Buffer"):
                kinds_here = ("uniform_texel_buffer",)
            elif key == "separate_images" and r.get("type", "").endswith("Buffer"):
                kinds_here = ("uniform_texel_buffer",)
            elif key == "images" and r.get("type", "").endswith("Buffer"):
                kinds_here = ("storage_texel_buffer",)
            resources.append(Resource(int(r.get("set", 0)), int(r.get("binding", 0)), kinds_here, count,
                                      r.get("name", "")))
    use = static_use(spirv)
    push = []
    for pc in data.get("push_constants", []):
        t = types.get(pc["type"], {})
        for i, m in enumerate(t.get("members", [])):
            if use.push_members is not None and (use.push_whole or i in use.push_members):
                off = m.get("offset", 0)
                name = m.get("name") or ""
                if re.fullmatch(r"_m\d+", name):   # spirv-cross's name for a stripped member
                    name = ""
                push.append(PushMember(i, name, off, off + _type_size(m["type"], m, types)))
    inputs = tuple(InterfaceVar(int(v["location"]), glsl_type(v["type"], types)) for v in data.get("inputs", [])
                   if "location" in v)
    outputs = tuple(InterfaceVar(int(v["location"]), glsl_type(v["type"], types)) for v in data.get("outputs", [])
                    if "location" in v)
    specs = tuple((int(s["id"]), str(s.get("type", ""))) for s in data.get("specialization_constants", []))
    caps, exts, modes = header_info(spirv)
    return Reflection(entry.get("mode", ""), tuple(sorted(resources, key=lambda r: (r.set, r.binding))),
                      tuple(push), tuple(sorted(inputs, key=lambda v: v.location)),
                      tuple(sorted(outputs, key=lambda v: v.location)), specs, caps, exts, calls=use.calls,
                      execution_modes=modes, limits=tuple(sorted(stage_limits(spirv).items())))


class Reflector:
    """Reflects SPIR-V modules through spirv-cross, memoised by digest."""

    def __init__(self, cache_dir: Path | None = None) -> None:
        self.exe = shutil.which("spirv-cross")
        self.dir = CacheLayout(cache_dir).reflect if cache_dir else None
        self._memo: dict[str, Reflection] = {}
        self._lock = threading.Lock()
        self._version: str | None = None

    def reflect(self, spirv: bytes, scalar_check: Callable[[bytes], bool] | None = None,
                used: Callable[[bytes], bytes] | None = None) -> Reflection:
        """Reflect ``spirv``; ``used`` maps it to the module whose resources
        count (an optimised copy of a debug module); ``scalar_check`` says
        whether it is valid only with scalar block layout."""
        digest = content_digest(spirv)
        hit = self._memo.get(digest)
        if hit is not None:
            return hit
        path = self.dir / f"{digest}.json" if self.dir else None
        if path is not None:
            try:
                d = json.loads(path.read_bytes())
                if d.get("format") == REFLECT_FORMAT:
                    r = Reflection.from_json(d["reflection"])
                    self._memo[digest] = r
                    return r
            except (OSError, ValueError, KeyError, TypeError):
                pass
        if self.exe is None:
            raise EnvironmentError_("spirv-cross not found on PATH",
                                    hint="install it: apt-get install spirv-cross (scripts/setup.sh does)")
        module = used(spirv) if used else spirv
        proc = subprocess.run([self.exe, "-", "--reflect"], input=module, capture_output=True, timeout=60)
        if proc.returncode != 0:
            raise EnvironmentError_(f"spirv-cross --reflect failed: {proc.stderr.decode(errors='replace').strip()}")
        r = _parse(json.loads(proc.stdout), module)
        if scalar_check is not None:
            r = dataclasses.replace(r, scalar_layout=scalar_check(spirv))
        with self._lock:
            self._memo[digest] = r
        if path is not None:
            try:
                atomic_write(path, json.dumps({"format": REFLECT_FORMAT, "reflection": r.to_json()}).encode(),
                             inside=path.parent.parent)     # the cache folder: never through a link planted in it
            except OSError:
                pass
        return r
