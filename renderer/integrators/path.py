"""Mode `path`: unidirectional path tracing with next-event estimation and MIS.

The estimator is Mitsuba 3's `path` integrator, on our scene arrays, BRDFs and lights:

- **Depth** (Mitsuba's `max_depth`): a path of depth `k` has `k` segments; `max_depth = 1`
  shows the emitters seen directly, `2` adds direct lighting, `-1` is unbounded (Russian
  roulette ends every path). Iteration `k = 0, 1, ...` of the bounce loop intersects the
  rays of segment `k + 1`, adds the emission they find, and, while `k + 1 < max_depth`,
  samples the lights (a segment `k + 2` ending on a light) and the BRDF (the next ray).
- **Emission found by a ray**: analytic emitters (`renderer.lights.intersect`, closer than
  the first triangle) end the path; emissive triangles (their material's emission, towards
  the front or both sides when `doubleSided`) and the lights at infinity on a miss
  (`renderer.lights.environment`) are weighted by MIS against light sampling; camera rays
  count in full, or not at all with `hide_emitters` (Mitsuba's option of that name).
- **Next-event estimation** (`renderer.integrators.direct.estimate_direct` with `mis=True`): one sample
  of every light type present (`renderer.lights.sample`; the dome cosine-weighted about the
  shading normal), shadow rays of all types in one BVH traversal, each weighted by the
  **power heuristic** `p_l² / (p_l² + p_b²)` against the BRDF's density `p_b` of the same
  direction (delta lights: weight 1); a BRDF-sampled ray that hits a light of type `k` is
  weighted `p_b² / (p_b² + p_k²)` with `p_k` that type's density (`hit_pdf`, `mesh_pdf`,
  `environment_pdf` with the previous vertex's shading normal): each light type's integrand
  gets its two strategies (Veach 1997, ch. 9).
- **BRDF sampling** by each material's own `sample` (`renderer.integrators.materials`); the
  throughput is multiplied by `f cos θi / pdf`.
- **Russian roulette** from depth `rr_depth` on (default 5, Mitsuba's): after the bounce of
  iteration `k` with `k + 1 >= rr_depth`, a path survives with probability
  `q = min(max_rgb(throughput), 0.95)` and is divided by `q`.
- **Derivatives in the material parameters** (`renderer.inverse`, forward mode): sampling
  is detached (`renderer.integrators.materials`: BRDF-sampled directions and their densities
  carry no derivative), and so are the MIS weights (`estimate_direct`; the emission weights
  use the detached density of the previous vertex) and the survival probability `q` of
  Russian roulette: each is a function of the parameters only through choices of how to
  sample, and an estimator stays unbiased for the derivative when they are held at their
  current values. Differentiating `1 / q` instead would add `-∂q / q` to a surviving path's
  derivative, which has no counterpart in the expected image.

**Wavefront with path regeneration.** Each iteration of the bounce loop runs one stage at
a time over `lanes` paths in flight: one closest-hit query for all their rays, shading and
light sampling, one any-hit query for all their shadow rays, BRDF sampling. Each iteration
adds the radiance it found to the lanes' camera rays in the output (a scatter-add; first
hits also set the AOVs), and a lane whose path ends takes the next camera ray of the batch,
so that iterations are not spent on finished paths while the longest path of the batch
(Russian roulette makes that dozens of bounces) is still going: a megakernel (`vmap` of a
whole path) runs every nested loop until its slowest lane is done, and a lock-step wavefront
spends the roulette tail on finished paths. The lane count is where each stage's per-lane
arrays stay in the cores' caches (`default_lanes`). Each stage of `_bounce` is a named scope,
so that a profile attributes its kernels. The measurements behind these choices, and the
speed against Mitsuba, are in `docs/benchmarks.md` (`bench_path.py`).

**Random numbers.** A vertex's numbers (BRDF sample, roulette, three per light type) are
`renderer.trace.rng.vertex_uniform(key, camera sample, depth)`: two renders with one key
use the same numbers at every vertex of every path, whichever lane traces it (common random
numbers, which paired comparisons of materials rely on).

**Conventions.** World frame and units of `renderer.scene`; `renderer.trace.surface` gives the
local shading frame (normal `+z`, `wi` towards the light, `wo` towards the viewer) and
spawns rays. The image loop, chunking and pixel filter (box, Mitsuba's `box` rfilter) are
`renderer.rendering`'s; only the BRDF model structures and light types of the scene are traced.

```python
from renderer.integrators.path import PathIntegrator
integrator = PathIntegrator.from_scene(scene, tree, max_depth=8)
samples = integrator.li(rays, key)        # PixelSamples per camera ray
```
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp

from renderer import lights as lights_mod
from renderer import trace
from renderer.integrators.base import AbstractIntegrator, PixelSamples, Rays
from renderer.integrators.direct import (
    estimate_direct,
    light_samples,
    power_heuristic,
    unoccluded,
)
from renderer.integrators.materials import MaterialDispatch
from renderer.lights import LightSet
from renderer.scene import Geometry, Scene
from renderer.trace import rng
from renderer.trace.surface import Surface, surface_at
from renderer.trace.traversal import select_lanes

RR_DEPTH = 5
RR_MAX = 0.95


def default_lanes() -> int:
    """Paths in flight: 12288 on a CPU (the per-lane arrays of each stage then stay in the
    cores' caches; measured best, `docs/benchmarks.md`), 65536 on an accelerator."""
    return 12288 if jax.default_backend() == "cpu" else 1 << 16


class _State(NamedTuple):
    """Per-lane state of the bounce loop (batch `(L,)`)."""

    origin: jax.Array
    direction: jax.Array
    tmin: jax.Array
    tmax: jax.Array
    throughput: jax.Array
    active: jax.Array
    prev_p: jax.Array  # the vertex the ray left (for the light pdf of what it hits)
    prev_pdf: jax.Array  # the BRDF density of the ray's direction there
    prev_ns: jax.Array  # its shading normal (the dome's light sampling is cosine-weighted)
    depth: jax.Array  # per path: the iteration it is at


class VertexPairs(NamedTuple):
    """Direction pairs met by the scene's paths (`PathIntegrator.vertex_pairs`):
    `material (...)` rows, local `wi`, `wo (..., 3)` (DESIGN.md's frame), the importance
    `weight (...)` of each pair (0: the light sample is blocked or below the horizon) and
    `visited (...)`: the path reached a surface there (every light type's pair of one vertex
    is visited alike)."""

    material: jax.Array
    wi: jax.Array
    wo: jax.Array
    weight: jax.Array
    visited: jax.Array


class _Found(NamedTuple):
    """What one iteration of the bounce loop adds to each lane's camera ray `(L,)`: the
    radiance it found, and the AOVs of the first surface hit, meaningful where `first` (the
    ray's first segment ends on a triangle); camera rays that miss keep AOVs of 0."""

    radiance: jax.Array
    first: jax.Array
    distance: jax.Array
    normal: jax.Array
    albedo: jax.Array


def _continued(s: _State, surf: Surface, wi, pdf, throughput, active) -> _State:
    """The state of the paths leaving `surf` along the world direction `wi`, sampled with
    density `pdf`, carrying `throughput`; `active` says which go on."""
    return _State(
        origin=surf.spawn(wi),
        direction=wi,
        tmin=jnp.zeros_like(s.tmin),
        tmax=jnp.full_like(s.tmax, jnp.inf),
        throughput=throughput,
        active=active,
        prev_p=surf.p,
        prev_pdf=pdf,
        prev_ns=surf.ns,
        depth=s.depth + 1,
    )


def _only(lights: LightSet, kind: str) -> LightSet:
    """`lights` restricted to the light type `kind` (for one type's environment radiance)."""
    return dataclasses.replace(lights, kinds=(kind,))


class PathIntegrator(AbstractIntegrator):
    """Mode `path` (see the module docstring). `max_depth`, `rr_depth` and
    `hide_emitters` are static."""

    tree: trace.BVH
    geometry: Geometry
    lights: LightSet
    materials: MaterialDispatch
    max_depth: int = eqx.field(static=True)
    rr_depth: int = eqx.field(static=True)
    hide_emitters: bool = eqx.field(static=True)
    lanes: int = eqx.field(static=True)

    @classmethod
    def from_scene(cls, scene: Scene, tree: trace.BVH, *, max_depth: int = -1,
                   rr_depth: int = RR_DEPTH, hide_emitters: bool = False,
                   lanes: int | None = None) -> PathIntegrator:
        """The integrator for `scene` and its BVH `tree`.

        **Arguments:**

        - `max_depth`: longest path (segments), Mitsuba's meaning; -1 for unbounded.
        - `rr_depth`: depth from which Russian roulette may end paths (>= 1).
        - `hide_emitters`: camera rays do not see emitters (nor the environment).
        - `lanes`: paths in flight at once (default `default_lanes()`; module docstring).
        """
        if max_depth == 0 or max_depth < -1:
            raise ValueError(f"max_depth must be -1 or >= 1, got {max_depth}")
        if rr_depth < 1:
            raise ValueError(f"rr_depth must be >= 1, got {rr_depth}")
        if scene.geometry.num_triangles == 0:
            raise ValueError("mode path traces paths over triangles and the scene has none "
                             "(its lights alone render in mode direct)")
        materials = MaterialDispatch.from_scene(scene)
        return cls(materials.traced(tree, scene), scene.geometry, LightSet.from_scene(scene),
                   materials, max_depth, rr_depth, hide_emitters, lanes or default_lanes())

    # -- emission found by the rays ---------------------------------------------------------
    def _emission_weight(self, s: _State, light_pdf):
        """MIS weight of emission found at iteration `s.depth` (1 for camera rays)."""
        first = s.depth == 0
        if self.hide_emitters:
            return jnp.where(first, 0.0, power_heuristic(s.prev_pdf, light_pdf))
        return jnp.where(first, 1.0, power_heuristic(s.prev_pdf, light_pdf))

    def _found_emission(self, s: _State, surf: Surface):
        """Radiance found by this iteration's rays, weighted, and where a shape light ends
        the path: `(radiance (N, 3), shape_hit (N,))`."""
        lights, d = self.lights, s.direction
        found = jnp.zeros_like(s.throughput)
        t_surface = jnp.where(surf.hit, surf.t, jnp.inf)
        shape_hit = jnp.zeros(s.active.shape, bool)
        if "mesh" in lights.kinds:
            facing = surf.hit & (surf.front | self.geometry.double_sided[surf.triangle])
            le = jnp.where(facing[:, None], self.materials.emission[surf.material], 0.0)
            pdf = lights_mod.mesh_pdf(lights, surf.triangle, s.prev_p, surf.p)
            found = found + le * self._emission_weight(s, pdf)[:, None]
        if lights.shape_kinds:
            em = lights_mod.intersect(lights, s.origin, d, s.tmin,
                                      jnp.minimum(t_surface, s.tmax))
            shape_hit = jnp.isfinite(em.t)
            le = lights_mod.emitted(lights, em, d)
            w = self._emission_weight(s, lights_mod.hit_pdf(lights, em, s.prev_p))
            found = jnp.where(shape_hit[:, None], le * w[:, None], found)
        miss = ~surf.hit & ~shape_hit
        for kind in lights.environment_kinds:
            le = lights_mod.environment(_only(lights, kind), d)
            pdf = lights_mod.environment_pdf(lights, kind, d, s.prev_ns)
            w = self._emission_weight(s, pdf)
            found = found + jnp.where(miss[:, None], le * w[:, None], 0.0)
        return jnp.where(s.active[:, None], found * s.throughput, 0.0), shape_hit

    # -- one bounce -----------------------------------------------------------------------------
    def _bounce(self, s: _State, sample, key) -> tuple[_State, _Found]:
        """One iteration of the bounce loop for every lane (`sample (L,)`: each lane's camera
        sample): the next state and what the iteration found. The random numbers of a vertex
        are `rng.vertex_uniform(key, sample, depth)`, the same in every render with this key
        (common random numbers). Its stages are named scopes
        (`intersect`, `surface`, `emission`, `nee`, `bsdf`, `roulette`), so that a profile of
        the compiled loop (`jax.profiler`) attributes each kernel to its stage."""
        u, u_light = self._vertex_randoms(key, sample, s)
        with jax.named_scope("intersect"):
            hit = self._intersect(s)
        with jax.named_scope("surface"):
            surf = self.materials.shade(surface_at(self.geometry, hit, s.origin, s.direction))
        with jax.named_scope("emission"):
            radiance, shape_hit = self._found_emission(s, surf)
        at_surface = s.active & surf.hit & ~shape_hit
        more = s.depth + 1 < self.max_depth if self.max_depth > 0 else True
        go_on = at_surface & more
        if self.lights.kinds:
            with jax.named_scope("nee"):
                direct = estimate_direct(self.lights, self.materials, self.tree,
                                         surf._replace(hit=go_on), u_light, shadows=True,
                                         mis=True)
                radiance = radiance + s.throughput * direct
        with jax.named_scope("bsdf"):
            wi, pdf, weight = self._sample_bsdf(surf, u)
            throughput = s.throughput * weight
        with jax.named_scope("roulette"):
            peak = jnp.max(throughput, axis=-1)
            active = go_on & (pdf > 0) & (peak > 0)
            q = jax.lax.stop_gradient(jnp.minimum(peak, RR_MAX))  # see the docstring
            roulette = s.depth + 1 >= self.rr_depth
            survive = u[:, 2] < q
            active = active & (~roulette | survive)
            scale = jnp.where(roulette & (q > 0), 1.0 / jnp.where(q > 0, q, 1.0), 1.0)
            throughput = throughput * scale[:, None]
        state = _continued(s, surf, wi, pdf, throughput, active)
        return state, _Found(radiance, (s.depth == 0) & at_surface, surf.t, surf.ns, weight)

    def _vertex_randoms(self, key, sample, s: _State):
        """The random numbers of this vertex of each lane (`sample (L,)`: its camera sample):
        `u (L, 3)` (BRDF sample, roulette) and `u_light (K, L, 3)` (one light sample per
        light type), the same in every render with this key (common random numbers)."""
        n, kinds = s.active.shape[0], len(self.lights.kinds)
        u = rng.vertex_uniform(key, sample, s.depth, 3 + 3 * kinds, s.origin.dtype)
        return u, u[:, 3:].reshape(n, kinds, 3).transpose(1, 0, 2)

    def _intersect(self, s: _State):
        """The closest hit of each active lane's ray (inactive lanes trace an empty one)."""
        return trace.intersect(self.tree, s.origin, s.direction, tmin=s.tmin,
                               tmax=jnp.where(s.active, s.tmax, 0.0))

    def _sample_bsdf(self, surf: Surface, u):
        """The BRDF-sampled world direction `wi`, its `pdf` and `weight = f cos θi / pdf`."""
        wi_local, pdf, weight = self.materials.sample(surf, surf.to_local(surf.wo), u[:, :2])
        return surf.to_world(wi_local), pdf, weight

    def _fresh(self, rays: Rays, index) -> _State:
        """New paths for the camera rays `index (L,)`."""
        o = rays.origins[index]
        lanes = index.shape[0]
        tmin, tmax = rays.tmin[index], rays.tmax[index]
        return _State(
            origin=o, direction=rays.directions[index], tmin=tmin, tmax=tmax,
            throughput=jnp.ones_like(o), active=tmax > tmin, prev_p=o,
            prev_pdf=jnp.zeros(lanes, o.dtype), prev_ns=jnp.zeros_like(o),
            depth=jnp.zeros(lanes, jnp.int32),
        )

    def vertex_pairs(self, rays: Rays, key, bounces: int) -> VertexPairs:
        """The direction pairs at which this scene's paths meet each material, with the
        weight that each pair's BRDF value carries in the image.

        Traces one path per camera ray for `bounces` vertices in lock step (no Russian
        roulette, no regeneration), with the same per-vertex random numbers as `li`. At
        each surface vertex it takes one light sample of every light type, as next-event
        estimation does, and records the pair `(wi, wo)` in the local frame with the weight
        `mean_rgb(throughput · Li · cos θi / pdf) · V`: the factor that multiplies `f(wi, wo)`
        in the path's direct-light estimate, at every depth (so a material seen only through
        interreflection is weighted by its paths). Then the path continues by BRDF sampling.

        **Returns:** `VertexPairs` of shape `(bounces, K·N)` (`K` light types, `N` rays).
        """
        kinds = len(self.lights.kinds)
        ids = jnp.arange(rays.origins.shape[0], dtype=jnp.int32)

        def body(s: _State, _):
            u, u_light = self._vertex_randoms(key, ids, s)
            surf = self.materials.shade(surface_at(self.geometry, self._intersect(s),
                                                   s.origin, s.direction))
            at = s.active & surf.hit
            ls = light_samples(self.lights, surf._replace(hit=at), u_light)
            seen = unoccluded(self.lights, self.tree, ls)
            tiled = jnp.concatenate([s.throughput] * kinds)
            factor = tiled * ls.weight * jnp.maximum(ls.wi_local[:, 2], 0.0)[:, None]
            weight = jnp.where(seen, jnp.mean(factor, axis=-1), 0.0)
            wi, pdf, bsdf_weight = self._sample_bsdf(surf, u)
            throughput = s.throughput * bsdf_weight
            active = at & (pdf > 0) & (jnp.max(throughput, axis=-1) > 0)
            state = _continued(s, surf, wi, pdf, throughput, active)
            return state, VertexPairs(ls.every.material, ls.wi_local, ls.wo_local, weight,
                                      ls.every.hit)

        return jax.lax.scan(body, self._fresh(rays, ids), None, length=bounces)[1]

    def li(self, rays: Rays, key) -> PixelSamples:
        """Trace one path per camera ray (module docstring), `lanes` at a time."""
        n = rays.origins.shape[0]
        lanes = min(self.lanes, n)
        zeros3 = jnp.zeros_like(rays.origins)
        out = PixelSamples(zeros3, jnp.zeros(n, zeros3.dtype), zeros3, zeros3)
        ids = jnp.arange(lanes, dtype=jnp.int32)

        def body(carry):
            s, ids, nxt, out = carry
            s, found = self._bounce(s, ids, key)
            with jax.named_scope("regenerate"):
                out = record(out, ids, found)
                s, ids, nxt = regenerate(s, ids, nxt)
            return s, ids, nxt, out

        def record(out, ids, found: _Found):
            """Adds the radiance found to each lane's camera ray, and sets the AOVs of first
            hits (a lane without a ray, `ids < 0`, writes out of range: dropped)."""
            target = jnp.where(ids >= 0, ids, n)
            first = jnp.where(found.first, target, n)
            return PixelSamples(
                out.radiance.at[target].add(found.radiance, mode="drop"),
                *(o.at[first].set(v, mode="drop") for o, v in
                  zip(out[1:], (found.distance, found.normal, found.albedo), strict=True)))

        def regenerate(s, ids, nxt):
            done = ~s.active & (ids >= 0)
            new = nxt + jnp.cumsum(done, dtype=jnp.int32) - 1
            refill = done & (new < n)
            s = select_lanes(refill, self._fresh(rays, jnp.minimum(new, n - 1)), s)
            ids = jnp.where(refill, new, jnp.where(done, -1, ids))
            return s, ids, nxt + jnp.sum(done, dtype=jnp.int32)

        carry = (self._fresh(rays, ids), ids, jnp.array(lanes, jnp.int32), out)
        return jax.lax.while_loop(lambda c: jnp.any(c[1] >= 0), body, carry)[3]
