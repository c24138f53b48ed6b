"""Sums of lobes, e.g. a diffuse base plus a specular lobe: `Sum(Lambertian(...), GGX(...))`.

`f = Σ_k f_k`. Sampling picks lobe `k` with probability `p_k ∝ w_k(wo)`, the lobes' cheap albedo
estimates (`sampling_weight`), reusing the first uniform number, and the pdf is the mixture
`Σ_k p_k pdf_k` (one-sample MIS with the balance heuristic, Veach 1997, section 9.2.4), so the
weight `f cos θi / pdf` is that of the whole sum.

**Energy**: the albedo of a sum is the sum of the lobes' albedos; nothing couples them (no
`1 - F` on the diffuse base). A sum of physical lobes is reciprocal, but conserves energy only
when the lobes' albedos add up to at most 1 (e.g. diffuse albedo + specular `ks` <= 1), which
the parameters' constraints do not enforce.
"""

from __future__ import annotations

import jax.numpy as jnp

from .base import AbstractBRDF


class Sum(AbstractBRDF):
    """The sum of two or more BRDF lobes."""

    lobes: tuple[AbstractBRDF, ...]

    def __init__(self, *lobes: AbstractBRDF):
        if len(lobes) < 2:
            raise ValueError(f"Sum needs at least two lobes, got {len(lobes)}")
        self.lobes = tuple(lobes)

    @property
    def physical(self) -> bool:
        """Whether every lobe is physical (see the module docstring on energy)."""
        return all(lobe.physical for lobe in self.lobes)

    def _selection(self, wo):
        """Lobe probabilities `(K, ...)`, uniform where every weight is zero."""
        w = jnp.stack([jnp.maximum(lobe.sampling_weight(wo), 0.0) for lobe in self.lobes])
        total = jnp.sum(w, axis=0)
        ok = total > 0
        return jnp.where(ok, w / jnp.where(ok, total, 1.0), 1.0 / len(self.lobes))

    def _f(self, wi, wo):
        return sum(lobe._f(wi, wo) for lobe in self.lobes)

    def _pdf(self, wi, wo):
        p = self._selection(wo)
        return sum(p[k] * lobe._pdf(wi, wo) for k, lobe in enumerate(self.lobes))

    def _sample_wi(self, wo, u):
        p = self._selection(wo)
        upper = jnp.cumsum(p, axis=0)
        lower = upper - p
        u0 = u[..., 0]
        wi = None
        for k, lobe in enumerate(self.lobes):
            chosen = (u0 >= lower[k]) & ((u0 < upper[k]) | (k == len(self.lobes) - 1))
            u_k = jnp.clip((u0 - lower[k]) / jnp.where(p[k] > 0, p[k], 1.0), 0.0, 1.0 - 1e-7)
            wi_k = lobe._sample_wi(wo, jnp.stack([u_k, u[..., 1]], -1))
            wi = wi_k if wi is None else jnp.where(chosen[..., None], wi_k, wi)
        return wi

    def sampling_weight(self, wo):
        return sum(lobe.sampling_weight(wo) for lobe in self.lobes)


