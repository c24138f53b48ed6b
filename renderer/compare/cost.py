"""What a BRDF model costs to shade: measured time per shading sample.

The path tracer's kernel for a comparison evaluates every model signature of the scene's
`MaterialLayout` at every vertex (`renderer.integrators.materials`), so its time does not
tell one model from another. `shading_costs` measures each model on its own instead: one
shading sample is what a path vertex asks of its material in `renderer.integrators.path`
(one `eval` and one `pdf` for next-event estimation, one `sample`), jit-compiled on
`SAMPLES` random direction pairs, in nanoseconds per sample on this machine.

**Interleaved repetitions.** `shading_costs` compiles every model first, then times
`REPEATS` rounds, each of which runs every model once in a rotated order: a burst of load
from another process, a frequency change or a cache warming up falls on every model alike,
not on whichever was timed first. Each model's cost is the median of its rounds, with the
interquartile range of the rounds as its `spread_ns`: two identical models cost the same
within it.

`mix_cost_ns` weights each material's model cost by the share of path vertices that lie on
the material (`renderer.compare.scene_pairs.ScenePairs.visits`): the BRDF time per path
vertex of a whole model set, which is what a renderer compiled for that set alone spends
on its materials.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Mapping

import jax
import jax.numpy as jnp
import numpy as np

from brdf import AbstractBRDF

SAMPLES = 1 << 16
REPEATS = 15


@dataclasses.dataclass(frozen=True, kw_only=True)
class ShadingCost:
    """A model's measured shading cost: the median `ns` per sample over `repeats`
    interleaved rounds, and `spread_ns`, their interquartile range."""

    ns: float
    spread_ns: float
    repeats: int

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


@jax.jit
def _shade(model: AbstractBRDF, wi, wo, u):
    f = model.eval(wi, wo)
    pdf = model.pdf(wi, wo)
    wi_s, pdf_s, weight = model.sample(wo, u)
    return jnp.sum(f) + jnp.sum(pdf) + jnp.sum(wi_s) + jnp.sum(pdf_s) + jnp.sum(weight)


def _directions(key, n):
    v = jax.random.normal(key, (n, 3))
    v = v.at[:, 2].set(jnp.abs(v[:, 2]) + 1e-3)
    return v / jnp.linalg.norm(v, axis=-1, keepdims=True)


def shading_costs(models: Mapping[str, AbstractBRDF], samples: int = SAMPLES,
                  repeats: int = REPEATS) -> dict[str, ShadingCost]:
    """The `ShadingCost` of each named model, timed in interleaved rounds (module
    docstring)."""
    k1, k2, k3 = jax.random.split(jax.random.PRNGKey(0), 3)
    wi, wo = _directions(k1, samples), _directions(k2, samples)
    u = jax.random.uniform(k3, (samples, 2))
    names = list(models)
    for name in names:
        jax.block_until_ready(_shade(models[name], wi, wo, u))  # compile
    times: dict[str, list[float]] = {name: [] for name in names}
    for r in range(repeats):
        for name in names[r % len(names):] + names[: r % len(names)]:
            start = time.perf_counter()
            jax.block_until_ready(_shade(models[name], wi, wo, u))
            times[name].append((time.perf_counter() - start) / samples * 1e9)
    out = {}
    for name, ns in times.items():
        q25, q50, q75 = np.percentile(ns, [25, 50, 75])
        out[name] = ShadingCost(ns=float(q50), spread_ns=float(q75 - q25), repeats=repeats)
    return out


def mix_cost_ns(costs: Mapping[str, float], visits: Mapping[str, float]) -> float:
    """`Σ_m visits[m] · costs[m]` over the materials of `costs` (module docstring)."""
    return float(sum(visits.get(name, 0.0) * c for name, c in costs.items()))
