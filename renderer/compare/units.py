"""Renders as units of work (`common.units`): one scene, one model set, one mode, one seed.

A **render unit** renders a scene with some of its materials replaced (a model set) with
one `RenderOptions` (the mode, the size, the samples and the seed of one batch), and returns
the image and what it cost as plain values (`render_unit`). It is a pure function of its
inputs, so its key (`render_key`) is their content: the scene's (`scene_input`), the
options' and the models' (`renderer.compare.cache.tree_key`). A cache keyed by it never
goes stale, and the image is the same wherever the unit runs.

**The scene** goes to a cluster once per batch of units, as a `common.units.Shared` input
(its key: `scene_key`, the content of its arrays, material models, names and layout, and a
caller's `base`, e.g. the stage fingerprint). A worker builds the BVH of a geometry (keyed by
`geometry_key`: scenes that differ in their materials or lights share it) once and keeps it
for the units that follow (`prepared`, the last `KEEP` geometries). Everything else a
render needs travels in the scene's arrays and records (the OpenGL mode's custom attributes
included), so no worker opens a stage or a file. The coordinator hands the tree it already
has to `remember`, so units it runs itself rebuild nothing.
"""

from __future__ import annotations

import dataclasses
import threading
from collections import OrderedDict
from collections.abc import Mapping

import jax
import numpy as np

from brdf import AbstractBRDF
from common.content_cache import content_key
from common.units import Shared, Unit
from renderer import trace
from renderer.compare.cache import tree_key
from renderer.rendering import RenderOptions, render
from renderer.scene import Scene, model_signature

KEEP = 4
"""Geometries whose BVH a process keeps between units."""

_TREES: OrderedDict = OrderedDict()
_LOCK = threading.Lock()


def _keep(memo: OrderedDict, key, value) -> None:
    with _LOCK:
        memo[key] = value
        memo.move_to_end(key)
        while len(memo) > KEEP:
            memo.popitem(last=False)


def geometry_key(scene: Scene) -> str:
    """The content key of the scene's geometry (what its BVH depends on)."""
    return tree_key(scene.geometry)


def scene_key(scene: Scene, base: str = "", geometry: str | None = None) -> str:
    """The content key of `scene` (module docstring): its geometry (`geometry`: its
    `geometry_key`, when known), lights, camera, textures, every material's name, model,
    emission and inputs, its layout's signatures and its sampling `proposal`."""
    materials = [(r.name, tree_key(r.model), np.asarray(r.emission), r.source,
                  r.mitsuba, r.inputs, dict(r.opengl)) for r in scene.materials]
    layout = None if scene.layout is None else [
        (str(model_signature(g.template)), g.members) for g in scene.layout.groups]
    textures = None if scene.textures is None else (
        list(scene.textures.images), [str(n) for n in scene.textures.nodes])
    proposal = None if scene.proposal is None else tree_key(scene.proposal)
    return content_key("scene", base, geometry or geometry_key(scene),
                       tree_key((scene.lights, scene.camera)), materials, scene.prim_names,
                       dict(scene.light_names), dict(scene.light_opengl), str(scene.info),
                       layout, textures, proposal)


def scene_input(scene: Scene, base: str = "", geometry: str | None = None) -> Shared:
    """The scene as an input shared by many units (module docstring)."""
    return Shared(scene_key(scene, base, geometry), scene)


def remember(geometry: str, tree) -> None:
    """Keep `tree` as the BVH of the geometry of key `geometry`, for `prepared`."""
    _keep(_TREES, geometry, tree)


def prepared(geometry: str, scene: Scene):
    """The BVH of `scene` (its geometry of key `geometry`), built on first use in this
    process."""
    with _LOCK:
        tree = _TREES.get(geometry)
    if tree is None:
        tree = jax.block_until_ready(trace.build(scene.geometry))
        _keep(_TREES, geometry, tree)
    return tree


def with_models(scene: Scene, models: Mapping[str, AbstractBRDF]) -> Scene:
    """`scene` with the materials named in `models` replaced (the others kept)."""
    records = tuple(dataclasses.replace(r, model=models.get(r.name, r.model))
                    for r in scene.materials)
    return dataclasses.replace(scene, materials=records)


def render_unit(scene: Scene, geometry: str, models: Mapping[str, AbstractBRDF],
                options: RenderOptions) -> dict:
    """Render `scene` (its geometry of key `geometry`) with `models` replacing its materials
    of those names, as `options` say: `image (H, W, 3)` float32, and the kernels
    `compiles`, their `compile_s`, the `render_s` and the `nonfinite` samples dropped."""
    tree = prepared(geometry, scene)
    result = render(with_models(scene, models), options, tree=tree)
    return {"image": np.asarray(result.image, np.float32), "compiles": int(result.compiles),
            "compile_s": float(result.compile_s), "render_s": float(result.render_s),
            "nonfinite": int(result.nonfinite)}


def render_key(scene: Shared, models: Mapping[str, AbstractBRDF],
               options: RenderOptions) -> str:
    """The key of a render unit: the scene's key, the models' and the options' content."""
    return content_key("render", scene.key, tree_key(dict(models)),
                       dataclasses.asdict(dataclasses.replace(options, progress=False)))


def unit_for(scene: Shared, geometry: str, models: Mapping[str, AbstractBRDF],
             options: RenderOptions, label: str = "") -> Unit:
    """The unit that renders `scene` (from `scene_input`; `geometry`: its `geometry_key`)
    with `models` and `options`."""
    options = dataclasses.replace(options, progress=False)
    return Unit(render_key(scene, models, options), render_unit,
                (scene, geometry, dict(models), options),
                label or f"{options.mode} render, seed {options.seed}")
