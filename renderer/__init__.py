"""The renderer: USD stages as flat scene arrays, a JAX BVH ray caster, camera rays.

- `load_stage(path, time=..., camera=...) -> LoadResult(scene, warnings)` (`renderer.usd`).
- `Scene` and its array containers (`renderer.scene`): the only things that enter `jit`.
- `bvh.build(vertices)`, `intersect`, `occluded` (`renderer.bvh`).
- `generate_rays(camera, width, height, key)` and `mitsuba_perspective` (`renderer.camera`).

World frame: Y up, metres; radiance in W·sr⁻¹·m⁻², linear RGB (see `renderer.scene`).
"""

from . import bvh, camera, scene, usd
from .bvh import BVH, Hit, intersect, occluded
from .camera import generate_rays, mitsuba_perspective
from .scene import (
    LIGHT_TYPES,
    Camera,
    CylinderLights,
    DistantLights,
    DomeLights,
    Geometry,
    Lights,
    MaterialGroup,
    MaterialRecord,
    MeshLights,
    PointLights,
    QuadLights,
    Scene,
    Shaping,
    SphereLights,
    StageInfo,
    group_materials,
)
from .usd import LoadResult, StageError, load_stage, open_stage

__all__ = [
    "BVH",
    "LIGHT_TYPES",
    "Camera",
    "CylinderLights",
    "DistantLights",
    "DomeLights",
    "Geometry",
    "Hit",
    "Lights",
    "LoadResult",
    "MaterialGroup",
    "MaterialRecord",
    "MeshLights",
    "PointLights",
    "QuadLights",
    "Scene",
    "Shaping",
    "SphereLights",
    "StageError",
    "StageInfo",
    "bvh",
    "camera",
    "generate_rays",
    "group_materials",
    "intersect",
    "load_stage",
    "mitsuba_perspective",
    "occluded",
    "open_stage",
    "scene",
    "usd",
]
