"""The abstract BRDF interface shared by every model.

**Conventions** (DESIGN.md): local frame with the normal at `+z`; `wi` towards the light, `wo`
towards the viewer, both `(..., 3)` pointing away from the surface. `eval` returns the BRDF
value `f(wi, wo)` in 1/sr, RGB, **without** the cosine: `dLo = f · Li · cos θi · dω`. Below the
horizon (`cos θi <= 0` or `cos θo <= 0`) the value and the pdf are 0 and gradients stay finite.

Concrete models implement three private hooks that may assume unit directions strictly above
the horizon; the public methods here normalise the inputs, mask the horizon with the
double-`where` trick, and derive the sampling weight, so that no model repeats that logic:

- `_f(wi, wo) -> (..., 3)`: the BRDF value.
- `_pdf(wi, wo) -> (...)`: the density of `_sample_wi` per steradian of `wi`.
- `_sample_wi(wo, u) -> (..., 3)`: a direction drawn for `u` in `[0, 1)^2` (may fall below the
  horizon; such samples are returned with pdf 0 and weight 0).
"""

from __future__ import annotations

import abc
from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp

from . import frame
from .params import ParamSpec, check_params

_UP = (0.0, 0.0, 1.0)


def _mask_below_horizon(wi, wo):
    """Unit directions, the above-horizon mask, and safe stand-ins where the mask is off."""
    wi, wo = frame.normalize(wi), frame.normalize(wo)
    ok = (frame.cos_theta(wi) > 0) & (frame.cos_theta(wo) > 0)
    up = jnp.asarray(_UP, dtype=wi.dtype)
    return jnp.where(ok[..., None], wi, up), jnp.where(ok[..., None], wo, up), ok


class AbstractBRDF(eqx.Module):
    """A reflectance model: `eval`, `pdf`, `sample` and `directional_albedo`, all jit-, vmap-
    and grad-able.

    The property `physical` says whether the model is reciprocal and energy conserving for
    every valid parameter set (the classic Phong and Blinn-Phong lobes are not).
    """

    @property
    def physical(self) -> bool:
        return True

    # -- hooks ---------------------------------------------------------------------------
    @abc.abstractmethod
    def _f(self, wi, wo):
        """BRDF value for unit `wi`, `wo` strictly above the horizon."""

    @abc.abstractmethod
    def _pdf(self, wi, wo):
        """Sampling density of `wi` given `wo` (per steradian), inputs above the horizon."""

    @abc.abstractmethod
    def _sample_wi(self, wo, u):
        """Draw `wi` given a unit `wo` above the horizon and `u` in `[0, 1)^2`."""

    def sampling_weight(self, wo):
        """A cheap, non-negative estimate of the lobe's albedo at `wo`, shape `(...)`.

        `Sum` uses it to choose between lobes; it affects variance only, never the result.
        """
        return jnp.ones(wo.shape[:-1], dtype=wo.dtype)

    # -- public API ----------------------------------------------------------------------
    def eval(self, wi, wo):
        """BRDF value `f(wi, wo)`, RGB `(..., 3)` in 1/sr, cosine excluded; 0 below the
        horizon. Inputs need not be normalised."""
        wi_s, wo_s, ok = _mask_below_horizon(wi, wo)
        return jnp.where(ok[..., None], self._f(wi_s, wo_s), 0.0)

    def pdf(self, wi, wo):
        """Density of `sample` per steradian of `wi`, shape `(...)`; 0 below the horizon."""
        wi_s, wo_s, ok = _mask_below_horizon(wi, wo)
        return jnp.where(ok, self._pdf(wi_s, wo_s), 0.0)

    def sample(self, wo, u):
        """Importance-sample a light direction.

        **Arguments:**

        - `wo`: viewer direction `(..., 3)`.
        - `u`: uniform numbers `(..., 2)` in `[0, 1)`; the leading axes of `wo` and `u` broadcast.

        **Returns:** `(wi, pdf, weight)` with `weight = f(wi, wo) · cos θi / pdf`, RGB. A
        sample that falls below the horizon (or a `wo` below it) has `pdf = 0`, `weight = 0`.
        """
        batch = jnp.broadcast_shapes(wo.shape[:-1], u.shape[:-1])
        wo_n = frame.normalize(jnp.broadcast_to(wo, batch + (3,)))
        u = jnp.broadcast_to(u, batch + (2,))
        wo_ok = frame.cos_theta(wo_n) > 0
        wo_s = jnp.where(wo_ok[..., None], wo_n, jnp.asarray(_UP, dtype=wo_n.dtype))
        wi = self._sample_wi(wo_s, u)
        pdf = self.pdf(wi, wo_s)
        ok = wo_ok & (pdf > 0)
        safe_pdf = jnp.where(ok, pdf, 1.0)
        f = self.eval(wi, wo_s)
        weight = f * (frame.cos_theta(wi) / safe_pdf)[..., None]
        return wi, jnp.where(ok, pdf, 0.0), jnp.where(ok[..., None], weight, 0.0)

    def directional_albedo(self, wo, resolution: int = 64):
        """Directional albedo `∫ f(wi, wo) cos θi dωi`, RGB `(..., 3)`.

        (Not named `albedo`: that is `Lambertian`'s parameter, which would shadow it.)

        Estimated by importance sampling with a deterministic `resolution x resolution`
        stratified grid of sample points (`resolution**2` samples per direction).
        """
        u = frame.stratified_grid(resolution, dtype=wo.dtype)
        wo_b = jnp.broadcast_to(wo[..., None, :], wo.shape[:-1] + (u.shape[0], 3))
        _, _, weight = self.sample(wo_b, u)
        return jnp.mean(weight, axis=-2)


class AbstractLobe(AbstractBRDF):
    """A single-lobe model with a fixed list of parameters (`params`)."""

    params: ClassVar[tuple[ParamSpec, ...]] = ()

    def __check_init__(self):
        check_params(self)
