"""The pipeline model: frozen descriptions of what pipelines.toml declares.

schema.py validates a file into these; everything after it (the checks,
the driver, ``init``) reads only them.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

from ..stages import ShaderStage
from ..variant import label

Defines = tuple[tuple[str, str | None], ...]
Specialization = tuple[tuple[int, int | float | bool], ...]   # (constant id, value), by id


@dataclasses.dataclass(frozen=True)
class ShaderRef:
    path: Path              # absolute
    rel: str                # as written, relative to the TOML file
    stage: ShaderStage
    defines: Defines = ()

    @property
    def variant(self) -> str:
        """A stable name for this source + defines combination."""
        return label(self.rel, self.defines)


@dataclasses.dataclass(frozen=True)
class BindingDesc:
    binding: int
    type: str
    count: int
    stages: tuple[str, ...]
    flags: tuple[str, ...] = ()


@dataclasses.dataclass(frozen=True)
class SetLayoutDesc:
    name: str
    bindings: tuple[BindingDesc, ...]
    push_descriptor: bool = False
    requires: tuple[str, ...] = ()   # requirement keys (features.requirement_key)

    def binding(self, n: int) -> BindingDesc | None:
        return next((b for b in self.bindings if b.binding == n), None)

    @property
    def update_after_bind(self) -> bool:
        return any("update_after_bind" in b.flags for b in self.bindings)


@dataclasses.dataclass(frozen=True)
class PushConstantRange:
    stages: tuple[str, ...]
    offset: int
    size: int


@dataclasses.dataclass(frozen=True)
class VertexBinding:
    binding: int
    stride: int
    input_rate: str = "vertex"


@dataclasses.dataclass(frozen=True)
class VertexAttribute:
    location: int
    binding: int
    format: str
    offset: int


@dataclasses.dataclass(frozen=True)
class BlendAttachment:
    enable: bool = False
    src_color: str = "one"
    dst_color: str = "zero"
    color_op: str = "add"
    src_alpha: str = "one"
    dst_alpha: str = "zero"
    alpha_op: str = "add"
    write_mask: str = "rgba"


@dataclasses.dataclass(frozen=True)
class DepthBias:
    """Static depth-bias values; with the depth_bias dynamic state the
    command buffer sets them instead."""
    constant: float = 0.0
    slope: float = 0.0
    clamp: float = 0.0


@dataclasses.dataclass(frozen=True)
class HitGroup:
    closest_hit: ShaderRef | None = None
    any_hit: ShaderRef | None = None
    intersection: ShaderRef | None = None

    def shaders(self) -> tuple[ShaderRef, ...]:
        return tuple(s for s in (self.closest_hit, self.any_hit, self.intersection) if s is not None)


@dataclasses.dataclass(frozen=True)
class PipelineDesc:
    name: str
    kind: str                                   # graphics | compute | ray_tracing
    layouts: tuple[SetLayoutDesc, ...]
    push_constants: tuple[PushConstantRange, ...]
    line: int | None = dataclasses.field(compare=False)   # where it is written, not what it is
    # requirement keys: on a device lacking one the pipeline is skipped, not failed (its own
    # `requires`, its layouts', and the sample count or format it was expanded for)
    requires: tuple[str, ...] = dataclasses.field(default=(), kw_only=True)
    group: str = dataclasses.field(default="", kw_only=True)   # the name as written, before expansion
    # what the schema noticed that Vulkan accepts: (key, warning), reported with the result
    notes: tuple[tuple[str, str], ...] = dataclasses.field(default=(), kw_only=True, compare=False)

    def shaders(self) -> tuple[ShaderRef, ...]:
        raise NotImplementedError

    def specialization_of(self, stage: str) -> Specialization:
        """The specialization constants given to ``stage`` (a STAGES name)."""
        return ()


@dataclasses.dataclass(frozen=True)
class GraphicsPipelineDesc(PipelineDesc):
    """A raster pipeline: vertex input and a vertex shader (with optional
    tessellation and geometry stages), or a mesh shader (with an optional
    task shader) instead; then an optional fragment shader."""
    vertex: ShaderRef | None                    # None: a mesh pipeline
    fragment: ShaderRef | None
    vertex_bindings: tuple[VertexBinding, ...]
    vertex_attributes: tuple[VertexAttribute, ...]
    topology: str
    samples: int
    color_formats: tuple[str, ...]
    depth_format: str
    stencil_format: str
    blend: tuple[BlendAttachment, ...]
    dynamic_states: tuple[str, ...]
    cull_mode: str
    front_face: str
    polygon_mode: str
    depth_test: bool
    depth_write: bool
    depth_compare_op: str
    depth_bias: DepthBias | None = None   # None: depthBiasEnable is false
    tess_control: ShaderRef | None = None
    tess_evaluation: ShaderRef | None = None
    geometry: ShaderRef | None = None
    task: ShaderRef | None = None
    mesh: ShaderRef | None = None
    patch_control_points: int = 0        # tessellation: the static count (0 without tessellation)

    def pre_raster(self) -> tuple[ShaderRef, ...]:
        """The stages before rasterization, in pipeline order."""
        return tuple(s for s in (self.task, self.mesh, self.vertex, self.tess_control, self.tess_evaluation,
                                 self.geometry) if s is not None)
    specialization: tuple[tuple[str, Specialization], ...] = ()   # (stage, its constants), by stage

    def shaders(self) -> tuple[ShaderRef, ...]:
        return self.pre_raster() + ((self.fragment,) if self.fragment else ())

    def specialization_of(self, stage: str) -> Specialization:
        return dict(self.specialization).get(stage, ())


@dataclasses.dataclass(frozen=True)
class ComputePipelineDesc(PipelineDesc):
    shader: ShaderRef
    specialization: Specialization

    def shaders(self) -> tuple[ShaderRef, ...]:
        return (self.shader,)

    def specialization_of(self, stage: str) -> Specialization:
        return self.specialization if stage == "compute" else ()


@dataclasses.dataclass(frozen=True)
class RTPipelineDesc(PipelineDesc):
    raygen: ShaderRef
    miss: tuple[ShaderRef, ...]
    hit_groups: tuple[HitGroup, ...]
    callable: tuple[ShaderRef, ...]
    max_recursion_depth: int

    def shaders(self) -> tuple[ShaderRef, ...]:
        out = [self.raygen, *self.miss]
        for g in self.hit_groups:
            out += g.shaders()
        return tuple(out) + self.callable


@dataclasses.dataclass(frozen=True)
class PipelineFile:
    path: Path
    layouts: dict[str, SetLayoutDesc]
    pipelines: tuple[PipelineDesc, ...]
    target_env: str | None = None   # the Vulkan version the renderer targets, when the file says
    enables: frozenset[str] | None = None   # the renderer's device features and extensions (keys), if declared

    def pipeline(self, name: str) -> PipelineDesc | None:
        return next((p for p in self.pipelines if p.name == name), None)

    def shaders(self) -> list[ShaderRef]:
        """Every distinct shader variant the pipelines use, in first-use order."""
        seen: dict[tuple[Path, Defines], ShaderRef] = {}
        for p in self.pipelines:
            for s in p.shaders():
                seen.setdefault((s.path, s.defines), s)
        return list(seen.values())
