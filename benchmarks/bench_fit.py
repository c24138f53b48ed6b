"""Fitting speed: the project's batched JAX fit against SciPy on a hand-written NumPy model.

Same samples (20,000 `eval`-mode samples of Mitsuba's GGX `roughconductor`), same model
(`ggx`: GGX, separable Smith, Schlick Fresnel; 4 parameters), same loss (`log`), same
unconstrained coordinates (log alpha, logit f0) and the same starting point, in one run:

- (a) one fit: `fitting.fit(..., solver="lm", starts=1)` against
  `scipy.optimize.least_squares(method="lm")` with a finite-difference Jacobian (what a user
  writes by hand); times exclude the compile, which is reported separately.
- (b) 64 materials: 64 sequential SciPy fits against one batched `fit_batch`, the batched
  time **including** its compile.

Prints one JSON object. Targets: (a) >= 5x faster at equal or lower loss; (b) >= 20x.
"""

from __future__ import annotations

import json
import time

import numpy as np
from scipy.optimize import least_squares

from fitting import measure_eval, plans
from fitting.fit import clear_cache, fit, fit_batch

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


def main():
    plan = plans.uniform(COUNT, seed=0)
    one = measure_eval(conductor(5), plan)
    y0 = np.array([np.log(0.1), 0.0, 0.0, 0.0])  # the registry defaults: alpha 0.1, f0 0.5

    clear_cache()
    ours = fit("ggx", one, loss="log", solver="lm", starts=1)
    ours_again = fit("ggx", one, loss="log", solver="lm", starts=1)  # compiled: run only
    scipy_time, scipy_loss, _ = scipy_fit(one, y0)

    sets = [measure_eval(conductor(i), plan) for i in range(64)]
    clear_cache()
    t0 = time.perf_counter()
    batched = fit_batch("ggx", sets, loss="log", solver="lm", starts=1)
    batch_time = time.perf_counter() - t0
    scipy_total, scipy_losses = 0.0, []
    for s in sets:
        t, loss, _ = scipy_fit(s, y0)
        scipy_total += t
        scipy_losses.append(loss)
    ours_losses = [r.value for r in batched]

    result = {
        "benchmark": "fit",
        "samples": COUNT,
        "model": "ggx",
        "loss": "log",
        "one_fit": {
            "ours_run_s": ours_again.time_run,
            "ours_compile_s": ours.time_compile,
            "ours_loss": ours_again.value,
            "ours_alpha": ours_again.params["alpha"],
            "scipy_s": scipy_time,
            "scipy_loss": scipy_loss,
            "speedup_excluding_compile": scipy_time / ours_again.time_run,
            "target": 5.0,
            "loss_not_worse": ours_again.value <= scipy_loss * (1 + 1e-3),
        },
        "batch_64": {
            "ours_total_s_including_compile": batch_time,
            "ours_compile_s": batched[0].time_compile,
            "scipy_total_s": scipy_total,
            "speedup_including_compile": scipy_total / batch_time,
            "target": 20.0,
            "ours_median_loss": float(np.median(ours_losses)),
            "scipy_median_loss": float(np.median(scipy_losses)),
            "ours_not_worse_fraction": float(np.mean(
                np.asarray(ours_losses) <= np.asarray(scipy_losses) * (1 + 1e-3))),
        },
    }
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
