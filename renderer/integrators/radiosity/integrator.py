"""Radiosity's image: the solution looked up at each camera ray's first hit, flat or smooth.

- `"gouraud"` (the default): the radiance at each welded vertex is the area-weighted mean of
  the patches that share it (nodal averaging, `vertex_radiance`), and a hit point takes the
  linear interpolation of its patch's three vertex values, as the lecture shows: the patch
  grid's steps disappear. Vertices are welded only where position, side normal and material
  agree, so values never blend across a crease or a material edge.
- `"flat"`: the patch's own value (constant elements: the patches as they are solved).

Hits on the back of one-sided triangles, and on sides that neither reflect nor emit, are
black; a ray that meets an analytic emitter first sees its emission, and a ray that misses
sees the lights at infinity, as in mode `direct`.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from renderer import trace
from renderer.integrators.base import AbstractIntegrator, PixelSamples, Rays, with_lights_seen
from renderer.integrators.radiosity.patches import Patches, cell_corners, grid_point, sub_triangle
from renderer.lights import LightSet
from renderer.scene import Geometry, Scene
from renderer.trace.surface import surface_at

RADIOSITY_SHADINGS = ("gouraud", "flat")


def vertex_radiance(patches: Patches, radiance) -> np.ndarray:
    """Radiance `(V, 3)` at the welded vertices: the area-weighted mean of the patches that
    share each vertex (the classic nodal averaging)."""
    weights = np.repeat(patches.area.astype(np.float64), 3)
    vid = patches.vertex.reshape(-1)
    total = np.zeros((patches.vertex_position.shape[0], 3))
    np.add.at(total, vid, weights[:, None] * np.repeat(np.asarray(radiance, np.float64), 3, axis=0))
    weight = np.bincount(vid, weights=weights, minlength=total.shape[0])
    return (total / np.maximum(weight, 1e-30)[:, None]).astype(np.float32)


class RadiosityIntegrator(AbstractIntegrator):
    """Mode `radiosity`: the solution looked up at each camera ray's first hit (module
    docstring). The albedo AOV is the hit side's Lambertian reflectance; `warnings`
    (static) are the solution's."""

    tree: trace.BVH
    geometry: Geometry
    lights: LightSet
    side_of: Int[Array, "T 2"]
    side_n: Int[Array, " S"]
    side_patch: Int[Array, " S"]
    side_grid: Int[Array, " S"]
    grid_vertex: Int[Array, " G"]
    patch_radiance: Float[Array, "P 3"]
    patch_reflectance: Float[Array, "P 3"]
    vertex_radiance: Float[Array, "V 3"]
    shading: str = eqx.field(static=True)
    warnings: tuple[str, ...] = eqx.field(static=True, default=())

    @classmethod
    def from_solution(cls, scene: Scene, tree, patches: Patches, radiance, *,
                      shading: str = "gouraud",
                      warnings: tuple[str, ...] = ()) -> RadiosityIntegrator:
        """The integrator showing the patches' `radiance (P, 3)` with `shading`."""
        if shading not in RADIOSITY_SHADINGS:
            raise ValueError(f"radiosity shading must be one of {RADIOSITY_SHADINGS}, got {shading!r}")
        vertex = (vertex_radiance(patches, radiance) if shading == "gouraud"
                  else np.zeros((1, 3), np.float32))
        p = patches
        return cls(tree, scene.geometry, LightSet.from_scene(scene), *(jax.device_put(a) for a in (
            p.side_of, p.side_n, p.side_patch, p.side_grid, p.grid_vertex, radiance,
            p.reflectance, vertex)), shading, tuple(warnings))

    @property
    def kernel_kind(self) -> str:
        """`"lookup"`: the render kernel only looks the solution up (compiles faster so)."""
        return "lookup"

    def _lookup(self, surf):
        """Radiance and reflectance `(N, 3)` at the surfaces `surf`."""
        side = self.side_of[surf.triangle, jnp.where(surf.front, 0, 1)]
        valid = surf.hit & (side >= 0)
        side = jnp.maximum(side, 0)
        n = self.side_n[side]
        a = surf.bary[:, 1] * n.astype(surf.p.dtype)
        b = surf.bary[:, 2] * n.astype(surf.p.dtype)
        i = jnp.clip(jnp.floor(a).astype(jnp.int32), 0, n - 1)
        j = jnp.clip(jnp.floor(b).astype(jnp.int32), 0, n - 1 - i)
        fa, fb = a - i, b - j
        upper = ((fa + fb > 1.0) & (i + j < n - 1)).astype(jnp.int32)
        patch = self.side_patch[side] + sub_triangle(i, j, upper, n)
        if self.shading == "flat":
            value = self.patch_radiance[patch]
        else:
            # Barycentric weights of the cell's lower or upper sub-triangle corners.
            flip = (1 - 2 * upper).astype(fa.dtype)
            weights = (flip * (1.0 - fa - fb), upper + flip * fa, upper + flip * fb)
            value = 0.0
            for (p, q), w in zip(cell_corners(i, j, upper), weights, strict=True):
                vertex = self.grid_vertex[self.side_grid[side] + grid_point(p, q, n)]
                value = value + jnp.clip(w, 0.0, 1.0)[:, None] * self.vertex_radiance[vertex]
        mask = valid[:, None]
        return jnp.where(mask, value, 0.0), jnp.where(mask, self.patch_reflectance[patch], 0.0)

    def li(self, rays: Rays, key) -> PixelSamples:
        o, d = rays.origins, rays.directions
        hit = trace.intersect(self.tree, o, d, tmin=rays.tmin, tmax=rays.tmax)
        surf = surface_at(self.geometry, hit, o, d)
        radiance, albedo = self._lookup(surf)
        seen = PixelSamples(radiance, jnp.where(surf.hit, surf.t, 0.0),
                            jnp.where(surf.hit[:, None], surf.ns, 0.0), albedo)
        return with_lights_seen(self.lights, rays, surf.hit, seen)
