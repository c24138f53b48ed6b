"""The interface between the image loop (`renderer.rendering`) and a shading mode.

A mode is a concrete `AbstractIntegrator`: an `equinox.Module` whose array fields are the
scene data it needs (BVH, geometry, lights, materials) and whose static fields are its
options, so that one compiled function serves every chunk of an image. Its `li` maps a flat
batch of camera rays to `PixelSamples`; `renderer.rendering` generates the rays, chunks them,
averages the samples into pixels and writes nothing itself.
"""

from __future__ import annotations

import abc
from typing import NamedTuple

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from renderer import lights as lights_mod


class Rays(NamedTuple):
    """A flat batch of `N` camera rays: `origins`, unit `directions` `(N, 3)` (world frame)
    and the valid interval `(tmin, tmax)` `(N,)` (the camera's clipping range)."""

    origins: Float[Array, "N 3"]
    directions: Float[Array, "N 3"]
    tmin: Float[Array, " N"]
    tmax: Float[Array, " N"]


class PixelSamples(NamedTuple):
    """What one camera ray contributes to its pixel.

    - `radiance (N, 3)`: W·sr⁻¹·m⁻² arriving along the ray (linear RGB).
    - `distance (N,)`: ray distance to the first surface seen, metres (0 on a miss).
    - `normal (N, 3)`: the shading normal there, world frame (0 on a miss).
    - `albedo (N, 3)`: the surface's reflectance there (see each mode; 0 on a miss).
    """

    radiance: Float[Array, "N 3"]
    distance: Float[Array, " N"]
    normal: Float[Array, "N 3"]
    albedo: Float[Array, "N 3"]


class AbstractIntegrator(eqx.Module):
    """A shading mode: `li(rays, key) -> PixelSamples`, pure and jit-able."""

    @property
    def warnings(self) -> tuple[str, ...]:
        """What the mode renders otherwise than the scene says (e.g. lobes it drops), one
        line each, for `renderer.rendering.RenderResult.warnings`; a mode that has some
        declares a static field of this name."""
        return ()

    @property
    def kernel_kind(self) -> str:
        """The `common.compiler_options` kind its render kernel is compiled as: `"render"`,
        or `"lookup"` for a mode whose shading is a table lookup."""
        return "render"

    @abc.abstractmethod
    def li(self, rays: Rays, key) -> PixelSamples:
        """Shade a batch of camera rays with the PRNG `key` (deterministic for a key)."""


def with_lights_seen(lights: lights_mod.LightSet, rays: Rays, hit: Bool[Array, " N"],
                     samples: PixelSamples) -> PixelSamples:
    """`samples` of camera rays whose first surface (where `hit`, at `samples.distance`) is
    known, with what the rays see of the lights: an analytic emitter in front of that surface
    replaces it (its emission, distance and normal; albedo 0), and a ray that meets nothing
    sees the lights at infinity (`renderer.lights.environment`)."""
    o, d = rays.origins, rays.directions
    radiance, distance, normal, albedo = samples
    if lights.environment_kinds:
        radiance = jnp.where(hit[:, None], radiance, lights_mod.environment(lights, d))
    if lights.shape_kinds:
        t_surface = jnp.where(hit, distance, jnp.inf)
        em = lights_mod.intersect(lights, o, d, rays.tmin, jnp.minimum(t_surface, rays.tmax))
        first = jnp.isfinite(em.t)
        radiance = jnp.where(first[:, None], lights_mod.emitted(lights, em, d), radiance)
        distance = jnp.where(first, em.t, distance)
        normal = jnp.where(first[:, None], em.normal, normal)
        albedo = jnp.where(first[:, None], 0.0, albedo)
    return PixelSamples(radiance, distance, normal, albedo)
