"""Fitting speed: the project's batched JAX fit against SciPy on a hand-written NumPy model.

Same samples (20,000 `eval`-mode samples of Mitsuba's GGX `roughconductor`), same model
(`ggx`: GGX, separable Smith, Schlick Fresnel; 4 parameters), same loss (`log`), same
unconstrained coordinates (log alpha, logit f0) and the same starting point, in one run:

- (a) one fit: `fitting.fit(..., solver="lm", starts=1)` against
  `scipy.optimize.least_squares(method="lm")` with a finite-difference Jacobian (what a user
  writes by hand); times exclude the compile, which is reported separately (it is the same
  compiled solve as (b)'s, so (b)'s cold compile).
- (b) 64 materials: 64 sequential SciPy fits against one batched `fit_batch`, the batched
  time **including** its compile: cold (a fresh persistent compilation cache), and again
  with the compiled solve read back from that disk cache (what a second `brdf-fit fit` of
  the same shapes pays); the run time alone is reported too.

Both parts are repeated with the two sides interleaved (`conditions.interleaved`: ours,
SciPy, ours, SciPy, ...; (a) 5 times, (b) 3 times, each cold compile from a fresh persistent
cache), and each speedup is the median of the per-repetition ratios with its min and max
(`conditions.spread`, flagged above 20 % spread). `--quick`: 3 repetitions of (a), and (b)
with 16 materials instead of 64 (its target, set for 64, is then not tested).

(b) also reports a floor: a lower bound on any batched fit that takes the model's Jacobian
from JAX and compiles it with XLA on this machine. It is the trace, lowering and compile of
the bare kernel that evaluates one sample set's residuals and Jacobian and returns the normal
equations (no solver loop, no diagnostics), plus one evaluation of it per material (a solve
needs at least two). `max_speedup` is SciPy's time over that floor.

Prints one JSON object with the run's `conditions`. Targets: (a) >= 5x faster at equal or
lower loss; (b) >= 20x.

Run: `.venv/bin/python benchmarks/bench_fit.py [--quick]`
"""

from __future__ import annotations

import argparse
import tempfile
import time

import jax
import jax.numpy as jnp
import numpy as np
from conditions import Conditions, interleaved, ratio_spread
from jax._src import compilation_cache as jax_compilation_cache
from scipy.optimize import least_squares

from common.compilation_cache import enable as enable_compilation_cache
from common.compiler_options import compiler_options
from fitting import measure_eval, plans
from fitting.compiled_solve import clear_cache, loss_data, residual_fn
from fitting.fitter import fit, fit_batch, size_class, stack_samples
from fitting.lm import linearize
from fitting.parametrize import Parametrization

COUNT = 20000
MATERIALS = ("Au", "Ag", "Cu", "Al")


def numpy_ggx_residuals(y, wi, wo, value, weight):
    """The `log` loss residuals of `ggx` in plain NumPy (float64), as a user would write."""
    alpha = np.exp(y[0])
    f0 = 1.0 / (1.0 + np.exp(-y[1:4]))
    h = wi + wo
    h /= np.linalg.norm(h, axis=1, keepdims=True)
    cos_i, cos_o, cos_h = wi[:, 2], wo[:, 2], h[:, 2]
    a2 = alpha * alpha
    d = a2 / (np.pi * ((cos_h * cos_h) * (a2 - 1.0) + 1.0) ** 2)

    def g1(w):
        tan2 = (1.0 - w[:, 2] ** 2) / (w[:, 2] ** 2)
        return 2.0 / (1.0 + np.sqrt(1.0 + a2 * tan2))

    c = np.clip(1.0 - np.sum(wi * h, axis=1), 0.0, 1.0)[:, None]
    fresnel = f0 + (1.0 - f0) * c**5
    model = fresnel * (d * g1(wi) * g1(wo) / (4.0 * cos_i * cos_o))[:, None]
    norm = np.sqrt(3.0 * weight.sum())
    r = (np.log1p(model * cos_i[:, None]) - np.log1p(value * cos_i[:, None]))
    return (r * (np.sqrt(weight)[:, None] / norm)).ravel()


def scipy_fit(samples, y0):
    args = (samples.wi, samples.wo, samples.value, samples.weight)
    t0 = time.perf_counter()
    sol = least_squares(numpy_ggx_residuals, y0, args=args, method="lm")
    return time.perf_counter() - t0, float(np.sum(sol.fun**2)), sol


def conductor(i: int) -> dict:
    alpha = 0.05 + 0.55 * (i % 16) / 15
    return {"type": "roughconductor", "distribution": "ggx", "alpha": alpha,
            "material": MATERIALS[i % len(MATERIALS)]}


def _timed_batch(sets):
    clear_cache()
    t0 = time.perf_counter()
    results = fit_batch("ggx", sets, loss="log", solver="lm", starts=1)
    return results, time.perf_counter() - t0


def _cold_batch(sets, folder):
    """`_timed_batch` compiling from nothing: the in-memory cache cleared and a fresh, empty
    persistent compilation cache in `folder` (JAX's cache object reset so that it opens the
    new one)."""
    enable_compilation_cache(tempfile.mkdtemp(dir=folder), min_compile_seconds=0)
    jax_compilation_cache.reset_cache()
    return _timed_batch(sets)


def jacobian_floor(sets, y0, repeats: int = 20) -> dict:
    """Compile seconds of the bare residual-and-Jacobian kernel of `ggx` with the `log` loss
    on one padded sample set, the median seconds of one evaluation at `y0`, and the floor
    for fitting every set: compile + one evaluation per set.

    The kernel returns the normal equations as one product `[J r]ᵀ[J r]`, not through
    `fitting.lm.normal_equations` (a loop over chunks and three products), which compiles
    about 0.06 s slower: the barer kernel gives the tighter lower bound."""
    param = Parametrization.of("ggx")
    one = jax.tree_util.tree_map(lambda a: a[0], stack_samples(sets[:1], size_class(COUNT)))
    fn = residual_fn(param, "log")

    def normal_equations(y, data):
        prepared = jax.tree_util.tree_map(lambda a: a[0], loss_data("log", data, 1))
        r, jac = linearize(fn, y, prepared)
        augmented = jnp.concatenate([jac, r[:, None]], axis=1)
        return augmented.T @ augmented  # JᵀJ, Jᵀr and Σr²

    y = jnp.asarray(y0, jnp.float32)
    t0 = time.perf_counter()
    kernel = jax.jit(normal_equations).lower(y, one).compile(compiler_options("fit"))
    t_compile = time.perf_counter() - t0
    kernel(y, one).block_until_ready()
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        kernel(y, one).block_until_ready()
        runs.append(time.perf_counter() - t0)
    t_eval = float(np.median(runs))
    return {"jacobian_kernel_compile_s": t_compile, "evaluation_s": t_eval,
            "floor_s": t_compile + len(sets) * t_eval}


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="3 repetitions of (a), 16 "
                                                              "materials in (b)")
    args = parser.parse_args()
    conditions = Conditions.start()
    with tempfile.TemporaryDirectory(prefix="bench-fit-jax-") as folder:
        conditions.emit(run(args.quick, folder))


def run(quick: bool, folder: str) -> dict:
    """Both parts (module docstring), the cold compiles' caches in `folder`."""
    materials, repeats_one = (16, 3) if quick else (64, 5)
    plan = plans.uniform(COUNT, seed=0)
    one = measure_eval(conductor(5), plan)
    y0 = np.array([np.log(0.1), 0.0, 0.0, 0.0])  # the registry defaults: alpha 0.1, f0 0.5
    sets = [measure_eval(conductor(i), plan) for i in range(materials)]

    def scipy_all():
        runs = [scipy_fit(s, y0) for s in sets]
        return sum(t for t, *_ in runs), [loss for _, loss, _ in runs]

    # (b): cold (fresh disk cache), then the same shapes from that disk cache, then SciPy.
    # A single fit and a batch of the same size run the same compiled group solve
    # (`fitting.fitter`), so (a) reports (b)'s cold compile.
    batch = interleaved({"cold": lambda: _cold_batch(sets, folder),
                         "warm": lambda: _timed_batch(sets), "scipy": scipy_all}, 3)
    cold_s = [t for _, t in batch["cold"]]
    warm_s = [t for _, t in batch["warm"]]
    scipy_s = [t for t, _ in batch["scipy"]]
    batched, warm = batch["cold"][-1][0], batch["warm"][-1][0]
    compile_s = [r[0].time_compile for r, _ in batch["cold"]]
    scipy_losses = batch["scipy"][-1][1]
    floor = jacobian_floor(sets, y0)

    # (a): our compiled single fit (run time only) against SciPy's, interleaved.
    single = interleaved({"ours": lambda: fit("ggx", one, loss="log", solver="lm", starts=1),
                          "scipy": lambda: scipy_fit(one, y0)}, repeats_one, warmup=True)
    ours_runs = [r.time_run for r in single["ours"]]
    scipy_runs = [t for t, *_ in single["scipy"]]
    ours = sorted(single["ours"], key=lambda r: r.time_run)[len(ours_runs) // 2]
    scipy_loss = single["scipy"][0][1]
    ours_losses = [r.value for r in batched]
    full = materials == 64

    return {
        "benchmark": "fit",
        "quick": quick,
        "samples": COUNT,
        "model": "ggx",
        "loss": "log",
        "one_fit": {
            "ours_run_s": float(np.median(ours_runs)),
            "ours_compile_s": float(np.median(compile_s)),
            "ours_steps": ours.iterations,
            "ours_loss": ours.value,
            "ours_alpha": ours.params["alpha"],
            "scipy_s": float(np.median(scipy_runs)),
            "scipy_loss": scipy_loss,
            "speedup_excluding_compile": ratio_spread(scipy_runs, ours_runs),
            "target": 5.0,
            "loss_not_worse": ours.value <= scipy_loss * (1 + 1e-3),
        },
        "batch": {
            "materials": materials,
            "ours_total_s_including_compile": float(np.median(cold_s)),
            "ours_compile_s": float(np.median(compile_s)),
            "ours_run_s": float(np.median(np.subtract(cold_s, compile_s))),
            "scipy_total_s": float(np.median(scipy_s)),
            "speedup_including_compile": ratio_spread(scipy_s, cold_s),
            "target": 20.0 if full else None,
            "meets_target": (ratio_spread(scipy_s, cold_s)["median"] >= 20.0) if full else None,
            "warm_disk_cache_total_s": float(np.median(warm_s)),
            "warm_disk_cache_compile_s": warm[0].time_compile,
            "speedup_warm_disk_cache": ratio_spread(scipy_s, warm_s),
            "speedup_excluding_compile": ratio_spread(scipy_s, np.subtract(cold_s, compile_s)),
            "ours_median_loss": float(np.median(ours_losses)),
            "scipy_median_loss": float(np.median(scipy_losses)),
            "ours_not_worse_fraction": float(np.mean(
                np.asarray(ours_losses) <= np.asarray(scipy_losses) * (1 + 1e-3))),
            "floor": {**floor, "max_speedup": float(np.median(scipy_s)) / floor["floor_s"]},
        },
    }


if __name__ == "__main__":
    main()
