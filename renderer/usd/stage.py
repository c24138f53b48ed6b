"""Load a USD stage into a `renderer.scene.Scene`.

```python
from renderer.usd import load_stage
scene, warnings = load_stage("scene.usda", time=24, camera="/cameras/main")
```

**Composition** is USD's own: the stage is opened with every payload loaded, references,
variants and sublayers resolve as usual, and the walk
(`Usd.PrimRange(..., Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate))`) visits every
prim. Inactive, undefined and abstract prims are skipped by the predicate; a prim whose
computed `visibility` is `invisible` or whose computed `purpose` is not `default` or `render`
is pruned with its subtree.

**Instancing** (`renderer.usd.instancing`): a `PointInstancer` and an instanceable prim become
prototypes and instances (`renderer.scene.Instances`), rendered by instancing. With
`instancing=False` they are copied out into world triangles instead (instanceable prims
through their instance proxies, `PointInstancer`s by `Geometry.flattened`).

**Time**: attributes are read at `time` (a USD time code); `None` means the stage's
`startTimeCode` when it authors one, else each attribute's earliest sample
(`usd_util.resolve_time`). World transforms come from `ComputeLocalToWorldTransform(time)`.

**World frame**: Y up, metres (`usd_util.stage_conversion`; the `Scene` docstring).

**What is read** (details in each module): gprims (`usd_geometry`; texture coordinates
for the materials that read textures), materials (`usd_materials`; `.mtlx` references
through `usd_materialx`, UsdPreviewSurface textures through `renderer.usd.textures`), UsdLux lights (`usd_lights`), the camera (`usd_camera`); emissive
triangles become the `mesh` light table here.

**Lights.** A stage with geometry but no lights (neither a supported UsdLux light nor an
emissive material) gets the default light of `renderer.usd.lights` (a distant light from the
camera, or a dome; `default_light`), named in a warning and in `StageInfo.default_light`.

**Errors and warnings.** A missing file, a file USD cannot open, a camera path that is not a
camera, or a stage with no triangles and no lights raises `StageError`. Sublayers,
references and payloads that USD could not compose (a missing file, a prim path the target
lacks) are listed first in the warnings (`not loaded: ...`) and in `StageInfo.unloaded`.
Everything else that is not supported (a prim type, a light type, an attribute value)
becomes one line of the returned warning list, naming every prim it concerns; an unexpected
failure while reading one prim is also a warning (the prim is skipped), so that a stage USD
can open never crashes the loader.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import NamedTuple

import numpy as np
from pxr import Sdf, Tf, Usd, UsdGeom, UsdLux, UsdShade

from common.memory import MemoryLimitError
from renderer.scene import Geometry, Instances, MeshLights, Scene, StageInfo
from renderer.usd import geometry as usd_geometry
from renderer.usd import lights as usd_lights
from renderer.usd import materialx as usd_materialx
from renderer.usd.camera import framing_camera, read_camera
from renderer.usd.instancing import InstanceCollector
from renderer.usd.materials import RENDER_CONTEXTS, MaterialCollector
from renderer.usd.util import (
    WarningLog,
    resolve_time,
    stage_conversion,
    transform_normals,
    transform_points,
)

SPHERE_LEVEL = 3
_RENDER_PURPOSES = (UsdGeom.Tokens.default_, UsdGeom.Tokens.render)
_STRUCTURAL = {
    "",
    "Xform",
    "Scope",
    "Material",
    "Shader",
    "NodeGraph",
    "GeomSubset",
    "RenderSettings",
    "RenderProduct",
    "RenderVar",
    "RenderPass",
    "Camera",
}


class StageError(Exception):
    """A stage that cannot be rendered at all: missing or broken file, a `camera` path that
    is not a camera, or nothing renderable (no triangles and no lights)."""


class LoadResult(NamedTuple):
    """What `load_stage` returns: the scene and the warning list (one line per topic)."""

    scene: Scene
    warnings: tuple[str, ...]


def open_stage(path, log: WarningLog | None = None) -> Usd.Stage:
    """Open a stage file with all payloads loaded, or raise `StageError`. The `.mtlx`
    documents it references are composed first (`renderer.usd.materialx`; their warnings
    go to `log`)."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise StageError(f"no such USD file: {path}")
    try:
        root = Sdf.Layer.FindOrOpen(path)
        if root is not None:
            root.Reload()  # a layer still open from an earlier load may be stale on disk
        edited = usd_materialx.compose(root, log or WarningLog()) if root else []
        stage = Usd.Stage.Open(path, Usd.Stage.LoadAll)
        del edited  # held until the stage holds the layers it uses
    except Tf.ErrorException as exc:
        raise StageError(f"USD cannot open {path}: {str(exc).strip()}") from None
    if stage is None:
        raise StageError(f"USD cannot open {path}")
    return stage


def stage_files(path) -> list[Path]:
    """Every file a stage reads: its root, the layers it composes (sublayers, references,
    payloads) and the assets they name (textures, MaterialX documents), as
    `UsdUtils.ComputeAllDependencies` finds them; for the commands' output checks
    (`common.outputs`), so that no output overwrites a file the stage is made of. Just the
    root for a file USD cannot open (loading it says why)."""
    from pxr import UsdUtils

    files = [Path(path)]
    if not os.path.isfile(path):
        return files
    try:
        layers, assets, unresolved = UsdUtils.ComputeAllDependencies(os.fspath(path))
    except Tf.ErrorException:
        return files
    files += [Path(layer.realPath) for layer in layers if layer.realPath]
    files += [Path(str(a)) for a in (*assets, *unresolved) if os.path.isfile(str(a))]
    return list(dict.fromkeys(files))


def load_stage(
    source,
    *,
    time: float | None = None,
    camera: str | None = None,
    sphere_level: int = SPHERE_LEVEL,
    instancing: bool = True,
    render_contexts: tuple[str, ...] = RENDER_CONTEXTS,
    default_light: str | None = "distant",
) -> LoadResult:
    """Load a stage into a `Scene`.

    **Arguments:**

    - `source`: a `.usd`/`.usda`/`.usdc`/`.usdz` path, or an open `Usd.Stage`.
    - `time`: the time code to read at (see the module docstring).
    - `camera`: the prim path of the camera to use; default: the first camera in
      traversal order, else a framing camera (warned).
    - `sphere_level`: subdivision level of `Sphere` prims (`20 · 4^level` triangles).
    - `instancing`: render `PointInstancer`s and instanceable prims by instancing (default);
      False copies every instance out into world triangles.
    - `render_contexts`: the materials' surface outputs to read, in order of preference
      (`renderer.usd.materials.RENDER_CONTEXTS`: `brdf`, `mtlx`, then the universal `""`).
    - `default_light`: the light of a stage without lights, one of
      `renderer.usd.lights.DEFAULT_LIGHTS` (`"distant"` from the camera, or `"dome"`), or
      None for none (the scene then has no lights).

    **Returns:** `LoadResult(scene, warnings)`.

    **Raises:** `StageError` (see the module docstring); `ValueError` for an unknown
    `default_light`.
    """
    if default_light is not None and default_light not in usd_lights.DEFAULT_LIGHTS:
        raise ValueError(f"default_light {default_light!r} is not one of "
                         f"{usd_lights.DEFAULT_LIGHTS} or None")
    log = WarningLog()
    if isinstance(source, Usd.Stage):
        stage = source
        usd_materialx.compose(stage.GetRootLayer(), log)
    else:
        stage = open_stage(source, log)
    name = stage.GetRootLayer().identifier
    code = resolve_time(stage, time)
    loader = _Loader(stage, code, sphere_level, log, instancing, render_contexts)
    loader.walk()
    unloaded = composition_errors(stage)
    scene = loader.scene(name, None if code.IsEarliestTime() else code.GetValue(), camera,
                         default_light, unloaded)
    return LoadResult(scene, tuple(f"not loaded: {u}" for u in unloaded) + log.lines())


def composition_errors(stage: Usd.Stage) -> tuple[str, ...]:
    """USD's account of each sublayer, reference or payload it could not compose (a missing
    or unreadable file, a prim path its target lacks), one line each, in USD's words."""
    return tuple(dict.fromkeys(
        str(error).strip().removesuffix("; skipping.").removesuffix(".")
        for error in stage.GetCompositionErrors()))


class _Loader:
    def __init__(self, stage, time, sphere_level, log, instancing=True,
                 render_contexts=RENDER_CONTEXTS):
        self.stage, self.time, self.sphere_level, self.log = stage, time, sphere_level, log
        self.instancing = instancing
        self.conversion, self.up_axis, self.mpu = stage_conversion(stage)
        self.materials = MaterialCollector(time, log, render_contexts)
        self.instances = InstanceCollector(
            time, self.conversion, self._read_part,
            lambda row: self.materials.records[row].emissive, log)
        self.lights = usd_lights.LightCollector(time, self.conversion, self.up_axis, log)
        self.cameras: list[Usd.Prim] = []
        self.parts: list[tuple[usd_geometry.PrimTriangles, np.ndarray]] = []

    # -- walking -------------------------------------------------------------------------
    def walk(self):
        predicate = Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)
        it = iter(Usd.PrimRange(self.stage.GetPseudoRoot(), predicate))
        for prim in it:
            if prim.IsPseudoRoot():
                continue
            try:
                if self._pruned(prim):
                    it.PruneChildren()
                elif self.instancing and prim.IsInstance():
                    self.instances.instanceable(prim)
                    it.PruneChildren()
                elif self._visit(prim):
                    it.PruneChildren()
            except MemoryLimitError:  # work refused (a texture too large): the whole load
                raise
            except Exception as exc:  # noqa: BLE001 - one bad prim must not stop the load
                self.log.add(
                    f"prim could not be read ({type(exc).__name__}: {exc}); skipped", prim.GetPath()
                )

    def _pruned(self, prim) -> bool:
        imageable = UsdGeom.Imageable(prim)
        if not imageable:
            return False
        if imageable.ComputeVisibility(self.time) == UsdGeom.Tokens.invisible:
            return True
        return imageable.ComputePurpose() not in _RENDER_PURPOSES

    def _visit(self, prim) -> bool:
        """Read one prim; True when its subtree must be skipped (a `PointInstancer`, whose
        prototypes are not geometry of their own)."""
        kind = prim.GetTypeName()
        if kind == "PointInstancer":
            self.instances.point_instancer(prim)
            return True
        if kind in usd_lights.TYPES:
            self.lights.add(prim)
        elif kind in usd_lights.UNSUPPORTED:
            self.log.add(f"light type {kind} is not supported", prim.GetPath())
        elif kind in usd_geometry.SUPPORTED:
            self._gprim(prim)
        elif kind == "Camera":
            self.cameras.append(prim)
        elif prim.HasAPI(UsdLux.LightAPI):
            self.log.add(f"light type {kind or 'untyped'} is not supported", prim.GetPath())
        elif kind not in _STRUCTURAL and (
            prim.IsA(UsdGeom.Boundable)
            or not prim.IsA(Usd.Typed)
            or Usd.SchemaRegistry().FindConcretePrimDefinition(kind) is None
        ):
            self.log.add(f"prim type {kind} is not supported", prim.GetPath())
        return False

    def _gprim(self, prim):
        read = self._read_part(prim, self.conversion)
        if read is not None:
            self.parts.append(read)

    def _read_part(self, prim, conversion):
        """`(PrimTriangles, material row per triangle)` of a gprim in the frame that
        `conversion` maps to, or None (not a supported gprim, or no triangles)."""
        if prim.GetTypeName() not in usd_geometry.SUPPORTED:
            return None
        for api in (UsdLux.MeshLightAPI, UsdLux.VolumeLightAPI):
            if prim.HasAPI(api):
                self.log.add(
                    f"{api.__name__} is not supported (use an emissive material)", prim.GetPath()
                )
        part = usd_geometry.read_gprim(prim, self.time, conversion, self.sphere_level, self.log)
        if part is None:
            return None
        material = np.full(len(part.face), self.materials.material_for(prim), dtype=np.int64)
        if prim.GetTypeName() == "Mesh":
            for subset in UsdShade.MaterialBindingAPI(prim).GetMaterialBindSubsets():
                faces = subset.GetIndicesAttr().Get(self.time)
                if faces is None or not len(faces):
                    continue
                row = self.materials.material_for(subset.GetPrim(), prim)
                material[np.isin(part.face, np.asarray(faces, dtype=np.int64))] = row
        self._read_uv(prim, part, material)
        kept = ~np.isin(material, list(self.materials.cut_away))
        if not kept.all():  # surfaces of cut-out materials are not there
            if not kept.any():
                return None
            part = dataclasses.replace(part, **{
                k: getattr(part, k)[kept] for k in ("vertices", "normals", "face", "corners", "uv")
                if getattr(part, k) is not None})
            material = material[kept]
        return part, material

    def _read_uv(self, prim, part, material):
        """Sets `part.uv` from the uv set each textured material of its triangles reads
        (the primvar reader's fallback where the prim lacks it); untextured triangles get
        0."""
        uv = None
        for row in np.unique(material):
            textures = self.materials.records[int(row)].textures
            if textures is None:
                continue
            if uv is None:
                uv = np.zeros((len(part.face), 3, 2))
            read = usd_geometry.read_uv(prim, part, textures.primvar, self.time, self.log)
            mine = material == row
            uv[mine] = read[mine] if read is not None else textures.uv_fallback
        part.uv = uv

    # -- assembling ----------------------------------------------------------------------
    def _copied_out(self, prototype, matrix):
        """The parts of a prototype moved to the world by `matrix` (winding kept on the side
        of the transformed normals, as `renderer.scene` states)."""
        flip = np.linalg.det(matrix[:3, :3]) < 0
        out = []
        for part, material in prototype.parts:
            v = transform_points(matrix, part.vertices).reshape(-1, 3, 3)
            n = transform_normals(matrix, part.normals).reshape(-1, 3, 3)
            uv = part.uv
            if flip:
                v, n = v[:, ::-1], n[:, ::-1]
                uv = None if uv is None else uv[:, ::-1]
            out.append((dataclasses.replace(part, vertices=v, normals=n, uv=uv), material))
        return out

    def _geometry(self):
        collected = self.instances
        world = list(self.parts)
        placed = []  # (instance matrix, prototype) of the instances kept as instances
        for matrix, p in zip(collected.to_world, collected.prototype_of, strict=True):
            if collected.prototypes[p].emissive:
                world.extend(self._copied_out(collected.prototypes[p], matrix))
            else:
                placed.append((matrix, p))
        used = sorted({p for _, p in placed})
        renumber = {p: k for k, p in enumerate(used)}
        parts = world + [part for p in used for part in collected.prototypes[p].parts]
        if not parts:
            empty = np.zeros((0, 3, 3))
            return Geometry(empty, empty, np.zeros(0), np.zeros(0, bool), np.zeros(0)), ()
        sizes = [len(p.face) for p, _ in parts]
        rows = np.cumsum([0, *sizes])
        instances = None
        if placed:
            first_part = [len(world)]
            for p in used:
                first_part.append(first_part[-1] + len(collected.prototypes[p].parts))
            start = rows[first_part[:-1]]
            count = rows[first_part[1:]] - start
            instances = Instances(rows[len(world)], start, count,
                                  np.stack([m for m, _ in placed]),
                                  np.array([renumber[p] for _, p in placed]))
        vertices = np.concatenate([p.vertices for p, _ in parts])
        normals = np.concatenate([p.normals for p, _ in parts])
        material = np.concatenate([m for _, m in parts])
        double = np.concatenate([np.full(len(p.face), p.double_sided) for p, _ in parts])
        prim = np.concatenate([np.full(len(p.face), i) for i, (p, _) in enumerate(parts)])
        names = tuple(p.path for p, _ in parts)
        uv = None
        if any(p.uv is not None for p, _ in parts):
            uv = np.concatenate([p.uv if p.uv is not None else np.zeros((len(p.face), 3, 2))
                                 for p, _ in parts])
        geometry = Geometry(vertices, normals, material, double, prim, instances, uv)
        return (geometry if self.instancing else geometry.flattened()), names

    def _mesh_lights(self, geometry: Geometry) -> MeshLights:
        emission = np.array([r.emission for r in self.materials.records]).reshape(-1, 3)
        material = np.asarray(geometry.material)[: geometry.world_rows]
        emits = (emission.max(axis=1) > 0) if len(emission) else np.zeros(0, bool)
        tri = np.flatnonzero(emits[material]) if material.size else np.zeros(0, np.int64)
        v = np.asarray(geometry.vertices, dtype=np.float64)[tri]
        cross = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
        length = np.linalg.norm(cross, axis=1)
        keep = length > 0
        tri, cross, length = tri[keep], cross[keep], length[keep]
        return MeshLights(
            triangle=tri,
            radiance=emission[material[tri]] if tri.size else np.zeros((0, 3)),
            area=0.5 * length,
            normal=cross / length[:, None] if tri.size else np.zeros((0, 3)),
            two_sided=np.asarray(geometry.double_sided)[tri],
        )

    def _framing(self, geometry, reason, path):
        self.log.add(f"{reason}; a default camera frames the scene", path)
        return framing_camera(geometry.bounds()), None

    def _camera(self, path, geometry):
        if path is not None:
            try:
                prim = self.stage.GetPrimAtPath(path)
            except Tf.ErrorException:
                prim = None
            if not prim or not prim.IsA(UsdGeom.Camera):
                found = ", ".join(str(c.GetPath()) for c in self.cameras) or "none"
                raise StageError(f"{path} is not a camera on the stage (cameras: {found})")
        elif self.cameras:
            prim = self.cameras[0]
        else:
            return self._framing(
                geometry, "no camera on the stage", self.stage.GetRootLayer().identifier
            )
        try:
            camera = read_camera(prim, self.time, self.conversion, self.mpu, self.log)
        except Exception as exc:  # noqa: BLE001 - a broken camera must not stop the load
            return self._framing(geometry, f"camera could not be read ({exc})", prim.GetPath())
        return camera, str(prim.GetPath())

    def _default_light(self, kind, camera, name) -> str:
        """Add the default light `kind` for `camera` and warn; its name."""
        light = self.lights.add_default(kind, camera)
        what = ("from the camera's direction, irradiance π W/m², as usdview's camera light"
                if kind == "distant" else "uniform radiance 1, as usdview's dome light")
        self.log.add(f"the stage has no lights; rendered with the {light} ({what})", name)
        return light

    def scene(self, name, time, camera_path, default_light, unloaded) -> Scene:
        geometry, prim_names = self._geometry()
        mesh = self._mesh_lights(geometry)
        lights = self.lights.tables(mesh)
        if geometry.num_triangles == 0 and not lights.types:
            why = [f"not loaded: {u}" for u in unloaded] + list(self.log.lines())
            raise StageError(f"nothing renderable in {name}: no supported geometry and no "
                             "lights" + (f" ({'; '.join(why)})" if why else ""))
        camera, used_camera = self._camera(camera_path, geometry)
        added = None
        if not lights.types and default_light is not None:
            added = self._default_light(default_light, camera, name)
            lights = self.lights.tables(mesh)
        elif not lights.types:
            self.log.add("the stage has no lights and no default light was asked for: it "
                         "renders black (but for the OpenGL mode's ambient term)", name)
        light_names = self.lights.names()
        light_names["mesh"] = tuple(
            prim_names[i] for i in np.asarray(geometry.prim)[np.asarray(lights.mesh.triangle)]
        )
        return Scene(
            geometry=geometry,
            lights=lights,
            camera=camera,
            materials=tuple(self.materials.records),
            prim_names=prim_names,
            light_names=light_names,
            light_opengl=self.lights.opengl(),
            textures=self.materials.textures.result(),
            info=StageInfo(
                path=str(Path(name)) if name else "",
                time=time,
                up_axis=self.up_axis,
                meters_per_unit=self.mpu,
                camera_path=used_camera,
                default_light=added,
                unloaded=unloaded,
            ),
        )
