"""The same `Scene` as a Mitsuba 3 scene, and reference renders of it.

```python
from renderer.reference.scene import render_reference
ref = render_reference(scene, 64, 64, spp=1024, integrator="direct")
ref.image          # (64, 64, 3) float32, the same radiance units as `renderer.rendering`
ref.warnings       # what Mitsuba cannot represent exactly
```

Mitsuba comes from `brdf.mitsuba.runtime.mitsuba()` (never `import mitsuba`).

**Geometry.** One `mi.Mesh` per (material, `doubleSided`) group of triangles, built in memory
from the `Scene`'s triangle arrays with unshared corners: positions, faces and the per-corner
shading normals (so Mitsuba interpolates exactly the normals `renderer.trace.surface` does).
The winding is the `Scene`'s, so Mitsuba's geometric normal is our front side.
**Instances** (`renderer.scene.Instances`): each prototype is a `shapegroup` of its own
meshes (grouped the same way, in the prototype's frame), and each instance an `instance` of
it with the instance's `to_world`, so Mitsuba instances exactly what we instance.

**Camera.** `renderer.trace.camera.mitsuba_perspective`: the `perspective` sensor with the same
field of view, principal point offsets, clipping range and orientation; an `hdrfilm` with a
`box` reconstruction filter and float32 RGB; the `independent` sampler.

**BSDFs**, per material: the `mitsuba:` ground truth (`MaterialRecord.mitsuba`) where present,
else Mitsuba's own plugin of our model (`brdf.mitsuba.interop.native_dict`), else our model
wrapped as a Python BSDF (`brdf.mitsuba.interop.wrap`; the render then runs in Dr.Jit's
evaluated mode, `brdf.mitsuba.runtime.evaluated_mode`, which Python BSDFs need). Double-sided triangles wrap it in `twosided`.
A material that renders with textures gets Mitsuba `bitmap` textures of the same texels
feeding our lobes per point, and Mitsuba's `normalmap` (`renderer.reference.textured`); the
meshes then carry texture coordinates `(s, 1 - t)`.

**Lights** (USD lights emit along their local -Z, Mitsuba's along +Z; every mapping below
states its frame):

| `Scene` table | Mitsuba | exact? |
| --- | --- | --- |
| `point` (no cone) | `point`, `intensity = I` | yes |
| `point` with a cone | `spot`, `intensity = I`, `cutoff_angle = cone_angle`, `beam_width = (1 - softness) · cone_angle`, `to_world = look_at(position, position + axis)` (Mitsuba's +Z onto our axis) | at softness 0 only: UsdLux fades by `1 - smoothstep` of the angle, Mitsuba linearly in the angle between `beam_width` and `cutoff_angle` (same end points and midpoint); `focus` is not representable |
| `sphere` | `sphere` shape (`center`, `radius`) with an `area` emitter of `radiance = L` | yes without shaping |
| `rect`, `disk` | `rectangle`, `disk` with `to_world` columns `(half_u, half_v, normal, center)`: Mitsuba's unit square/disk in XY with +Z normal onto ours (the emitting side), `area` emitter | yes without shaping |
| `cylinder` | `cylinder` from `center - half_axis` to `center + half_axis`, `radius`, `area` emitter (open, outward normals: no caps, as UsdLux) | yes without shaping |
| `distant` | `directional`, `direction = -direction` (Mitsuba's is the propagation direction), `irradiance = E` | for angle 0; for a cone, exact for Lambertian surfaces while the whole cone is above their horizon (the projected solid angle of a cap is `π sin²θ cos β`), approximate for glossy ones |
| `dome` | `constant` (`radiance = L`), or `envmap` of the texture times `L` with `to_world = rotation` (Mitsuba's latlong layout equals OpenEXR's; both filter bilinearly) | yes |
| `mesh` | an `area` emitter (`radiance = L`) on the group's mesh | one-sided: yes; a two-sided emitter emits on its front only in Mitsuba |

A stage without lights arrives here with the loader's default light in these tables (a delta
`distant` row from the camera, or a white `dome`: `renderer.usd.lights`), so the reference
renders the same light as every mode, exactly.

Mitsuba's area emitters cannot be shaped, so `ShapingAPI` on a sphere, rect, disk or
cylinder light is dropped (warned); UsdLux's `diffuse`/`specular` multipliers (other than 1)
have no Mitsuba counterpart (warned; our physically based modes ignore them too). The shapes
of analytic lights get a black `diffuse` BSDF: in the `Scene` they emit and block, they do not
reflect.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from brdf.mitsuba.interop import native_dict, rgb_dict, wrap
from brdf.mitsuba.runtime import evaluated_mode, mitsuba
from renderer.reference.camera import mitsuba_perspective
from renderer.reference.textured import cutout_threshold, mitsuba_uv, textured_bsdf
from renderer.scene import Scene

INTEGRATORS = ("direct", "path")
PASS_SAMPLES = 1 << 22
_BLACK = {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.0, 0.0, 0.0]}}


@dataclasses.dataclass(frozen=True)
class MitsubaScene:
    """A loaded Mitsuba scene (`scene`), whether any BSDF is a Python plugin (`python_bsdfs`,
    which needs the evaluated mode) and the conversion's `warnings`."""

    scene: object
    python_bsdfs: bool
    warnings: tuple[str, ...]


@dataclasses.dataclass(frozen=True)
class ReferenceResult:
    """A Mitsuba render: `image (H, W, 3)` float32, `render_s` seconds, `warnings`."""

    image: np.ndarray
    render_s: float
    warnings: tuple[str, ...]


def _bsdf(mi, scene: Scene, record, double_sided: bool, warn):
    """The Mitsuba BSDF of a material row and whether it is our model wrapped."""
    if record.mitsuba is not None:
        bsdf, wrapped = dict(record.mitsuba), False
    elif record.texture_binding is not None and scene.textures is not None:
        bsdf, wrapped = textured_bsdf(mi, scene.textures, record, warn), True
    else:
        native = native_dict(record.model)
        bsdf, wrapped = (native, False) if native is not None else (wrap(record.model), True)
    if double_sided and not (isinstance(bsdf, dict) and bsdf.get("type") == "twosided"):
        bsdf = {"type": "twosided", "bsdf": bsdf}
    return bsdf, wrapped


def _meshes(mi, scene: Scene, warn):
    """`{name: mi.Mesh}` per (material, double_sided) group of the world's rows, a
    `shapegroup` per prototype and an `instance` per instance (module docstring), and whether
    any BSDF is wrapped."""
    geom = scene.geometry
    out, wrapped_any = _mesh_groups(mi, scene, np.arange(geom.world_rows), "mesh", warn)
    if geom.instances is None:
        return out, wrapped_any
    inst = geom.instances
    for p, (start, count) in enumerate(zip(np.asarray(inst.start), np.asarray(inst.count),
                                           strict=True)):
        meshes, wrapped = _mesh_groups(mi, scene, np.arange(start, start + count),
                                       f"prototype_{p}", warn)
        wrapped_any |= wrapped
        out[f"prototype_{p}"] = {"type": "shapegroup", **meshes}
    for i, (p, m) in enumerate(zip(np.asarray(inst.prototype), np.asarray(inst.to_world,
                                                                          np.float64),
                                   strict=True)):
        out[f"instance_{i}"] = {"type": "instance",
                                "shapegroup": {"type": "ref", "id": f"prototype_{int(p)}"},
                                "to_world": mi.ScalarTransform4f(m.tolist())}
    return out, wrapped_any


def _mesh_groups(mi, scene: Scene, rows_in, prefix: str, warn):
    """One `mi.Mesh` per (material, double_sided) group of the rows `rows_in`."""
    geom = scene.geometry
    vertices = np.asarray(geom.vertices, np.float32)[rows_in]
    normals = np.asarray(geom.normals, np.float32)[rows_in]
    uv = None if geom.uv is None else mitsuba_uv(np.asarray(geom.uv)[rows_in])
    material = np.asarray(geom.material)[rows_in]
    double = np.asarray(geom.double_sided)[rows_in]
    out, wrapped_any = {}, False
    for m, d in sorted({(int(a), bool(b)) for a, b in zip(material, double, strict=True)}):
        rows = np.flatnonzero((material == m) & (double == d))
        record = scene.materials[m]
        props = mi.Properties()
        bsdf, wrapped = _bsdf(mi, scene, record, d, warn)
        wrapped_any |= wrapped
        props["bsdf"] = bsdf if not isinstance(bsdf, dict) else mi.load_dict(bsdf)
        if record.emissive:
            props["emitter"] = mi.load_dict({"type": "area", "radiance": rgb_dict(record.emission)})
            if d:
                warn(f"two-sided emitter {record.name} emits on its front side only in Mitsuba")
        mesh = mi.Mesh(f"{prefix}_{m}_{int(d)}", 3 * len(rows), len(rows), props=props,
                       has_vertex_normals=True, has_vertex_texcoords=uv is not None)
        params = mi.traverse(mesh)
        params["vertex_positions"] = vertices[rows].reshape(-1)
        params["faces"] = np.arange(3 * len(rows), dtype=np.uint32)
        params["vertex_normals"] = normals[rows].reshape(-1)
        if uv is not None:
            params["vertex_texcoords"] = uv[rows].reshape(-1)
        params.update()
        out[f"{prefix}_{m}_{int(d)}"] = mesh
    return out, wrapped_any


def _shaping_is_trivial(shaping, i) -> bool:
    return (float(shaping.cone_angle[i]) >= math.pi and float(shaping.focus[i]) == 0.0)


def _look_at(mi, origin, axis):
    origin = np.asarray(origin, np.float64)
    axis = np.asarray(axis, np.float64)
    up = np.array([0.0, 1.0, 0.0]) if abs(axis[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    return mi.ScalarTransform4f().look_at(origin=origin.tolist(), target=(origin + axis).tolist(),
                                          up=up.tolist())


def _area_emitter(t, i):
    return {"type": "area", "radiance": rgb_dict(t.radiance[i])}


def _lights(mi, scene: Scene, warn) -> dict:
    """Mitsuba emitters (and emitter shapes) for every light table (module docstring)."""
    lights, names = scene.lights, scene.light_names
    out = {}
    for kind in lights.types:
        t = getattr(lights, kind)
        for i in range(lights.count(kind)):
            name, path = f"{kind}_{i}", names[kind][i] if kind != "mesh" else None
            if kind in ("point", "sphere", "rect", "disk", "cylinder"):
                if not np.allclose([float(t.diffuse[i]), float(t.specular[i])], 1.0):
                    warn(f"diffuse/specular multipliers of {path} are not representable")
            if kind == "point":
                out[name] = _point(mi, t, i, path, warn)
            elif kind in ("sphere", "rect", "disk", "cylinder"):
                if not _shaping_is_trivial(t.shaping, i):
                    warn(f"ShapingAPI on area light {path} is not representable; dropped")
                out[name] = _shape_light(mi, kind, t, i)
            elif kind == "distant":
                out[name] = {"type": "directional", "direction": (-np.asarray(t.direction[i],
                             np.float64)).tolist(), "irradiance": rgb_dict(t.irradiance[i])}
            elif kind == "dome":
                out[name] = _dome(mi, t)
    return out


def _point(mi, t, i, path, warn):
    position = np.asarray(t.position[i], np.float64)
    cone = float(t.shaping.cone_angle[i])
    if float(t.shaping.focus[i]) != 0.0:
        warn(f"shaping focus of {path} is not representable in Mitsuba; dropped")
    if cone >= math.pi:
        return {"type": "point", "position": position.tolist(), "intensity": rgb_dict(t.intensity[i])}
    softness = float(t.shaping.cone_softness[i])
    if softness > 0:
        warn(f"cone softness of {path}: Mitsuba's spot falloff is linear, UsdLux's a smoothstep")
    degrees = math.degrees(cone)
    return {"type": "spot", "intensity": rgb_dict(t.intensity[i]), "cutoff_angle": degrees,
            "beam_width": degrees * (1.0 - softness), "to_world": _look_at(mi, position,
                                                                           t.axis[i])}


def _shape_light(mi, kind, t, i):
    light = {"emitter": _area_emitter(t, i), "bsdf": _BLACK}
    if kind == "sphere":
        return {"type": "sphere", "center": np.asarray(t.center[i], np.float64).tolist(),
                "radius": float(t.radius[i]), **light}
    if kind == "cylinder":
        c, h = np.asarray(t.center[i], np.float64), np.asarray(t.half_axis[i], np.float64)
        return {"type": "cylinder", "p0": (c - h).tolist(), "p1": (c + h).tolist(),
                "radius": float(t.radius[i]), **light}
    m = np.eye(4)
    m[:3, 0], m[:3, 1] = np.asarray(t.half_u[i]), np.asarray(t.half_v[i])
    m[:3, 2], m[:3, 3] = np.asarray(t.normal[i]), np.asarray(t.center[i])
    return {"type": "rectangle" if kind == "rect" else "disk",
            "to_world": mi.ScalarTransform4f(m.tolist()), **light}


def _dome(mi, t):
    texture = np.asarray(t.texture, np.float32)
    if texture.shape[:2] == (1, 1):
        return {"type": "constant", "radiance": rgb_dict(np.asarray(t.radiance[0]) * texture[0, 0])}
    m = np.eye(4)
    m[:3, :3] = np.asarray(t.rotation[0], np.float64)
    scaled = texture * np.asarray(t.radiance[0], np.float32)
    return {"type": "envmap", "bitmap": mi.Bitmap(scaled), "to_world":
            mi.ScalarTransform4f(m.tolist())}


def _sensor(mi, scene: Scene, width: int, height: int, spp: int) -> dict:
    p = mitsuba_perspective(scene.camera, width, height)
    return {
        "type": "perspective",
        "fov": p["fov"],
        "fov_axis": p["fov_axis"],
        "principal_point_offset_x": p["principal_point_offset_x"],
        "principal_point_offset_y": p["principal_point_offset_y"],
        "near_clip": p["near_clip"],
        "far_clip": p["far_clip"],
        "to_world": mi.ScalarTransform4f(np.asarray(p["to_world"]).tolist()),
        "film": {"type": "hdrfilm", "width": width, "height": height,
                 "rfilter": {"type": "box"}, "pixel_format": "rgb",
                 "component_format": "float32"},
        "sampler": {"type": "independent", "sample_count": spp},
    }


def _integrator(name: str, max_depth: int | None, cutouts: bool) -> dict:
    """Mitsuba's integrator; `volpath` where cut-outs must let shadow rays through
    (`renderer.reference.textured`)."""
    if name not in INTEGRATORS:
        raise ValueError(f"integrator {name!r} is not one of {INTEGRATORS}")
    if cutouts:
        return {"type": "volpath", "max_depth": 2 if name == "direct" else int(
            -1 if max_depth is None else max_depth)}
    out = {"type": name}
    if name == "path" and max_depth is not None:
        out["max_depth"] = int(max_depth)
    return out


def load_scene(scene: Scene, width: int, height: int, *, spp: int = 1,
               integrator: str = "direct", max_depth: int | None = None) -> MitsubaScene:
    """Convert `scene` (module docstring) and load it with `mi.load_dict`.

    **Arguments:** the `Scene`, the image size, the sampler's samples per pixel, the
    integrator (`"direct"` or `"path"`) and, for `path`, Mitsuba's `max_depth`.
    """
    mi = mitsuba()
    warnings: list[str] = []

    def warn(line):
        if line not in warnings:
            warnings.append(line)

    meshes, wrapped = _meshes(mi, scene, warn)
    cutouts = scene.textures is not None and any(
        r.mitsuba is None and r.texture_binding is not None
        and cutout_threshold(r.texture_binding) > 0 for r in scene.materials)
    desc = {"type": "scene", "integrator": _integrator(integrator, max_depth, cutouts),
            "sensor": _sensor(mi, scene, width, height, spp), **meshes, **_lights(mi, scene, warn)}
    return MitsubaScene(mi.load_dict(desc), wrapped, tuple(warnings))


def render_reference(scene: Scene, width: int, height: int, spp: int, *,
                     integrator: str = "direct", max_depth: int | None = None,
                     seed: int = 0, pass_samples: int = PASS_SAMPLES) -> ReferenceResult:
    """Render `scene` with Mitsuba.

    **Arguments:**

    - `scene`, `width`, `height`, `spp`: what and how many samples per pixel.
    - `integrator`, `max_depth`: Mitsuba's integrator (`direct`, or `path` with its
      `max_depth`).
    - `seed`: the sampler seed (pass `k` uses `seed + k`).
    - `pass_samples`: most samples per `mi.render` call (bounds Mitsuba's memory); the image
      is the mean of the passes.

    **Returns:** a `ReferenceResult`.

    **Raises:** `ValueError` for `spp < 1`, or an image of more pixels than `pass_samples`
    (a pass renders at least one sample of every pixel).
    """
    if spp < 1:
        raise ValueError(f"Mitsuba reference: spp must be at least 1, got {spp}")
    if width * height > pass_samples:
        raise ValueError(f"Mitsuba reference: {width}×{height} pixels are more than one pass "
                         f"takes ({pass_samples} samples, one per pixel at least)")
    passes = 1
    while width * height * spp // passes > pass_samples or spp % passes:
        passes += 1
    per_pass = spp // passes
    loaded = load_scene(scene, width, height, spp=per_pass, integrator=integrator,
                        max_depth=max_depth)
    mi = mitsuba()
    total = np.zeros((height, width, 3))
    start = time.perf_counter()
    with evaluated_mode(loaded.python_bsdfs):
        for k in range(passes):
            image = mi.render(loaded.scene, spp=per_pass, seed=seed + k)
            total += np.asarray(image, np.float64)[..., :3]
    return ReferenceResult((total / passes).astype(np.float32), time.perf_counter() - start,
                           loaded.warnings)
