"""Radiosity's elements: the Lambertian part of each material, and the scene's triangle sides
split into patches on a regular barycentric grid.

Every side of a triangle that reflects or emits is a surface: the front side (where its
geometric normal points) of every triangle, and the back side of double-sided ones (the back
of a one-sided triangle reflects and emits nothing, as the BRDFs below their horizon and
`renderer.integrators.direct`'s emission). A side that neither reflects (Lambertian albedo 0,
e.g. a metal) nor emits gets no patches: it only blocks light. Each side is split into `n²`
congruent sub-triangles, `n = ceil(longest edge / max_edge)`; the default `max_edge` is the
one that keeps the patch count within `DEFAULT_PATCH_BUDGET`.

**Grid numbering** (`grid_point`, `cell_corners`, `sub_triangle`: the one definition that the
patch table and the renderer's lookup share). Grid point `(a, b)` of a side (weights `a / n`
and `b / n` of the triangle's corners 1 and 2, `a + b <= n`) is number
`a (n + 1) - a (a - 1) / 2 + b`. Cell `(a, b)` holds a lower sub-triangle, corners
`(a, b), (a + 1, b), (a, b + 1)`, and, where `a + b < n - 1`, an upper one, corners
`(a + 1, b + 1), (a, b + 1), (a + 1, b)`; the sub-triangles of grid row `a` are numbered from
`2 a n - a²`: first the `n - a` lower ones, then the `n - a - 1` upper ones.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import numpy as np

from brdf import Lambertian, Sum
from renderer.scene import Scene

DEFAULT_PATCH_BUDGET = 2048
"""Patches of the default subdivision (`default_max_edge`)."""


# ---------------------------------------------------------------------------------------
# Materials
# ---------------------------------------------------------------------------------------


def diffuse_albedo(model) -> tuple[np.ndarray, bool]:
    """The Lambertian albedo of a `brdf` model: its own for a `Lambertian`, the sum over the
    Lambertian lobes of a `Sum`, 0 for anything else.

    **Returns:** `(albedo (3,) float32, dropped)`, `dropped` True when the model has lobes
    that are not Lambertian.
    """
    lobes = model.lobes if isinstance(model, Sum) else (model,)
    albedo = np.zeros(3, dtype=np.float32)
    dropped = False
    for lobe in lobes:
        if isinstance(lobe, Lambertian):
            albedo = albedo + np.broadcast_to(np.asarray(lobe.albedo, np.float32), (3,))
        else:
            dropped = True
    return albedo, dropped


def diffuse_scene(scene: Scene) -> tuple[Scene, tuple[str, ...]]:
    """`scene` with every material replaced by `Lambertian(diffuse_albedo(model))` (its
    `mitsuba:` ground truth dropped, so that Mitsuba renders the same diffuse scene).

    **Returns:** `(scene, warnings)`; one warning names the materials that lost lobes, one
    those whose textures are replaced by their mean (a patch has one reflectance).
    """
    records, changed = [], []
    textured = [r.name for r in scene.materials if r.texture_binding is not None]
    for record in scene.materials:
        albedo, dropped = diffuse_albedo(record.model)
        if dropped or record.mitsuba is not None:
            changed.append(record.name)
        records.append(dataclasses.replace(record, model=Lambertian(albedo), mitsuba=None))
    warnings = ()
    if changed:
        warnings = ("radiosity: only the Lambertian lobes are used: " + ", ".join(changed),)
    if textured:
        warnings += ("radiosity: textures are not evaluated per point (cut-outs are opaque); "
                     "each textured input takes its texture's mean: " + ", ".join(textured),)
    return dataclasses.replace(scene, materials=tuple(records)), warnings


# ---------------------------------------------------------------------------------------
# Grid numbering (module docstring): NumPy and JAX integer arrays alike
# ---------------------------------------------------------------------------------------


def grid_point(a, b, n):
    """Number of grid point `(a, b)` of a side of resolution `n`."""
    return a * (n + 1) - a * (a - 1) // 2 + b


def cell_corners(a, b, upper):
    """Grid coordinates `((a0, b0), (a1, b1), (a2, b2))` of the corners of the lower
    (`upper` 0) or upper (`upper` 1) sub-triangle of cell `(a, b)`, in the table's order."""
    return ((a + upper, b + upper), (a + 1 - upper, b + upper), (a + upper, b + 1 - upper))


def sub_triangle(a, b, upper, n):
    """Number, within its side, of the lower or upper (`upper` 0 or 1) sub-triangle of cell
    `(a, b)` of a side of resolution `n`."""
    return 2 * a * n - a * a + b + upper * (n - a)


def _grid_template(n: int):
    """Grid points `(G, 2)` and sub-triangles `(n², 3)` (grid point numbers) of one side."""
    a, b = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
    keep = a + b <= n
    grid = np.stack([a[keep], b[keep]], axis=1)
    cells = [(row, col, upper) for row in range(n) for upper in (0, 1)
             for col in range(n - row - upper)]
    row, col, upper = (np.array(x, dtype=np.int64).reshape(-1) for x in zip(*cells, strict=True))
    tris = np.empty((n * n, 3), np.int64)
    number = sub_triangle(row, col, upper, n)
    for k, (p, q) in enumerate(cell_corners(row, col, upper)):
        tris[number, k] = grid_point(p, q, n)
    return grid, tris


# ---------------------------------------------------------------------------------------
# Patches
# ---------------------------------------------------------------------------------------


class Patches(NamedTuple):
    """The patch table (NumPy, float32 / int32): `P` patches on `S` triangle sides, `V`
    welded corners.

    - `corners (P, 3, 3)`: sub-triangle corners; `normal (P, 3)`: unit normal of its side;
      `area (P,)`: m².
    - `reflectance (P, 3)`, `emission (P, 3)`: Lambertian albedo and emitted radiance.
    - `vertex (P, 3)`: each corner's welded vertex; `vertex_position (V, 3)`: its position.
    - `side_of (T, 2)`: each triangle's front and back side, `-1` where a side has no patches.
    - `side_n (S,)`: grid resolution `n` of each side; `side_patch (S,)`, `side_grid (S,)`:
      number of its first patch and of its first grid point; `grid_vertex (G,)`: the welded
      vertex of each grid point (numbering: module docstring).
    """

    corners: np.ndarray
    normal: np.ndarray
    area: np.ndarray
    reflectance: np.ndarray
    emission: np.ndarray
    vertex: np.ndarray
    vertex_position: np.ndarray
    side_of: np.ndarray
    side_n: np.ndarray
    side_patch: np.ndarray
    side_grid: np.ndarray
    grid_vertex: np.ndarray

    @property
    def count(self) -> int:
        return int(self.area.shape[0])

    @property
    def scale(self) -> float:
        """The diagonal of the patches' bounding box, metres (1 without patches)."""
        if not self.count:
            return 1.0
        return float(np.linalg.norm(np.ptp(self.corners.reshape(-1, 3), axis=0))) or 1.0


def _sides(scene: Scene):
    """Per triangle side that reflects or emits: triangle, back flag, unit normal,
    reflectance, emission, material; and all the triangles' corners (float64)."""
    g = scene.geometry
    tri = np.asarray(g.vertices, dtype=np.float64).reshape(-1, 3, 3)
    if not len(tri):
        none = np.zeros((0, 3))
        return tri, np.zeros(0, np.int64), np.zeros(0, bool), none, none, none, np.zeros(0, np.int64)
    material = np.asarray(g.material)
    albedo = np.stack([diffuse_albedo(r.model)[0] for r in scene.materials])[material]
    emission = np.stack([np.asarray(r.emission, np.float64) for r in scene.materials])[material]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(normal, axis=1)
    ok = (length > 0) & ((albedo.max(axis=1) > 0) | (emission.max(axis=1) > 0))
    normal = normal / np.where(length > 0, length, 1.0)[:, None]
    has_back = ok & np.asarray(g.double_sided)
    tri_ids = np.concatenate([np.flatnonzero(ok), np.flatnonzero(has_back)])
    back = np.concatenate([np.zeros(ok.sum(), bool), np.ones(has_back.sum(), bool)])
    side_normal = np.where(back[:, None], -normal[tri_ids], normal[tri_ids])
    return tri, tri_ids, back, side_normal, albedo[tri_ids], emission[tri_ids], material[tri_ids]


def _weld(points, normals, material, scale):
    """Welded vertex of each point (same position, normal and material), and the count."""
    key = np.concatenate(
        [np.round(points / (1e-5 * scale)), np.round(normals * 1e3), material[:, None]], axis=1
    ).astype(np.int64)
    _, first, index = np.unique(key, axis=0, return_index=True, return_inverse=True)
    return index.reshape(-1), first


def _side_resolution(tri: np.ndarray, max_edge: float) -> np.ndarray:
    """Grid resolution `n = ceil(longest edge / max_edge)` (at least 1) of each triangle."""
    edges = np.linalg.norm(tri[:, [1, 2, 0]] - tri, axis=2).max(axis=1)
    return np.maximum(np.ceil(edges / max_edge), 1).astype(np.int64)


def patch_count(scene: Scene, max_edge: float | None = None) -> int:
    """The number of patches `make_patches(scene, max_edge)` makes, computed without building
    them (the form factors need `P²` floats, so `renderer.rendering` refuses a `max_edge`
    whose patches cannot fit); `max_edge` None: `default_max_edge`."""
    if max_edge is None:
        max_edge = default_max_edge(scene)
    tri, tri_ids = _sides(scene)[:2]
    return int((_side_resolution(tri[tri_ids], max_edge) ** 2).sum())


def default_max_edge(scene: Scene, budget: int = DEFAULT_PATCH_BUDGET) -> float:
    """The shortest longest-patch-edge (metres, to 1 %) whose patches number at most `budget`,
    or the longest edge of any side (one patch per side) when the sides alone exceed it."""
    tri, tri_ids = _sides(scene)[:2]
    tri = tri[tri_ids]
    if not len(tri):
        return 1.0
    hi = float(np.linalg.norm(tri[:, [1, 2, 0]] - tri, axis=2).max())
    lo = hi / max(np.sqrt(budget), 1.0) / 4.0
    while (_side_resolution(tri, lo) ** 2).sum() <= budget and lo < hi:
        lo *= 2.0
    while hi > 1.01 * lo:
        mid = np.sqrt(lo * hi)
        if (_side_resolution(tri, mid) ** 2).sum() <= budget:
            hi = mid
        else:
            lo = mid
    return hi


def make_patches(scene: Scene, max_edge: float) -> Patches:
    """Split the scene's reflecting and emitting triangle sides into patches (module
    docstring); `max_edge` is the longest patch edge, in metres."""
    if not max_edge > 0:
        raise ValueError(f"max_edge must be positive, got {max_edge!r}")
    tri, tri_ids, back, side_normal, side_rho, side_emit, side_mat = _sides(scene)
    side_of = np.full((tri.shape[0], 2), -1, dtype=np.int64)
    side_of[tri_ids, back.astype(int)] = np.arange(tri_ids.size)
    n_side = _side_resolution(tri, max_edge)[tri_ids]
    counts, grid_counts = n_side**2, (n_side + 1) * (n_side + 2) // 2
    side_patch = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    side_grid = np.concatenate([[0], np.cumsum(grid_counts)[:-1]]).astype(np.int64)
    grid_side = np.repeat(np.arange(tri_ids.size), grid_counts)
    grid_pos = np.zeros((int(grid_counts.sum()), 3))
    local = np.zeros((int(counts.sum()), 3), dtype=np.int64)
    for n in np.unique(n_side):
        sides = np.flatnonzero(n_side == n)
        grid, tris = _grid_template(int(n))
        v = tri[tri_ids[sides]]
        w1, w2 = (grid[:, 0] / n)[None, :, None], (grid[:, 1] / n)[None, :, None]
        pts = v[:, None, 0] + w1 * (v[:, None, 1] - v[:, None, 0]) + w2 * (v[:, None, 2] - v[:, None, 0])
        grid_pos[side_grid[sides][:, None] + np.arange(grid.shape[0])[None, :]] = pts
        local[side_patch[sides][:, None] + np.arange(tris.shape[0])[None, :]] = (
            side_grid[sides][:, None, None] + tris[None]
        )
    scale = max(float(np.linalg.norm(np.ptp(tri.reshape(-1, 3), axis=0))), 1e-12)
    grid_vertex, first = _weld(grid_pos, side_normal[grid_side], side_mat[grid_side], scale)
    owner = np.repeat(np.arange(tri_ids.size), counts)
    corners = grid_pos[local]
    area = 0.5 * np.linalg.norm(
        np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=1
    )
    f32 = np.float32
    return Patches(
        corners=corners.astype(f32),
        normal=side_normal[owner].astype(f32),
        area=area.astype(f32),
        reflectance=side_rho[owner].astype(f32),
        emission=side_emit[owner].astype(f32),
        vertex=grid_vertex[local].astype(np.int32),
        vertex_position=grid_pos[first].astype(f32),
        side_of=side_of.astype(np.int32),
        side_n=n_side.astype(np.int32),
        side_patch=side_patch.astype(np.int32),
        side_grid=side_grid.astype(np.int32),
        grid_vertex=grid_vertex.astype(np.int32),
    )


# ---------------------------------------------------------------------------------------
# Light polygons
# ---------------------------------------------------------------------------------------


class LightPolygons(NamedTuple):
    """Emitters that shoot like patches but are not scene triangles (NumPy float32): `E`
    triangles with `corners (E, 3, 3)`, the unit `normal (E, 3)` of their emitting side,
    `area (E,)` and emitted radiance `emission (E, 3)`; `kinds`: the light types they stand
    for (their tables need no first shot)."""

    corners: np.ndarray
    normal: np.ndarray
    area: np.ndarray
    emission: np.ndarray
    kinds: tuple[str, ...]

    @classmethod
    def none(cls) -> LightPolygons:
        z = np.zeros
        return cls(z((0, 3, 3), np.float32), z((0, 3), np.float32), z(0, np.float32),
                   z((0, 3), np.float32), ())


def light_polygons(scene: Scene, max_edge: float) -> LightPolygons:
    """The `RectLight`s as light polygons, each split into a grid of cells of at most
    `max_edge` a side, two triangles each, when no rect light is shaped (a cone narrower
    than the hemisphere, or a focus: the closed form assumes uniform radiance); else none
    (the first shot samples them)."""
    rect = scene.lights.rect
    if not scene.lights.count("rect"):
        return LightPolygons.none()
    s = rect.shaping
    cone = (1.0 - np.asarray(s.cone_softness)) * np.asarray(s.cone_angle)
    if np.any(cone < np.pi / 2) or np.any(np.asarray(s.focus) > 0):
        return LightPolygons.none()
    tris, normals, emission = [], [], []
    for c, hu, hv, n, radiance in zip(*(np.asarray(a, np.float64) for a in (
            rect.center, rect.half_u, rect.half_v, rect.normal, rect.radiance)), strict=True):
        nu = max(int(np.ceil(2 * np.linalg.norm(hu) / max_edge)), 1)
        nv = max(int(np.ceil(2 * np.linalg.norm(hv) / max_edge)), 1)
        a, b = np.meshgrid(np.linspace(-1, 1, nu + 1), np.linspace(-1, 1, nv + 1), indexing="ij")
        grid = c + a[..., None] * hu + b[..., None] * hv
        p00, p10, p11, p01 = grid[:-1, :-1], grid[1:, :-1], grid[1:, 1:], grid[:-1, 1:]
        quads = np.concatenate([np.stack([p00, p10, p11], -2), np.stack([p00, p11, p01], -2)])
        tris.append(quads.reshape(-1, 3, 3))
        normals.append(np.broadcast_to(n, (tris[-1].shape[0], 3)))
        emission.append(np.broadcast_to(radiance, (tris[-1].shape[0], 3)))
    corners = np.concatenate(tris)
    area = 0.5 * np.linalg.norm(np.cross(corners[:, 1] - corners[:, 0],
                                         corners[:, 2] - corners[:, 0]), axis=1)
    f32 = np.float32
    return LightPolygons(corners.astype(f32), np.concatenate(normals).astype(f32),
                         area.astype(f32), np.concatenate(emission).astype(f32), ("rect",))
