"""Rays that meet an emitter: the analytic emitter shapes (sphere, rect, disk, cylinder) as
occluders and as what a ray sees, and the densities with which light sampling would have
chosen the point a ray hits (for multiple importance sampling).

- `intersect` finds the closest emitter shape on each ray, `occluded` whether one blocks a
  segment (emitter shapes block rays from both sides);
- `emitted` is the radiance the hit emitter sends back towards the ray's origin: rect and
  disk lights emit on their front (`normal`) side only, spheres and cylinders outwards;
- `hit_pdf` and `mesh_pdf` are the solid-angle densities, selection included, with which
  `renderer.lights.sample` yields the point hit on a shape or on an emissive triangle
  (emissive triangles are ordinary geometry, which the BVH finds).

Every table's rows are tested at once: `(..., N)` tensors, for the few rows a table has.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jaxtyping import Array, Float, Int

from brdf import frame
from renderer.lights import solid_angle as sa
from renderer.lights.lightset import SHAPE_KINDS, LightSet
from renderer.lights.shaping import shaped_radiance


class EmitterHit(NamedTuple):
    """The closest analytic emitter on a ray: `t` (`inf` on a miss), `kind` (index into
    `SHAPE_KINDS`, -1 on a miss), `row` of that table, the `point` and the outward unit
    `normal` there (the plane normal for rect and disk)."""

    t: Float[Array, ...]
    kind: Int[Array, ...]
    row: Int[Array, ...]
    point: Float[Array, "... 3"]
    normal: Float[Array, "... 3"]


def _nearest_root(center_t, half_width, tmin, tmax):
    """The smaller of `center_t ∓ half_width` inside `(tmin, tmax)` (`inf` if neither is)."""
    near, far = center_t - half_width, center_t + half_width
    ok_near = (near > tmin[..., None]) & (near < tmax[..., None])
    ok_far = (far > tmin[..., None]) & (far < tmax[..., None])
    return jnp.where(ok_near, near, jnp.where(ok_far, far, jnp.inf)), ok_near, ok_far, near, far


def _hit_sphere(lights, o, d, tmin, tmax):
    """Closest `t` in `(tmin, tmax)` of rays with every sphere row: `(..., N)`.

    The discriminant is `r² - |f|²` with `f` the offset of the ray's closest approach from
    the centre (Haines et al., "Precision improvements for ray/sphere intersection", Ray
    Tracing Gems 2019), which keeps float32 accurate for small spheres seen from afar."""
    t = lights.tables.sphere
    oc = o[..., None, :] - t.center
    b = frame.dot(oc, d[..., None, :])
    f = oc - b[..., None] * d[..., None, :]
    disc = t.radius**2 - frame.dot(f, f)
    best = _nearest_root(-b, frame.safe_sqrt(disc), tmin, tmax)[0]
    return jnp.where(disc >= 0, best, jnp.inf)


def _hit_quad(kind):
    def hit(lights, o, d, tmin, tmax):
        t = getattr(lights.tables, kind)
        denom = frame.dot(d[..., None, :], t.normal)
        dist = sa.safe_div(frame.dot(t.center - o[..., None, :], t.normal), denom)
        q = o[..., None, :] + dist[..., None] * d[..., None, :]
        rel = q - t.center
        dual = lights.quad_dual[kind]
        a, b = frame.dot(rel, dual[:, 0]), frame.dot(rel, dual[:, 1])
        inside = (jnp.abs(a) <= 1) & (jnp.abs(b) <= 1) if kind == "rect" else a * a + b * b <= 1
        ok = inside & (denom != 0) & (dist > tmin[..., None]) & (dist < tmax[..., None])
        return jnp.where(ok, dist, jnp.inf)

    return hit


def _hit_cylinder(lights, o, d, tmin, tmax):
    """Closest `t` with the open cylinders' sides: `(..., N)` (the closest-approach form of
    the discriminant, as `_hit_sphere`, in the plane across the axis)."""
    dot = frame.dot
    t = lights.tables.cylinder
    half = t.half_axis
    length = jnp.sqrt(jnp.maximum(dot(half, half), frame.TINY))
    w = half / length[:, None]
    oc = o[..., None, :] - t.center
    dn = d[..., None, :]
    o_perp = oc - dot(oc, w)[..., None] * w
    d_perp = dn - dot(dn, w)[..., None] * w
    a = dot(d_perp, d_perp)
    center_t = sa.safe_div(-dot(o_perp, d_perp), a)
    f = o_perp + center_t[..., None] * d_perp
    disc = t.radius**2 - dot(f, f)
    half_width = frame.safe_sqrt(sa.safe_div(disc, a))
    _, ok_near, ok_far, near, far = _nearest_root(center_t, half_width, tmin, tmax)
    axial_near = jnp.abs(dot(oc, w) + near * dot(dn, w)) <= length
    axial_far = jnp.abs(dot(oc, w) + far * dot(dn, w)) <= length
    best = jnp.where(ok_near & axial_near, near, jnp.where(ok_far & axial_far, far, jnp.inf))
    return jnp.where((disc >= 0) & (a > 0), best, jnp.inf)


_HITTERS = {
    "sphere": _hit_sphere,
    "rect": _hit_quad("rect"),
    "disk": _hit_quad("disk"),
    "cylinder": _hit_cylinder,
}


def _shape_normal(lights, kind, row, point):
    t = getattr(lights.tables, kind)
    if kind == "sphere":
        return frame.normalize(point - t.center[row])
    if kind == "cylinder":
        w, _, _, _ = sa.cylinder_frame(t, row)
        rel = point - t.center[row]
        return frame.normalize(rel - frame.dot(rel, w)[..., None] * w)
    return jnp.broadcast_to(t.normal[row], point.shape)


def intersect(lights: LightSet, o, d, tmin, tmax) -> EmitterHit:
    """The closest analytic emitter (`SHAPE_KINDS`) on each ray with `t` in `(tmin, tmax)`.

    **Arguments:** rays `o`, `d` `(..., 3)` (unit `d`), limits `tmin`, `tmax` `(...)`.

    **Returns:** an `EmitterHit` with the batch shape (all-miss when the scene has no
    emitter shapes).
    """
    shape = o.shape[:-1]
    tmin = jnp.broadcast_to(tmin, shape)
    tmax = jnp.broadcast_to(tmax, shape)
    best_t = jnp.full(shape, jnp.inf, o.dtype)
    best_kind = jnp.full(shape, -1, jnp.int32)
    best_row = jnp.zeros(shape, jnp.int32)
    for kind in lights.shape_kinds:
        ts = _HITTERS[kind](lights, o, d, tmin, tmax)
        row = jnp.argmin(ts, axis=-1).astype(jnp.int32)
        t = jnp.min(ts, axis=-1)
        closer = t < best_t
        best_t = jnp.where(closer, t, best_t)
        best_kind = jnp.where(closer, SHAPE_KINDS.index(kind), best_kind)
        best_row = jnp.where(closer, row, best_row)
    point = o + jnp.where(jnp.isfinite(best_t), best_t, 0.0)[..., None] * d
    normal = jnp.zeros_like(point)
    for kind in lights.shape_kinds:
        n = _shape_normal(lights, kind, best_row, point)
        normal = jnp.where((best_kind == SHAPE_KINDS.index(kind))[..., None], n, normal)
    return EmitterHit(best_t, best_kind, best_row, point, normal)


def occluded(lights: LightSet, o, d, tmax):
    """Whether an emitter shape blocks each segment `o + t d`, `t` in `(0, tmax)`."""
    if not lights.shape_kinds:
        return jnp.zeros(o.shape[:-1], bool)
    return jnp.isfinite(intersect(lights, o, d, 0.0, tmax).t)


def emitted(lights: LightSet, hit: EmitterHit, d):
    """Radiance `(..., 3)` that the emitter `hit` sends back along the ray direction `d`
    (towards the ray's origin), shaping included; 0 on a miss and on the back of rect and
    disk lights."""
    out = jnp.zeros(hit.point.shape, hit.point.dtype)
    for kind in lights.shape_kinds:
        t = getattr(lights.tables, kind)
        radiance = shaped_radiance(t, hit.row, -d, hit.normal)
        front = frame.dot(hit.normal, d) < 0
        out = jnp.where(((hit.kind == SHAPE_KINDS.index(kind)) & front)[..., None], radiance, out)
    return out


def hit_pdf(lights: LightSet, hit: EmitterHit, p):
    """The density (per steradian, selection included) with which `sample` from `p` yields
    the point of `hit` (0 on a miss): the light-sampling pdf for MIS weights."""
    out = jnp.zeros(hit.t.shape, hit.point.dtype)
    for kind in lights.shape_kinds:
        t = getattr(lights.tables, kind)
        if kind == "sphere":
            _, _, omc, outside = sa.sphere_cone(t.center[hit.row], t.radius[hit.row], p)
            pdf = jnp.where(outside, sa.cone_pdf(omc), 0.0)
        else:
            wi, dist = sa.toward(p, hit.point)
            pdf = sa.area_pdf_to_solid_angle(1.0 / t.area[hit.row], dist,
                                          frame.dot(hit.normal, wi))
            if kind == "rect":
                view = sa.rect_view(t, hit.row, p)
                pdf = jnp.where(view.spherical, 1.0 / view.omega, pdf)
        pdf = pdf * lights.pmf[kind][hit.row]
        out = jnp.where(hit.kind == SHAPE_KINDS.index(kind), pdf, out)
    return out


def mesh_pdf(lights: LightSet, triangle, p, point):
    """The density (per steradian, selection included) with which `sample(..., "mesh", p)`
    yields `point` on scene triangle `triangle` (0 if that triangle does not emit)."""
    row = lights.mesh_row_of_triangle[triangle]
    safe = jnp.maximum(row, 0)
    t = lights.tables.mesh
    wi, dist = sa.toward(p, point)
    pdf = sa.area_pdf_to_solid_angle(1.0 / t.area[safe], dist, frame.dot(t.normal[safe], wi))
    return jnp.where(row >= 0, pdf * lights.pmf["mesh"][safe], 0.0)
