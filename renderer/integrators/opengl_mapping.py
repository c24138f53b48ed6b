"""OpenGL coefficients for a scene: documented mappings from its `brdf` models and UsdLux
lights, and custom attributes that set them directly.

**Units.** The mapping is chosen so that the OpenGL mode equals the physically based `direct`
mode (without shadows) for Lambertian surfaces under point and distant lights: a light's `Ld`
and `Ls` are its radiant intensity divided by π (W·sr⁻¹/π), or its irradiance divided by π
for a distant light, with inverse-square attenuation `(a, b, c) = (0, 0, 1)`. Then
`kd · Ld · cos θ / d² = (ρ/π) · I · cos θ / d²`, the physical value.

**Materials** (per lobe of a `brdf.Sum`; `π` factors undo the `1/π` of `Ld`):

| lobe | `ka`, `kd` | `ks` | `shininess` |
| --- | --- | --- | --- |
| `Lambertian(ρ)` | `ρ` (summed over lobes) | — | — |
| `Phong(ks, n)` | — | `π · ks · c(n)`, `c = (n+2)/2π` (normalised) or 1 (classic) | `n` (reflection form) |
| `BlinnPhong(ks, n)` | — | `π · ks · c(n)` (its normalisation, or 1) | `n` (half-vector form) |
| `GGX`, `Beckmann` (α = √(αu αv), `F0` its Fresnel at normal incidence) | — | `F0 · (n + 2) / 8` | `n = max(2/α² - 2, 0)` (half-vector form; Walter et al. 2007's Beckmann-Phong equivalence, so that the peak matches `F0 D / 4` at normal incidence) |
| any other model | its directional albedo at normal incidence (`kd`) | — | — |

**Textured materials** (`renderer.textures`): at each point, the lobes textures drive (the
UsdPreviewSurface's diffuse and specular lobes, from the point's inputs) map as the table
says, `kd = ka =` the diffuse albedo, the specular lobe's `ks` and `shininess` by the GGX
row; the coat lobe's constant coefficients are added (`gl_textures`). A custom attribute
fixes its coefficient at every point. The normal map perturbs the normal of `phong`
shading (`flat` and `gouraud` shade with the triangle's own normals by definition).

A shininess stated in one form is converted to the form used (`half_vector` or not) by the
usual equivalence `n_reflection = n_half / 4`. Several specular lobes add their `ks`; the
shininess is that of the lobe with the largest `ks`. `emission` is the material's emitted
radiance. The OpenGL model has no `cos θi` on its specular term, so glossy highlights differ
from `direct` by that factor.

**Lights** (`Ls = Ld` for all; UsdLux's `diffuse` and `specular` multipliers scale `Ld` and
`Ls`; `La = 0`; attenuation `(0, 0, 1)` for every positional light):

| UsdLux light | OpenGL light |
| --- | --- |
| point (`treatAsPoint`, radius 0) | positional at the light, `Ld = I / π` |
| `SphereLight` | positional at the centre, `Ld = L r²` (`I = L π r²`, the far field) |
| `RectLight`, `DiskLight` | positional at the centre, `Ld = L A / π`, spot along the normal with exponent 1 and cutoff 90° (a Lambertian emitter's `cos` falloff) |
| `CylinderLight` | positional at the centre, `Ld = L · 2r · length / π` (its broadside intensity), isotropic |
| `DistantLight` | directional, `Ld = E / π` (`E` its irradiance) |
| `DomeLight` | the global ambient: `L ·` the texture's mean |
| emissive triangle | positional at its centroid, `Ld = L A / π`, spot along the normal, exponent 1, cutoff 90° (180° when two-sided) |

`ShapingAPI` maps onto the spot: `spot_direction` = the emission axis, `spot_cutoff` =
`cone:angle` (min 90° for planar lights), `spot_exponent` = `focus` (plus 1 for planar
lights); `cone:softness` and `focusTint` have no OpenGL counterpart and are ignored.

**Custom attributes** (on the material, or on the light prim; they win over the mapping):

| prim | attribute | type |
| --- | --- | --- |
| material | `opengl:ka`, `opengl:kd`, `opengl:ks`, `opengl:emission` | `color3f` |
| material | `opengl:shininess` | `float` (in the form rendered) |
| light | `opengl:ambient`, `opengl:diffuse`, `opengl:specular` | `color3f` (`La`, `Ld`, `Ls`) |
| light | `opengl:attenuation` | `float3` `(a, b, c)` |
| light | `opengl:spotExponent`, `opengl:spotCutoff` | `float` (cutoff in degrees) |

The attributes are read from the stage once, when the scene is built
(`renderer.usd.opengl`, which says where a material's are found); here they come from
`MaterialRecord.opengl` and `Scene.light_opengl`. Emissive triangles and the loader's
default light (no prim) take no attributes.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np

from brdf import AbstractMicrofacet, BlinnPhong, Lambertian, Phong
from brdf.blinn_phong import blinn_phong_normalization
from renderer.integrators.opengl import GLLights, GLMaterials, GLTextures, microfacet_highlight
from renderer.scene import Scene
from renderer.textures import TextureSet

MATERIAL_ATTRIBUTES = ("ka", "kd", "ks", "emission", "shininess")
_NO_SPOT = math.pi


def _lobes(model):
    return tuple(getattr(model, "lobes", (model,)))


def _specular(lobe):
    """`(ks (3,), shininess, half_vector_form)` of a specular lobe, or None."""
    if isinstance(lobe, Phong):
        n = float(lobe.exponent)
        c = (n + 2.0) / (2.0 * math.pi) if lobe.normalized else 1.0
        return math.pi * c * np.asarray(lobe.ks, np.float64), n, False
    if isinstance(lobe, BlinnPhong):
        n = float(lobe.exponent)
        c = float(blinn_phong_normalization(n)) if lobe.normalized else 1.0
        return math.pi * c * np.asarray(lobe.ks, np.float64), n, True
    if isinstance(lobe, AbstractMicrofacet):
        alpha = math.sqrt(float(lobe.alpha_u) * float(lobe.alpha_v))
        f0 = np.asarray(lobe.fresnel.normal_reflectance(), np.float64).reshape(3)
        ks, n = microfacet_highlight(np.float64(alpha), f0)
        return ks, float(n), True
    return None


def _coefficients(lobes, half_vector: bool):
    """`(kd, ks, shininess)` of lobes (module docstring)."""
    kd = np.zeros(3)
    ks = np.zeros(3)
    shininess, best = 0.0, -1.0
    for lobe in lobes:
        if isinstance(lobe, Lambertian):
            kd = kd + np.asarray(lobe.albedo, np.float64)
            continue
        spec = _specular(lobe)
        if spec is None:
            up = jnp.asarray([0.0, 0.0, 1.0], jnp.float32)
            kd = kd + np.asarray(lobe.directional_albedo(up), np.float64)
            continue
        k, n, half_form = spec
        ks = ks + k
        if k.mean() > best:
            best = k.mean()
            shininess = n if half_form == half_vector else (4.0 * n if half_vector else n / 4.0)
    return kd, ks, shininess


def material_coefficients(record, *, half_vector: bool) -> dict[str, np.ndarray]:
    """`{ka, kd, ks, emission (3,), shininess ()}` of one `MaterialRecord` (module
    docstring), with its custom attributes (`record.opengl`) applied."""
    kd, ks, shininess = _coefficients(_lobes(record.model), half_vector)
    out = {"ka": kd, "kd": kd, "ks": ks, "emission": np.asarray(record.emission, np.float64),
           "shininess": np.float64(shininess)}
    for name in MATERIAL_ATTRIBUTES:
        value = record.opengl.get(f"opengl:{name}")
        if value is not None:
            out[name] = np.asarray(value, np.float64).reshape(out[name].shape)
    return out


def _columns(rows, fields: dict[str, tuple]) -> dict:
    """`{field: float32 (N, *shape)}` of the row dicts `rows` (zero rows: empty arrays)."""
    def column(name, shape):
        if not rows:
            return jnp.zeros((0, *shape), jnp.float32)
        return jnp.asarray(np.stack([np.asarray(r[name]).reshape(shape) for r in rows]),
                           jnp.float32)

    return {name: column(name, shape) for name, shape in fields.items()}


def gl_materials(scene: Scene, *, half_vector: bool) -> GLMaterials:
    """The OpenGL materials of `scene` (module docstring)."""
    rows = [material_coefficients(r, half_vector=half_vector) for r in scene.materials]
    return GLMaterials(**_columns(rows, {"ka": (3,), "kd": (3,), "ks": (3,), "emission": (3,),
                                         "shininess": ()}))


def gl_textures(scene: Scene, *, half_vector: bool) -> GLTextures | None:
    """The per-point OpenGL coefficients of `scene`'s textured materials (module
    docstring), or None when the scene has no textures."""
    if scene.textures is None or scene.geometry.uv is None:
        return None
    coat_ks, coat_n, fixed = [], [], []
    for record in scene.materials:
        lobes = _lobes(record.model)[2:] if record.texture_binding is not None else ()
        _, ks, n = _coefficients(lobes, half_vector)
        coat_ks.append(ks)
        coat_n.append(n)
        fixed.append([f"opengl:{name}" in record.opengl for name in ("ka", "kd", "ks",
                                                                      "shininess")])
    return GLTextures(TextureSet.build(scene.textures, scene.materials),
                      jnp.asarray(np.reshape(coat_ks, (-1, 3)), jnp.float32),
                      jnp.asarray(coat_n, jnp.float32),
                      jnp.asarray(np.reshape(fixed, (-1, 4)), bool),
                      any(r.textures is not None and r.textures.textures("normal")
                          for r in scene.materials))


def _light(position, w, ld, direction=(0.0, 0.0, -1.0), exponent=0.0, cutoff=_NO_SPOT,
           multipliers=(1.0, 1.0)):
    ld = np.asarray(ld, np.float64)
    return {
        "position": np.append(np.asarray(position, np.float64), w),
        "ambient": np.zeros(3),
        "diffuse": ld * multipliers[0],
        "specular": ld * multipliers[1],
        "attenuation": np.array([0.0, 0.0, 1.0]) if w else np.array([1.0, 0.0, 0.0]),
        "spot_direction": np.asarray(direction, np.float64),
        "spot_exponent": np.float64(exponent),
        "spot_cutoff": np.float64(cutoff),
    }


def _shaped(table, i, axis, planar):
    """Spot parameters `(direction, exponent, cutoff)` of row `i` from its shaping."""
    cone = float(table.shaping.cone_angle[i])
    focus = float(table.shaping.focus[i])
    if planar:
        return axis, 1.0 + focus, min(cone, math.pi / 2)
    if cone >= math.pi and focus == 0:
        return axis, 0.0, _NO_SPOT
    return axis, focus, cone


def _rows(scene: Scene):
    """The light dict of every OpenGL light of the scene, before its custom attributes."""
    lights = scene.lights
    for kind in ("point", "sphere", "rect", "disk", "cylinder"):
        t = getattr(lights, kind)
        for i in range(lights.count(kind)):
            mult = (float(t.diffuse[i]), float(t.specular[i]))
            if kind in ("rect", "disk"):
                axis = np.asarray(t.normal[i])
                ld = np.asarray(t.radiance[i]) * float(t.area[i]) / math.pi
                position = t.center[i]
            elif kind == "cylinder":
                axis = np.asarray(t.axis[i])
                length = 2.0 * float(np.linalg.norm(t.half_axis[i]))
                ld = np.asarray(t.radiance[i]) * 2.0 * float(t.radius[i]) * length / math.pi
                position = t.center[i]
            elif kind == "sphere":
                axis = np.asarray(t.axis[i])
                ld = np.asarray(t.radiance[i]) * float(t.radius[i]) ** 2
                position = t.center[i]
            else:
                axis = np.asarray(t.axis[i])
                ld = np.asarray(t.intensity[i]) / math.pi
                position = t.position[i]
            direction, exponent, cutoff = _shaped(t, i, axis, kind in ("rect", "disk"))
            yield kind, i, _light(position, 1.0, ld, direction, exponent, cutoff, mult)
    t = lights.distant
    for i in range(lights.count("distant")):
        mult = (float(t.diffuse[i]), float(t.specular[i]))
        yield "distant", i, _light(
            t.direction[i], 0.0, np.asarray(t.irradiance[i]) / math.pi, multipliers=mult)
    t = lights.mesh
    corners = np.asarray(scene.geometry.vertices)[np.asarray(t.triangle)]
    for i in range(lights.count("mesh")):
        ld = np.asarray(t.radiance[i]) * float(t.area[i]) / math.pi
        cutoff = _NO_SPOT if bool(t.two_sided[i]) else math.pi / 2
        yield "mesh", i, _light(corners[i].mean(axis=0), 1.0, ld, t.normal[i], 1.0, cutoff)


def gl_scene(scene: Scene, *, half_vector: bool, ambient=None) -> tuple[GLMaterials, GLLights]:
    """`(gl_materials, gl_lights)` of `scene`."""
    return gl_materials(scene, half_vector=half_vector), gl_lights(scene, ambient=ambient)


def gl_lights(scene: Scene, *, ambient=None) -> GLLights:
    """The OpenGL lights of `scene` (module docstring), each with its custom attributes
    (`Scene.light_opengl`) applied.

    **Arguments:**

    - `scene`: the loaded scene.
    - `ambient`: the global ambient `(3,)`; default: the dome light's mean radiance, else 0.
    """
    rows = []
    for kind, index, light in _rows(scene):
        overrides = scene.light_opengl.get(kind, ())
        if index < len(overrides):
            light.update(overrides[index])
        rows.append(light)
    if ambient is None:
        dome = scene.lights.dome
        ambient = np.zeros(3)
        if scene.lights.count("dome"):
            texture = np.asarray(dome.texture, np.float64).reshape(-1, 3).mean(axis=0)
            ambient = np.asarray(dome.radiance[0], np.float64) * texture
    columns = _columns(rows, {"position": (4,), "ambient": (3,), "diffuse": (3,),
                              "specular": (3,), "attenuation": (3,), "spot_direction": (3,),
                              "spot_exponent": (), "spot_cutoff": ()})
    return GLLights(**columns,
                    global_ambient=jnp.asarray(np.broadcast_to(ambient, 3), jnp.float32))
