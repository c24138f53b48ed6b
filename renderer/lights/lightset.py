"""The scene's light tables with what sampling needs, computed once per scene (NumPy) and
carried into `jit` as one `LightSet`.

**Selecting a light within a table.** Every table is sampled once per call of
`renderer.lights.sample`: one row is drawn with probability proportional to its power
(luminance-weighted, `pmf`; uniform when every row's power is 0), then a point on it. The
returned density includes that selection probability, so summing the estimates of every
table present (`kinds`) estimates the light of the whole scene, and a BRDF-sampled hit on a
row of table `k` is weighed against `pmf[k][row] · pdf(point)` of that table alone.
"""

from __future__ import annotations

import equinox as eqx
import jax
import numpy as np
from jaxtyping import Array, Float, Int

from common.colour import LUMINANCE
from renderer.scene import Lights, Scene

SHAPE_KINDS = ("sphere", "rect", "disk", "cylinder")
"""Light types with an analytic emitting shape that rays can hit (order = `EmitterHit.kind`)."""


class LightSet(eqx.Module):
    """The scene's light tables with what sampling needs, ready for `jit`.

    - `tables`: the scene's `Lights`.
    - `pmf`, `cdf`: per present type, the selection probability of each row and its running
      sum (power-proportional; uniform when every row's power is 0).
    - `quad_dual`: per planar type (`rect`, `disk`), `(N, 2, 3)` vectors `(du, dv)` with
      `du · half_u = dv · half_v = 1` and `du · half_v = dv · half_u = 0`, so that a point `q`
      of the plane has coordinates `((q - c) · du, (q - c) · dv)`.
    - `mesh_vertices (N, 3, 3)`: the emissive triangles' corners.
    - `mesh_row_of_triangle (T,)`: row of `tables.mesh` of each scene triangle, -1 if it does
      not emit.
    - `kinds` (static): the light types present, in `LIGHT_TYPES` order (empty for a scene
      without lights).
    """

    tables: Lights
    pmf: dict
    cdf: dict
    quad_dual: dict
    mesh_vertices: Float[Array, "N 3 3"]
    mesh_row_of_triangle: Int[Array, " T"]
    kinds: tuple[str, ...] = eqx.field(static=True)

    @classmethod
    def from_scene(cls, scene: Scene) -> LightSet:
        """Precompute the selection distributions and shape data of `scene`'s lights."""
        tables = scene.lights
        kinds = tables.types
        pmf, cdf, dual = {}, {}, {}
        for kind in kinds:
            p = _power(tables, kind)
            p = np.ones_like(p) if not np.any(p > 0) else p
            p = p / p.sum()
            pmf[kind] = jax.device_put(p.astype(np.float32))
            c = np.cumsum(p)
            c[-1] = 1.0
            cdf[kind] = jax.device_put(c.astype(np.float32))
            if kind in ("rect", "disk"):
                dual[kind] = jax.device_put(
                    np.asarray(_dual_basis(getattr(tables, kind)), np.float32))
        rows = np.asarray(tables.mesh.triangle)
        row_of = np.full(scene.geometry.num_triangles, -1, np.int32)
        row_of[rows] = np.arange(len(rows), dtype=np.int32)
        return cls(
            tables=tables,
            pmf=pmf,
            cdf=cdf,
            quad_dual=dual,
            mesh_vertices=jax.device_put(np.asarray(scene.geometry.vertices)[rows]),
            mesh_row_of_triangle=jax.device_put(row_of),
            kinds=kinds,
        )

    @property
    def shape_kinds(self) -> tuple[str, ...]:
        """The analytic emitter types present (a subset of `SHAPE_KINDS`)."""
        return tuple(k for k in SHAPE_KINDS if k in self.kinds)

    @property
    def environment_kinds(self) -> tuple[str, ...]:
        """The types seen by rays that leave the scene: `distant` and `dome`, if present."""
        return tuple(k for k in ("distant", "dome") if k in self.kinds)


def _power(tables: Lights, kind: str) -> np.ndarray:
    """A power estimate per row (luminance-weighted), for row selection only."""
    t = getattr(tables, kind)
    if kind == "point":
        return 4.0 * np.pi * np.asarray(t.intensity) @ LUMINANCE
    if kind == "distant":
        return np.asarray(t.irradiance) @ LUMINANCE
    if kind == "dome":
        return np.asarray(t.radiance) @ LUMINANCE
    area = np.asarray(t.area, dtype=np.float64)
    if kind == "mesh":
        area = area * np.where(np.asarray(t.two_sided), 2.0, 1.0)
    return np.pi * area * (np.asarray(t.radiance) @ LUMINANCE)


def _dual_basis(quads) -> np.ndarray:
    """`(N, 2, 3)` dual vectors of `(half_u, half_v)` within their plane."""
    u = np.asarray(quads.half_u, dtype=np.float64)
    v = np.asarray(quads.half_v, dtype=np.float64)
    uu, uv, vv = (u * u).sum(-1), (u * v).sum(-1), (v * v).sum(-1)
    det = uu * vv - uv * uv
    det = np.where(np.abs(det) > 1e-30, det, 1.0)
    du = (vv[:, None] * u - uv[:, None] * v) / det[:, None]
    dv = (uu[:, None] * v - uv[:, None] * u) / det[:, None]
    return np.stack([du, dv], axis=1)
