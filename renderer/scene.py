"""The scene as flat arrays: what `renderer.usd.load_stage` produces and the renderers consume.

**World frame**: right-handed, **Y up**, lengths in **metres** (a stage's `upAxis` and
`metersPerUnit` are converted on load: a Z-up stage is rotated by -90° about X, so
`(x, y, z)_usd -> (x, z, -y)`). Radiance in W·sr⁻¹·m⁻² (linear RGB, the UsdLux "nit" scale:
a light of intensity 1 seen head-on gives pixel value 1), irradiance in W·m⁻², radiant
intensity in W·sr⁻¹. Every float array is float32, every index array int32.

Only the array containers (`Geometry`, `Lights` and its tables, `Camera`) enter `jit`; they are
`equinox.Module`s whose fields are all arrays. `Scene` itself is a plain frozen dataclass that
also carries the material table (`brdf` models, and the `MaterialLayout` the kernels are compiled for),
names for reporting and where the stage came from.

**Geometry** (`T` triangles):

| field | shape | meaning |
| --- | --- | --- |
| `vertices` | `(T, 3, 3)` | triangle corners (triangle, corner, xyz); the geometric normal `normalize(cross(v1 - v0, v2 - v0))` is the front side (winding already corrected for `leftHanded` orientation and mirroring transforms) |
| `normals` | `(T, 3, 3)` | unit shading normal at each corner |
| `face_normal` | `(T, 3)` | the unit geometric normal, computed from `vertices` in float64 at construction (`+z` for a degenerate triangle), so that a hit gathers it instead of the corners |
| `material` | `(T,)` int32 | row of the material table |
| `double_sided` | `(T,)` bool | the prim's `doubleSided` |
| `prim` | `(T,)` int32 | index into `Scene.prim_names` |
| `uv` | `(T, 3, 2)` or None | texture coordinates `(s, t)` at each corner, from the uv set the triangle's material reads (`renderer.textures`); None when no material of the scene is textured |
| `instances` | `Instances` or None | copies of prototypes placed in the world (below) |

**Instances** (`UsdGeom.PointInstancer`s and instanceable prims). The rows of `Geometry` are
the world's own triangles first, `0 .. instances.first_row - 1`, in the world frame; then
every prototype's triangles, in that prototype's own frame, which the renderers see only
through the instances placing them: instance `i` shows the rows of prototype
`instances.prototype[i]` moved by `instances.to_world[i]`. Per-row fields (normals,
materials, sides, prims) mean the same for both kinds of row; a ray engine reports which
instance it hit (`renderer.trace.Hit.instance`), and positions and normals of a prototype
row go to the world through its instance's `to_world` and `normal_to_world`.
`Geometry.flattened()` copies every instance out into world rows. A mirroring instance
(negative determinant) keeps the prototype's front side as the side its transformed normal
points to, as the loader does for mirrored meshes.

**Lights**: one table per type, struct of arrays, `N` rows each (0 when absent). The common
fields of the positioned types are `to_world (N, 4, 4)` (the light prim's local-to-world
matrix in the world frame above, column-vector convention, scale included), `diffuse`,
`specular (N,)` (UsdLux's non-physical per-light multipliers, to be honoured or ignored by a
renderer) and `shaping` (`Shaping`). A light's emission axis is its local `-Z`.

| table | specific fields |
| --- | --- |
| `point` | `position (N, 3)`, `axis (N, 3)` unit emission axis, `intensity (N, 3)` radiant intensity |
| `sphere` | `center (N, 3)`, `radius (N,)`, `axis (N, 3)`, `radiance (N, 3)`, `area (N,)` |
| `rect` | `center (N, 3)`, `half_u`, `half_v (N, 3)` (local X·width/2, Y·height/2 in world), `normal (N, 3)` unit emitting side, `radiance (N, 3)`, `area (N,)` |
| `disk` | as `rect`, with `half_u`, `half_v` the local X and Y radius vectors (an ellipse under non-uniform scale) |
| `cylinder` | `center (N, 3)`, `half_axis (N, 3)` (local X·length/2), `radius (N,)`, `axis (N, 3)`, `radiance (N, 3)`, `area (N,)` (the side; the caps do not emit) |
| `distant` | `direction (N, 3)` unit, towards the light; `half_angle (N,)` radians; `radiance (N, 3)` inside the cone; `irradiance (N, 3)` on a surface facing the light (`= radiance · π sin²(min(half_angle, π/2))`; the only meaningful value of a delta light, `half_angle = 0`) |
| `dome` | at most one row: `radiance (N, 3)` scale, `rotation (N, 3, 3)` from the dome's OpenEXR latlong frame to the world, and `texture (H, W, 3)` (a 1×1 white texture when the dome has none) |
| `mesh` | emissive triangles: `triangle (N,)` row of `Geometry`, `radiance (N, 3)`, `area (N,)`, `normal (N, 3)` front-side unit normal, `two_sided (N,)` bool |

The dome texture's latlong mapping (OpenEXR's): for a world direction `w`, `l = rotation.T @ w`,
latitude `asin(l_y)`, longitude `atan2(l_x, l_z)`; pixel column `(π - longitude) / 2π · W`,
row `(π/2 - latitude) / π · H` (row 0 at the top).

**Camera**: see `Camera`; `renderer.trace.camera` turns it into rays.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from brdf import AbstractBRDF
from renderer.textures import MaterialTextures, SceneTextures

LIGHT_TYPES = ("point", "sphere", "rect", "disk", "cylinder", "distant", "dome", "mesh")


def _f32(x):
    """`x` as a float32 device array. `jax.device_put` copies a NumPy array as it is, where
    `jnp.asarray` compiles a conversion per shape (about 15-50 ms each at load)."""
    return jax.device_put(np.asarray(x, dtype=np.float32))


def _i32(x):
    """`x` as an int32 device array (`_f32`)."""
    return jax.device_put(np.asarray(x, dtype=np.int32))


def _bool(x):
    """`x` as a bool device array (`_f32`)."""
    return jax.device_put(np.asarray(x, dtype=bool))


def face_normals(vertices) -> np.ndarray:
    """Unit geometric normals `(T, 3)`, `normalize(cross(v1 - v0, v2 - v0))` of triangles
    `(T, 3, 3)`, in float64; `+z` for a triangle of zero area."""
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3, 3)
    n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return np.where(length > 0, n / np.where(length > 0, length, 1.0), [0.0, 0.0, 1.0])


class Instances(eqx.Module):
    """Copies of prototypes placed in the world (see the module docstring).

    - `first_row` (static): the first row of `Geometry` that belongs to a prototype.
    - `start`, `count (P,)`: the rows of each prototype.
    - `to_world (I, 4, 4)`: each instance's prototype-to-world matrix (column vectors).
    - `normal_to_world (I, 3, 3)`: the inverse transpose of its linear part (for normals).
    - `prototype (I,)`: the prototype each instance shows.
    """

    start: Int[Array, " P"]
    count: Int[Array, " P"]
    to_world: Float[Array, "I 4 4"]
    normal_to_world: Float[Array, "I 3 3"]
    prototype: Int[Array, " I"]
    first_row: int = eqx.field(static=True)

    def __init__(self, first_row, start, count, to_world, prototype):
        """Converts each field to its dtype and derives `normal_to_world` (float64 inverse)."""
        matrices = np.asarray(to_world, np.float64).reshape(-1, 4, 4)
        self.first_row = int(first_row)
        self.start = _i32(start)
        self.count = _i32(count)
        self.to_world = _f32(matrices)
        self.normal_to_world = _f32(np.linalg.inv(matrices[:, :3, :3]).transpose(0, 2, 1))
        self.prototype = _i32(prototype)

    @property
    def num_instances(self) -> int:
        """`I`, the number of instances."""
        return int(self.prototype.shape[0])

    def triangles_shown(self) -> int:
        """Triangles the instances show together (each instance counts its prototype's)."""
        return int(np.asarray(self.count)[np.asarray(self.prototype)].sum())


class Geometry(eqx.Module):
    """All triangles of the scene; see the module docstring."""

    vertices: Float[Array, "T 3 3"]
    normals: Float[Array, "T 3 3"]
    material: Int[Array, " T"]
    double_sided: Bool[Array, " T"]
    prim: Int[Array, " T"]
    face_normal: Float[Array, "T 3"]
    instances: Instances | None
    uv: Float[Array, "T 3 2"] | None

    def __init__(self, vertices, normals, material, double_sided, prim, instances=None,
                 uv=None):
        """Converts each field to its dtype and derives `face_normal` from `vertices`."""
        self.vertices = _f32(vertices)
        self.normals = _f32(normals)
        self.material = _i32(material)
        self.double_sided = _bool(double_sided)
        self.prim = _i32(prim)
        self.face_normal = _f32(face_normals(vertices))
        self.instances = instances
        self.uv = None if uv is None else _f32(np.asarray(uv).reshape(-1, 3, 2))

    @property
    def num_triangles(self) -> int:
        """`T`, the number of rows (world triangles and prototype triangles)."""
        return int(self.vertices.shape[0])

    @property
    def world_rows(self) -> int:
        """Rows of the world's own triangles (all rows when there are no instances)."""
        return self.num_triangles if self.instances is None else self.instances.first_row

    def flattened(self) -> Geometry:
        """This geometry with every instance copied out into world rows (rows of the world
        first, then each instance's copy of its prototype, in instance order), no instances."""
        if self.instances is None:
            return self
        inst, rows = self.instances, self.world_rows
        start, count = np.asarray(inst.start), np.asarray(inst.count)
        proto = np.asarray(inst.prototype)
        copied = [np.arange(start[p], start[p] + count[p]) for p in proto]
        take = np.concatenate([np.arange(rows), *copied]).astype(np.int64)
        owner = np.concatenate([np.full(rows, -1), *(np.full(len(c), i)
                                                     for i, c in enumerate(copied))])
        vertices = np.asarray(self.vertices, np.float64)[take]
        normals = np.asarray(self.normals, np.float64)[take]
        to_world = np.asarray(inst.to_world, np.float64)
        normal_to_world = np.linalg.inv(to_world[:, :3, :3]).transpose(0, 2, 1)
        moved = owner >= 0
        m = to_world[owner[moved]]
        vertices[moved] = np.einsum("tij,tkj->tki", m[:, :3, :3], vertices[moved]) + m[:, None,
                                                                                       :3, 3]
        n = np.einsum("tij,tkj->tki", normal_to_world[owner[moved]], normals[moved])
        normals[moved] = n / np.linalg.norm(n, axis=-1, keepdims=True)
        mirrored = np.zeros(len(take), bool)
        mirrored[moved] = np.linalg.det(m[:, :3, :3]) < 0
        vertices[mirrored] = vertices[mirrored][:, ::-1]  # keep the front side (docstring)
        normals[mirrored] = normals[mirrored][:, ::-1]
        uv = None
        if self.uv is not None:
            uv = np.asarray(self.uv)[take]
            uv[mirrored] = uv[mirrored][:, ::-1]
        return Geometry(vertices, normals, np.asarray(self.material)[take],
                        np.asarray(self.double_sided)[take], np.asarray(self.prim)[take],
                        uv=uv)

    def bounds(self) -> np.ndarray:
        """Axis-aligned world bounds `(2, 3)` (min, max) of every triangle shown (world rows
        and instances); zeros when there are none."""
        v = np.asarray(self.vertices, np.float64)
        points = [v[: self.world_rows].reshape(-1, 3)]
        if self.instances is not None and self.instances.num_instances:
            inst = self.instances
            start, count = np.asarray(inst.start), np.asarray(inst.count)
            corners = []
            for p in range(len(start)):  # each prototype's box corners, moved by its instances
                pv = v[start[p]: start[p] + count[p]].reshape(-1, 3)
                lo, hi = (pv.min(0), pv.max(0)) if pv.size else (np.zeros(3), np.zeros(3))
                corners.append(np.array([[(hi if k >> a & 1 else lo)[a] for a in range(3)]
                                         for k in range(8)]))
            m = np.asarray(inst.to_world, np.float64)
            box = np.stack(corners)[np.asarray(inst.prototype)]  # (I, 8, 3)
            points.append((np.einsum("iab,ikb->ika", m[:, :3, :3], box)
                           + m[:, None, :3, 3]).reshape(-1, 3))
        points = np.concatenate(points)
        if points.size == 0:
            return np.zeros((2, 3), dtype=np.float32)
        return np.stack([points.min(axis=0), points.max(axis=0)]).astype(np.float32)


class Shaping(eqx.Module):
    """UsdLux `ShapingAPI` per light, as the clarified UsdLux text defines it.

    - `cone_angle (N,)`: cut-off angle off the emission axis, radians (π: no cone).
    - `cone_softness (N,)`: in [0, 1]; the emission is multiplied by
      `1 - smoothstep(θ, lerp(softness, cone_angle, 0), cone_angle)` of the off-axis angle.
    - `focus (N,)`: exponent of `|emission direction · light normal|`, >= 0.
    - `focus_tint (N, 3)`: `lerp(focus factor, focus_tint, 1)` multiplies the emission.
    """

    cone_angle: Float[Array, " N"] = eqx.field(converter=_f32)
    cone_softness: Float[Array, " N"] = eqx.field(converter=_f32)
    focus: Float[Array, " N"] = eqx.field(converter=_f32)
    focus_tint: Float[Array, "N 3"] = eqx.field(converter=_f32)

    @classmethod
    def none(cls, n: int) -> Shaping:
        """`n` lights without shaping."""
        return cls(np.full(n, np.pi), np.zeros(n), np.zeros(n), np.zeros((n, 3)))


class PointLights(eqx.Module):
    """Point lights (`SphereLight` with `treatAsPoint` or radius 0). `intensity` is the
    radiant intensity along the axis before shaping, W/sr: `L · π r²` of the sphere it stands
    for (its far field), `L / 4` when normalized, and `L` for an unnormalized radius 0."""

    position: Float[Array, "N 3"] = eqx.field(converter=_f32)
    axis: Float[Array, "N 3"] = eqx.field(converter=_f32)
    intensity: Float[Array, "N 3"] = eqx.field(converter=_f32)
    diffuse: Float[Array, " N"] = eqx.field(converter=_f32)
    specular: Float[Array, " N"] = eqx.field(converter=_f32)
    to_world: Float[Array, "N 4 4"] = eqx.field(converter=_f32)
    shaping: Shaping


class SphereLights(eqx.Module):
    """Spherical area lights emitting `radiance` outwards from every point of the sphere."""

    center: Float[Array, "N 3"] = eqx.field(converter=_f32)
    radius: Float[Array, " N"] = eqx.field(converter=_f32)
    axis: Float[Array, "N 3"] = eqx.field(converter=_f32)
    radiance: Float[Array, "N 3"] = eqx.field(converter=_f32)
    area: Float[Array, " N"] = eqx.field(converter=_f32)
    diffuse: Float[Array, " N"] = eqx.field(converter=_f32)
    specular: Float[Array, " N"] = eqx.field(converter=_f32)
    to_world: Float[Array, "N 4 4"] = eqx.field(converter=_f32)
    shaping: Shaping


class QuadLights(eqx.Module):
    """Rectangles (`RectLight`) or disks (`DiskLight`): one-sided planar emitters.

    A point of the emitter is `center + a · half_u + b · half_v` with `(a, b)` in `[-1, 1]²`
    (rect) or the unit disk (disk); it emits `radiance` on the `normal` side only.
    """

    center: Float[Array, "N 3"] = eqx.field(converter=_f32)
    half_u: Float[Array, "N 3"] = eqx.field(converter=_f32)
    half_v: Float[Array, "N 3"] = eqx.field(converter=_f32)
    normal: Float[Array, "N 3"] = eqx.field(converter=_f32)
    radiance: Float[Array, "N 3"] = eqx.field(converter=_f32)
    area: Float[Array, " N"] = eqx.field(converter=_f32)
    diffuse: Float[Array, " N"] = eqx.field(converter=_f32)
    specular: Float[Array, " N"] = eqx.field(converter=_f32)
    to_world: Float[Array, "N 4 4"] = eqx.field(converter=_f32)
    shaping: Shaping


class CylinderLights(eqx.Module):
    """Cylinders along their local X axis emitting outwards from the side (not the caps)."""

    center: Float[Array, "N 3"] = eqx.field(converter=_f32)
    half_axis: Float[Array, "N 3"] = eqx.field(converter=_f32)
    radius: Float[Array, " N"] = eqx.field(converter=_f32)
    axis: Float[Array, "N 3"] = eqx.field(converter=_f32)
    radiance: Float[Array, "N 3"] = eqx.field(converter=_f32)
    area: Float[Array, " N"] = eqx.field(converter=_f32)
    diffuse: Float[Array, " N"] = eqx.field(converter=_f32)
    specular: Float[Array, " N"] = eqx.field(converter=_f32)
    to_world: Float[Array, "N 4 4"] = eqx.field(converter=_f32)
    shaping: Shaping


class DistantLights(eqx.Module):
    """Directional lights subtending a cone of `half_angle` around `direction`."""

    direction: Float[Array, "N 3"] = eqx.field(converter=_f32)
    half_angle: Float[Array, " N"] = eqx.field(converter=_f32)
    radiance: Float[Array, "N 3"] = eqx.field(converter=_f32)
    irradiance: Float[Array, "N 3"] = eqx.field(converter=_f32)
    diffuse: Float[Array, " N"] = eqx.field(converter=_f32)
    specular: Float[Array, " N"] = eqx.field(converter=_f32)


class DomeLights(eqx.Module):
    """The environment: `radiance · texture(direction)` from every direction (at most one)."""

    radiance: Float[Array, "N 3"] = eqx.field(converter=_f32)
    rotation: Float[Array, "N 3 3"] = eqx.field(converter=_f32)
    texture: Float[Array, "H W 3"] = eqx.field(converter=_f32)
    diffuse: Float[Array, " N"] = eqx.field(converter=_f32)
    specular: Float[Array, " N"] = eqx.field(converter=_f32)


class MeshLights(eqx.Module):
    """Triangles whose material emits (`emissiveColor`), as area lights."""

    triangle: Int[Array, " N"] = eqx.field(converter=_i32)
    radiance: Float[Array, "N 3"] = eqx.field(converter=_f32)
    area: Float[Array, " N"] = eqx.field(converter=_f32)
    normal: Float[Array, "N 3"] = eqx.field(converter=_f32)
    two_sided: Bool[Array, " N"] = eqx.field(converter=_bool)


class Lights(eqx.Module):
    """Every light table; an absent type has zero rows."""

    point: PointLights
    sphere: SphereLights
    rect: QuadLights
    disk: QuadLights
    cylinder: CylinderLights
    distant: DistantLights
    dome: DomeLights
    mesh: MeshLights

    def count(self, kind: str) -> int:
        """Rows of table `kind` (one of `LIGHT_TYPES`); every table's first field has one row
        per light."""
        return int(jax.tree.leaves(getattr(self, kind))[0].shape[0])

    @property
    def types(self) -> tuple[str, ...]:
        """The light types present, in `LIGHT_TYPES` order."""
        return tuple(kind for kind in LIGHT_TYPES if self.count(kind))


class Camera(eqx.Module):
    """A perspective camera, USD's conventions, world frame and metres.

    - `to_world (4, 4)`: camera-to-world, rigid (rotation and translation only); the camera
      looks along its local `-Z` with `+Y` up and `+X` to the right of the image.
    - `focal_length ()`, `aperture (2,)` (horizontal, vertical), `aperture_offset (2,)`:
      USD's film back, in metres (only their ratios matter for the rays).
    - `clip (2,)`: near and far clipping distances, metres, measured along the view axis.
    """

    to_world: Float[Array, "4 4"] = eqx.field(converter=_f32)
    focal_length: Float[Array, ""] = eqx.field(converter=_f32)
    aperture: Float[Array, 2] = eqx.field(converter=_f32)
    aperture_offset: Float[Array, 2] = eqx.field(converter=_f32)
    clip: Float[Array, 2] = eqx.field(converter=_f32)


@dataclasses.dataclass(frozen=True, eq=False)
class MaterialRecord:
    """One row of the material table.

    - `name`: the material prim's path, or `displayColor (r, g, b)` / `default` for the
      fallbacks.
    - `model`: the `brdf` model the JAX renderer shades with.
    - `source`: what it came from: `UsdPreviewSurface`, `mtlx:<node>` (a MaterialX shader,
      e.g. `mtlx:open_pbr_surface`), `brdf:<registry name>`, `displayColor` or `default`.
    - `emission`: emitted radiance `(3,)` W·sr⁻¹·m⁻² (UsdPreviewSurface `emissiveColor`, the
      MaterialX surfaces' emission).
    - `mitsuba`: the ground-truth Mitsuba BSDF as a `mi.load_dict` dictionary, or None (see
      `renderer.usd.materials` for how a stage carries it).
    - `inputs`: the surface shader's authored inputs and the material prim's custom
      attributes, as Python values (e.g. for mapping to the OpenGL lighting model).
    - `textures`: how textures drive its inputs (`renderer.textures.MaterialTextures`), or
      None.
    - `opengl`: the OpenGL mode's custom coefficients authored on the material
      (`{"opengl:kd": value, ...}`, read once by `renderer.usd.opengl`; they win over the
      mapping of `renderer.integrators.opengl_mapping`).
    """

    name: str
    model: AbstractBRDF
    source: str
    emission: np.ndarray
    mitsuba: Mapping[str, Any] | None = None
    inputs: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    textures: MaterialTextures | None = None
    opengl: Mapping[str, np.ndarray] = dataclasses.field(default_factory=dict)

    @property
    def texture_binding(self) -> MaterialTextures | None:
        """`textures` while the record holds the model they were read with; None once a
        fitted or other model replaces it (a model replaces the whole material)."""
        if self.textures is None or self.textures.model is not self.model:
            return None
        return self.textures

    @property
    def emissive(self) -> bool:
        """Whether the material emits (any channel of `emission` above 0)."""
        return bool(np.any(np.asarray(self.emission) > 0))


def model_signature(model: AbstractBRDF):
    """What a compiled kernel depends on in a model: its pytree structure (classes and static
    fields) and the shape and dtype of each array leaf. Models of one signature differ only
    in their parameter values."""
    leaves, treedef = jax.tree.flatten(model)
    return treedef, tuple((np.shape(x), str(getattr(x, "dtype", type(x).__name__)))
                          for x in leaves)


@dataclasses.dataclass(frozen=True)
class MaterialGroup:
    """One model signature of a `MaterialLayout`: a `template` model of that signature and
    the materials (rows of the material table) that may take a model of it."""

    template: AbstractBRDF
    members: tuple[int, ...]


@dataclasses.dataclass(frozen=True, eq=False)
class MaterialLayout:
    """The model signatures that a render kernel is compiled for (`model_signature`), and
    for each which materials may take it.

    A kernel evaluates every group of the layout on every shading point and keeps each
    point's own group's result, so it depends on the layout, never on which material holds
    which model: two model sets of one layout (a material swapped for a fitted candidate,
    other parameters, another seed) run the same compiled kernel. `MaterialLayout.of` takes
    the union over every assignment a comparison will render; `stack` builds the arrays of
    one assignment.
    """

    groups: tuple[MaterialGroup, ...]
    materials: int

    @classmethod
    def of(cls, assignments: Sequence[Sequence[AbstractBRDF]]) -> MaterialLayout:
        """The layout that serves every assignment (each a model per material, all of the
        same length), groups in order of first appearance."""
        assignments = [tuple(a) for a in assignments]
        sizes = {len(a) for a in assignments}
        if len(sizes) != 1:
            raise ValueError(f"assignments of different lengths {sorted(sizes)}")
        found: dict = {}
        for models in assignments:
            for index, model in enumerate(models):
                template, members = found.setdefault(model_signature(model), (model, set()))
                members.add(index)
        groups = tuple(MaterialGroup(template, tuple(sorted(members)))
                       for template, members in found.values())
        return cls(groups, sizes.pop())

    def stack(self, models: Sequence[AbstractBRDF]):
        """`(stacked, group_of, slot_of)` for one assignment: per group, a model whose array
        leaves have a leading axis over the group's members (a member holding another
        signature gets the template's values, never read); `group_of[m]`, `slot_of[m]`
        (int32 `(M,)`) say where material `m`'s model is. `ValueError` names a material
        whose model has a signature the layout lacks."""
        if len(models) != self.materials:
            raise ValueError(f"{len(models)} models for a layout of {self.materials} materials")
        signatures = [model_signature(g.template) for g in self.groups]
        group_of = np.zeros(self.materials, np.int32)
        slot_of = np.zeros(self.materials, np.int32)
        for index, model in enumerate(models):
            sig = model_signature(model)
            owner = next((g for g, s in enumerate(signatures)
                          if s == sig and index in self.groups[g].members), None)
            if owner is None:
                raise ValueError(f"material {index}: its model {type(model).__name__} is not in "
                                 "the layout the kernel was compiled for")
            group_of[index] = owner
            slot_of[index] = self.groups[owner].members.index(index)
        stacked = []
        for g, group in enumerate(self.groups):
            members = [models[m] if group_of[m] == g else group.template for m in group.members]
            stacked.append(jax.tree.map(lambda *leaves: jnp.stack(leaves), *members))
        return tuple(stacked), group_of, slot_of


@dataclasses.dataclass(frozen=True)
class StageInfo:
    """Where a scene came from: file, the time code read (None: each attribute's earliest
    sample), the stage's own up axis and unit, the camera used (None: the default framing
    camera), the name of the default light added to a stage without lights (None: the
    stage's own lights) and the sublayers, references and payloads USD could not load (one
    line each)."""

    path: str
    time: float | None
    up_axis: str
    meters_per_unit: float
    camera_path: str | None
    default_light: str | None = None
    unloaded: tuple[str, ...] = ()


@dataclasses.dataclass(frozen=True)
class Scene:
    """A loaded scene (see the module docstring for every array).

    - `geometry`, `lights`, `camera`: the jit-able array containers.
    - `materials`: the material table, indexed by `geometry.material`.
    - `prim_names`: prim paths, indexed by `geometry.prim`.
    - `light_names`: for each light type, the prim path of each row.
    - `light_opengl`: for each light type, the OpenGL mode's custom attributes of each row
      (`renderer.usd.opengl`; a type or row without them has none).
    - `info`: the stage's path, time, axis and unit.
    - `layout`: the model signatures the render kernels are compiled for
      (`MaterialLayout`; None: those of `materials`). A comparison sets the union of the
      ground truths and every candidate, so that swapping models never recompiles.
    - `textures`: the images and texture nodes the materials read
      (`renderer.textures.SceneTextures`), or None when no material is textured.
    - `proposal`: per material, the model that BRDF sampling draws directions from (each
      sample weighted by the material's own model over the proposal's pdf,
      `renderer.integrators.materials.MaterialDispatch.sample`), or None: each material's
      own model. A paired comparison sets the ground truths, so that the truth and a
      candidate draw the same directions; each must be in `layout`.
    """

    geometry: Geometry
    lights: Lights
    camera: Camera
    materials: tuple[MaterialRecord, ...]
    prim_names: tuple[str, ...]
    light_names: Mapping[str, tuple[str, ...]]
    info: StageInfo
    light_opengl: Mapping[str, tuple[Mapping[str, np.ndarray], ...]] = dataclasses.field(
        default_factory=dict)
    layout: MaterialLayout | None = None
    textures: SceneTextures | None = None
    proposal: tuple[AbstractBRDF, ...] | None = None

    @property
    def light_types(self) -> tuple[str, ...]:
        """Light types present (so a renderer compiles only those)."""
        return self.lights.types

    @property
    def model_classes(self) -> tuple[type, ...]:
        """The distinct `brdf` classes in the material table, lobes of sums included."""
        found: list[type] = []

        def visit(model):
            if type(model) not in found:
                found.append(type(model))
            for lobe in getattr(model, "lobes", ()):
                visit(lobe)

        for record in self.materials:
            visit(record.model)
        return tuple(found)

    def material_layout(self) -> MaterialLayout:
        """`layout`, or the layout of this scene's own models when it has none."""
        return self.layout or MaterialLayout.of([[r.model for r in self.materials]])

    @property
    def bounds(self) -> np.ndarray:
        """Axis-aligned bounds `(2, 3)` (min, max) of all triangles shown
        (`Geometry.bounds`); zeros when there are none."""
        return self.geometry.bounds()

    def summary(self) -> str:
        """One line: triangles, lights per type, materials."""
        lights = ", ".join(f"{self.lights.count(k)} {k}" for k in self.light_types) or "none"
        instances = self.geometry.instances
        shown = (f" ({instances.num_instances} instances showing "
                 f"{instances.triangles_shown()} triangles)" if instances is not None else "")
        return (
            f"{self.geometry.num_triangles} triangles{shown}, lights: {lights}, "
            f"{len(self.materials)} materials"
        )
