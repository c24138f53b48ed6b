"""BRDF evaluation throughput: the project's JAX models against Mitsuba 3's `llvm_ad_rgb`.

Every model is evaluated on the same 1,000,000 direction pairs (uniform on the hemisphere,
float32, CPU):

- **JAX**: `eqx.filter_jit(model.eval)` on arrays already on the device, after a warm-up
  call (compilation excluded), timed to `block_until_ready`; and once more including the
  conversion from and to NumPy (`jnp.asarray` of both inputs, `np.asarray` of the result).
- **Mitsuba**, where it has the same model (`diffuse`, `roughconductor` with `ggx` or
  `beckmann`): `bsdf.eval(ctx, si, wo)` vectorised over all pairs with the inputs already in
  Dr.Jit arrays, after warm-up (the JIT kernel is cached), timed to `dr.eval` plus
  `dr.sync_thread`; and once more including the conversion from and to NumPy.

Each side is timed once per repetition, the two sides interleaved (ours, Mitsuba, ours,
Mitsuba, ...: `conditions.interleaved`, `--repeats` rounds, at least 3), after one warm-up
call each. The throughputs are the best repetition's, in evaluations per second (other
processes only ever slow a run down); `ratio` is JAX over Mitsuba (without conversion) per
repetition, reported as median, min and max (`conditions.spread`, flagged above 20 %
spread), and the top-level `ratio` is GGX's. As a check that both sides compute the same
thing, `max_rel_diff` is the largest relative difference of the two values (Mitsuba's
cosine divided out) where Mitsuba's exceeds 1e-6 of its maximum.

Prints one JSON object with the run's `conditions`. Usage: `python benchmarks/bench_brdf.py
[--pairs N] [--repeats R] [--quick]` (`--quick`: 200,000 pairs, 3 repetitions).
"""

from __future__ import annotations

import argparse

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from conditions import Conditions, interleaved, ratio_spread, timed

import brdf
from brdf.mitsuba.presets import conductor_preset
from brdf.mitsuba.runtime import mitsuba

ALPHA = 0.2


def direction_pairs(n: int, seed: int = 0):
    """`(wi, wo)`: `n` float32 unit directions each, uniform on the upper hemisphere."""
    rng = np.random.default_rng(seed)

    def hemisphere():
        v = rng.normal(size=(n, 3))
        v[:, 2] = np.abs(v[:, 2])
        return (v / np.linalg.norm(v, axis=1, keepdims=True)).astype(np.float32)

    return hemisphere(), hemisphere()


def models() -> dict:
    """name -> (our model, Mitsuba plugin dict or None)."""
    gold = conductor_preset("Au")
    conductor = {"type": "roughconductor", "material": "Au", "sample_visible": True}
    return {
        "ggx": (
            brdf.GGX(ALPHA, fresnel=gold),
            conductor | {"distribution": "ggx", "alpha": ALPHA},
        ),
        "ggx-aniso": (
            brdf.GGX(ALPHA, 2 * ALPHA, fresnel=gold),
            conductor | {"distribution": "ggx", "alpha_u": ALPHA, "alpha_v": 2 * ALPHA},
        ),
        "beckmann": (
            brdf.Beckmann(ALPHA, fresnel=gold),
            conductor | {"distribution": "beckmann", "alpha": ALPHA},
        ),
        "lambert": (
            brdf.Lambertian([0.8, 0.5, 0.2]),
            {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.8, 0.5, 0.2]}},
        ),
        "phong": (brdf.Phong([0.5] * 3, 100.0), None),
        "blinn-phong": (brdf.BlinnPhong([0.5] * 3, 100.0), None),
        "ggx+lambert": (
            brdf.Sum(brdf.Lambertian([0.5] * 3), brdf.GGX(ALPHA, fresnel=brdf.Schlick([0.04] * 3))),
            None,
        ),
    }


@eqx.filter_jit
def _eval(model, wi, wo):
    return model.eval(wi, wo)


def jax_runs(model, wi, wo) -> tuple[dict, np.ndarray]:
    """Our timed calls (`conditions.timed`): on arrays already on the device, and with the
    conversion from and to NumPy; and the values."""
    wi_d, wo_d = jnp.asarray(wi), jnp.asarray(wo)
    runs = {
        "jax": timed(lambda: _eval(model, wi_d, wo_d).block_until_ready()),
        "jax_with_numpy": timed(lambda: np.asarray(_eval(model, jnp.asarray(wi),
                                                         jnp.asarray(wo)))),
    }
    return runs, np.asarray(_eval(model, wi_d, wo_d))


def mitsuba_runs(plugin: dict, wi, wo) -> tuple[dict, np.ndarray]:
    """Mitsuba's timed calls of `eval` in its convention (its `wo` is our `wi`, the light;
    `si.wi` our `wo`), as `jax_runs`; and the values with its cosine divided out."""
    mi = mitsuba()
    import drjit as dr

    bsdf = mi.load_dict(plugin)
    ctx = mi.BSDFContext()

    def vector(a):
        return mi.Vector3f(*[mi.Float(np.ascontiguousarray(a[:, i])) for i in range(3)])

    def run(light, view):
        si = mi.SurfaceInteraction3f()
        si.wi = view
        value = bsdf.eval(ctx, si, light)
        dr.eval(value)
        dr.sync_thread()
        return value

    light, view = vector(wi), vector(wo)
    dr.eval(light, view)
    dr.sync_thread()
    runs = {
        "mitsuba": timed(lambda: run(light, view)),
        "mitsuba_with_numpy": timed(lambda: np.array(run(vector(wi), vector(wo)))),
    }
    value = np.array(run(light, view), dtype=np.float64).T
    return runs, value / np.maximum(wi[:, 2:3], 1e-30)


def max_rel_diff(ours: np.ndarray, ref: np.ndarray) -> float:
    big = ref > 1e-6 * ref.max()
    return float(np.max(np.abs(ours[big] - ref[big]) / ref[big]))


THROUGHPUT = {"jax": "jax_evals_per_s", "jax_with_numpy": "jax_evals_per_s_with_numpy",
              "mitsuba": "mitsuba_evals_per_s",
              "mitsuba_with_numpy": "mitsuba_evals_per_s_with_numpy"}
"""The JSON key of each timed call's best throughput."""


def bench_model(model, plugin, wi, wo, repeats: int) -> dict:
    """One model's throughputs, and with a Mitsuba plugin the interleaved ratio."""
    n = wi.shape[0]
    runs, ours = jax_runs(model, wi, wo)
    theirs = None
    if plugin is not None:
        more, theirs = mitsuba_runs(plugin, wi, wo)
        runs |= more
    seconds = interleaved(runs, repeats, warmup=True)
    stats = {THROUGHPUT[name]: round(n / min(times)) for name, times in seconds.items()}
    if theirs is not None:
        stats["ratio"] = ratio_spread(seconds["mitsuba"], seconds["jax"])
        stats["max_rel_diff"] = float(f"{max_rel_diff(ours, theirs):.3g}")
    return stats


def main(pairs: int, repeats: int, quick: bool) -> dict:
    conditions = Conditions.start()
    mi = mitsuba()
    import drjit as dr

    wi, wo = direction_pairs(pairs)
    results = {name: bench_model(model, plugin, wi, wo, repeats)
               for name, (model, plugin) in models().items()}
    return conditions.emit({
        "benchmark": "bench_brdf",
        "quick": quick,
        "pairs": pairs,
        "repeats": repeats,
        "ratio": results["ggx"]["ratio"],
        "models": results,
        "machine": {
            "jax_backend": jax.default_backend(),
            "mitsuba_variant": mi.variant(),
            "drjit_threads": dr.thread_count(),
        },
    })


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=None, help="default 1,000,000")
    parser.add_argument("--repeats", type=int, default=None, help="default 10 (at least 3)")
    parser.add_argument("--quick", action="store_true", help="200,000 pairs, 3 repetitions")
    args = parser.parse_args()
    main(args.pairs or (200_000 if args.quick else 1_000_000),
         args.repeats or (3 if args.quick else 10), args.quick)
