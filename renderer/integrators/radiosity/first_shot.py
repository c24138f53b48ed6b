"""The light that patches reflect straight from the lights that are not patches.

Emissive triangles are patches and shoot like any other, and unshaped rect lights shoot as
light polygons (`renderer.integrators.radiosity.patches.light_polygons`); every other light
type of `renderer.lights` (point, sphere, disk, cylinder, distant, dome, shaped rects) does
not, so the
radiance a patch reflects of it, `D_i = ρ_i / π · E_i`, is computed first ("first shot"):
the irradiance `E_i` is averaged over `samples` stratified points of the patch (one jittered
point per cell of its `√samples × √samples` barycentric grid), each with one light sample
per light type (`renderer.lights.sample`, the dome cosine-weighted) and its shadow ray
(`renderer.trace.occluded` and the emitter shapes), as mode `direct` estimates it. A delta
light (point, or distant of angle 0) is exact up to the visibility's average; the others
carry the noise of `samples` samples per patch, which the default `LIGHT_SAMPLES` keeps to a
few per cent, below what a viewer sees after the vertex averaging.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from brdf import frame
from renderer import lights as lights_mod
from renderer.integrators.radiosity.form_factors import (
    LIFT,
    RAYS_PER_QUERY,
    T_EPS,
    blocked,
    strata,
)
from renderer.integrators.radiosity.patches import Patches
from renderer.lights import LightSet
from renderer.lights.solid_angle import unit_length

LIGHT_SAMPLES = 64
"""Points (each with one light sample per light type) per patch (a square)."""


def stratified_on_triangle(corners, u, cells):
    """One point uniform in each stratum (a sub-triangle, `cells (S, 3, 3)` barycentric) of
    triangles `corners (..., 3, 3)`, from `u (..., S, 2)` (the square-root map)."""
    s = jnp.sqrt(u[..., 0])
    weights = jnp.stack([1.0 - s, s * (1.0 - u[..., 1]), s * u[..., 1]], axis=-1)
    bary = sum(weights[..., k, None] * cells[:, k] for k in range(3))  # (..., S, 3)
    c = corners[..., None, :, :]
    return sum(bary[..., k, None] * c[..., k, :] for k in range(3))


@functools.partial(jax.jit, static_argnames=("samples", "kinds"))
def _patch_irradiance(tree, lights, corners, normal, key, lift, *, samples, kinds):
    """Irradiance `(K, 3)` of patches `corners (K, 3, 3)`, `normal (K, 3)` from the light
    types `kinds` of `lights` (module docstring)."""
    key_point, key_light = jax.random.split(key)
    u = jax.random.uniform(key_point, (corners.shape[0], samples, 2), dtype=corners.dtype)
    x = stratified_on_triangle(corners, u, jnp.asarray(strata(samples))).reshape(-1, 3)
    n = jnp.repeat(normal, samples, axis=0)
    origin = x + lift * n
    total = jnp.zeros_like(x)
    for k, kind in enumerate(kinds):
        ul = jax.random.uniform(jax.random.fold_in(key_light, k), x.shape, dtype=x.dtype)
        s = lights_mod.sample(lights, kind, x, ul, n)
        cos = frame.dot(s.wi, n)
        finite = jnp.isfinite(s.distance)
        to_light, length = unit_length(x + jnp.where(finite, s.distance, 0.0)[:, None] * s.wi
                                       - origin)
        direction = jnp.where(finite[:, None], to_light, s.wi)
        tmax = jnp.where(finite, (1.0 - T_EPS) * length, jnp.inf)
        lit = (cos > 0) & (s.pdf > 0)
        lit = lit & ~blocked(tree, lights, origin, direction, jnp.where(lit, tmax, 0.0))
        total = total + jnp.where(lit[:, None], s.weight * cos[:, None], 0.0)
    return total.reshape(corners.shape[0], samples, 3).mean(axis=1)


def direct_radiance(tree, lights: LightSet, patches: Patches, *,
                    samples: int = LIGHT_SAMPLES, seed: int = 0,
                    shot: tuple[str, ...] = ()) -> np.ndarray:
    """`D (P, 3)` float32: the radiance each patch reflects of the light that reaches it
    straight from the lights that are neither emissive triangles nor light polygons
    (module docstring).

    **Arguments:** the BVH `tree` and `LightSet` of the scene, the `patches`, the `samples`
    (points and light samples per patch and light type; a square), their `seed`, and the
    light types that shoot as light polygons (`shot`, left out here).
    """
    out = np.zeros((patches.count, 3), np.float32)
    reflecting = np.flatnonzero(patches.reflectance.max(axis=1) > 0)
    kinds = tuple(k for k in lights.kinds if k != "mesh" and k not in shot)
    if not reflecting.size or not kinds:
        return out
    chunk = min(max(RAYS_PER_QUERY // (samples * len(kinds)), 1), reflecting.size)
    corners, normal = jnp.asarray(patches.corners), jnp.asarray(patches.normal)
    key = jax.random.key(seed)
    lift = np.float32(LIFT * patches.scale)
    for k, start in enumerate(range(0, reflecting.size, chunk)):
        rows = reflecting[np.minimum(np.arange(start, start + chunk), reflecting.size - 1)]
        e = _patch_irradiance(tree, lights, corners[rows], normal[rows],
                              jax.random.fold_in(key, k), lift, samples=samples,
                              kinds=kinds)
        stop = min(start + chunk, reflecting.size)
        out[reflecting[start:stop]] = np.asarray(e)[: stop - start]
    return (patches.reflectance / np.pi * out).astype(np.float32)
