"""Fitting BRDF models to measurement samples: `fit` and `fit_batch`.

A fit minimises one loss of `fitting.losses` over the model's parameters in unconstrained
coordinates (`fitting.parametrize`), from several starting points, and keeps the best.

**One compiled solve.** For the JAX and optimistix solvers, the solves of every start of
a group of sample sets run in one program, jit-compiled ahead of time once per (model,
loss, solver, sample size class, starts) and cached in memory (and on disk with
`common.compilation_cache`): sample sets are padded with zero-weight samples to a size class
(`size_class`), so the 2nd, 3rd, ... fit of the same shape pays no compile time, however
many sets it has. Small problems are vectorised side by side (`fitting.compiled_solve.lanes_for`
sets per group);
large ones run one after the other, each to its own convergence, since a vectorised loop
runs until its slowest member converges.

**Speed** (`benchmarks/bench_fit.py`): the model is evaluated in component-major memory
order (`_model_values`); the `lm` solver accumulates its normal equations over chunks of
the samples and takes its first steps on one chunk, a strided subsample (`coarse_stride`,
`fitting.lm`); the solves are compiled with XLA:CPU's loop emitters
(`common.compiler_options`), which halve their compile; everything around the compiled solve
is NumPy, so a cold batch compiles nothing else.

**Data in the models' range.** The solves run in float32. Values far outside the range the
models can take (`SCALE_RANGE`, 1/sr) would overflow or underflow there (`1e30` squares to
infinity, `1e-300` rounds to 0) and give a meaningless "successful" fit, so such a set is
fitted as `value / scale`, `scale` a power of two (`data_scale`, exact): the result reports
it (`FitResult.scale`, flag `scaled`), and its parameters describe the scaled data. A fit
whose optimised loss is not finite has status `failed` (`FitResult.failed`).

**Sizes checked first.** `fit_batch` estimates its memory from the starts, parameters,
sample sets and their size (`fit_bytes`) and refuses, before allocating, what cannot fit
(`common.memory`).

The compiled solves are `fitting.compiled_solve`'s; the nlopt solvers run the stage of
`fitting.nlopt_stage` per sample set, polished by the compiled `lm` solve (global methods:
to the last digits; local ones: one step, which also yields the diagnostics).

```python
from fitting import load
from fitting import fit
result = fit("ggx", load("gold.npz"), loss="log", solver="lm", starts=16)
print(result.summary())
```
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections.abc import Sequence
from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import numpy as np

from brdf import ModelSpec
from common import memory
from fitting.compiled_solve import (
    FitData,
    SolveOutput,
    SolveSettings,
    coarse_stride,
    run_lsq,
)
from fitting.losses import LOSSES
from fitting.nlopt_stage import run_nlopt
from fitting.parametrize import Parametrization
from fitting.result import FitResult
from fitting.solvers import solver_info
from fitting.summary import bihemispherical_reflectance
from fitting.termination import Termination, converged

if TYPE_CHECKING:
    from fitting.samples import Samples

START_LOGIT_SPAN = 3.0  # random starts draw logistic coordinates from [-3, 3]
RESCUE_ROUNDS = 3  # at most this many rescue rounds for parameters stuck on a bound
SCALE_RANGE = (2.0**-40, 2.0**40)  # largest values (1/sr) fitted as they are; else scaled
START_BYTES_PER_PARAM = 16  # host starting points: float64 draws and their float32 copy
SOLVE_BYTES_PER_START = 8  # per float of every start's outputs (y, JᵀJ, Jᵀr, ...), kept twice
SAMPLE_BYTES = 160  # per padded sample and set: FitData, LossData, model values, residuals


def size_class(n: int, minimum: int = 64) -> int:
    """The padded size for `n` samples: the smallest `2^k · {1, 5/4, 3/2, 7/4}` >= `n`
    (from `minimum`, a power of two >= 8): four classes per octave keep the padding, which
    costs compute in every step, below 25 % (20,000 samples pad to 20,480), and every class
    is divisible by the powers of two `coarse_stride` picks."""
    size = minimum
    while size < n:
        size += 1 << (size.bit_length() - 3)
    return size


def data_scale(samples: Samples) -> float:
    """The power of two the fit divides `samples.value` by: 1 when the largest value lies in
    `SCALE_RANGE`; else the one that brings the samples' bihemispherical reflectance
    (`fitting.summary.bihemispherical_reflectance`, largest channel) into `(1/4, 1/2]`, a
    physically plausible level that every model can reach (the largest value into `(1/2, 1]`
    when the weights give no reflectance)."""
    top = float(np.max(samples.value))
    lo, hi = SCALE_RANGE
    if top == 0.0 or lo <= top <= hi:
        return 1.0
    rho = float(np.max(bihemispherical_reflectance(samples)))
    level, target = (rho, 0.5) if rho > 0 and math.isfinite(rho) else (top, 1.0)
    return 2.0 ** math.ceil(math.log2(level / target))


def _pad(samples: Samples, size: int, scale: float = 1.0):
    n = len(samples)
    pad = size - n
    up = np.tile(np.array([[0.0, 0.0, 1.0]], np.float32), (pad, 1))
    value = (samples.value / scale).astype(np.float32)  # divided in float64: exact
    return (
        np.concatenate([samples.wi.astype(np.float32), up]),
        np.concatenate([samples.wo.astype(np.float32), up]),
        np.concatenate([value, np.zeros((pad, 3), np.float32)]),
        np.concatenate([samples.weight.astype(np.float32), np.zeros(pad, np.float32)]),
    )


def stack_samples(sets: Sequence[Samples], size: int,
                  scales: Sequence[float] | None = None) -> FitData:
    """Pad every sample set to `size` (its values divided by its scale, default 1) and stack
    them into a `FitData` batch."""
    scales = [1.0] * len(sets) if scales is None else scales
    cols = list(zip(*[_pad(s, size, c) for s, c in zip(sets, scales, strict=True)],
                    strict=True))
    return FitData(*[np.stack(c) for c in cols])


def fit_bytes(num_params: int, starts: int, size: int, batch: int) -> float:
    """Estimated peak memory of `fit_batch` in bytes: the host starting points, every
    start's solve outputs (`P² + 4P + 8` floats each) and the padded sample sets (the
    constants above)."""
    p = num_params
    return (starts * p * START_BYTES_PER_PARAM
            + batch * starts * (p * p + 4 * p + 8) * SOLVE_BYTES_PER_START
            + batch * size * SAMPLE_BYTES)


def _positive_int(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
        raise ValueError(f"{name}: must be a positive integer, got {value!r}")
    return int(value)


def check_fittable(samples: Samples, name: str) -> None:
    """Raise a clear `ValueError` when a sample set carries nothing to fit."""
    if len(samples) == 0:
        raise ValueError(f"{name}: the sample set is empty")
    if not np.any(samples.weight > 0):
        raise ValueError(f"{name}: every sample has weight 0")
    if not np.any(samples.value > 0):
        raise ValueError(f"{name}: all sample values are zero; there is nothing to fit")


def random_points(param: Parametrization, rng: np.random.Generator, shape: tuple) -> np.ndarray:
    """`shape + (P,)` unconstrained points drawn uniformly from the search box, float32:
    logistic coordinates from `[-3, 3]`, log coordinates over the whole range (log-uniform
    roughness and exponents)."""
    lo, hi = param.box()
    logistic = (lo == -hi)
    lo = np.where(logistic, -START_LOGIT_SPAN, lo)
    hi = np.where(logistic, START_LOGIT_SPAN, hi)
    return rng.uniform(lo, hi, size=tuple(shape) + (param.size,)).astype(np.float32)


def initial_points(param: Parametrization, starts: int, seed: int, init: dict | None = None):
    """`(starts, P)` unconstrained starting points: the first is `init` (or the model's
    defaults); the others are `random_points` of the generator seeded with `seed`."""
    first = param.pack({**param.spec.defaults(), **(init or {})}).astype(np.float32)
    rest = random_points(param, np.random.default_rng(seed), (max(starts - 1, 0),))
    return np.concatenate([first[None], rest])


# -------------------------------------------------------------------------------------------
# public API
# -------------------------------------------------------------------------------------------


def fit(model: str | ModelSpec, samples: Samples, **options) -> FitResult:
    """Fit one model to one sample set; the options are those of `fit_batch`."""
    return fit_batch(model, [samples], **options)[0]


def fit_batch(
    model: str | ModelSpec,
    sample_sets: Sequence[Samples],
    *,
    loss: str = "log",
    solver: str = "lm",
    starts: int = 8,
    seed: int = 0,
    max_steps: int = 256,
    init: dict | None = None,
    size: int | None = None,
    coarse: int | None = None,
) -> list[FitResult]:
    """Fit `model` to every sample set in one compiled, batched solve.

    **Arguments:**

    - `model`: a registry name (`"ggx+lambert"`) or a `brdf.ModelSpec`.
    - `sample_sets`: the `Samples` to fit (each gets its own parameters).
    - `loss`: the optimised loss, one of `fitting.losses.LOSSES`.
    - `solver`: a name of `fitting.solvers.SOLVERS`.
    - `starts`: number of starting points per set (the best result is kept).
    - `seed`: seed of the random starts, of the re-drawn coordinates of the rescue rounds
      (up to `RESCUE_ROUNDS` for results with a parameter on a bound), and of nlopt's
      stochastic methods.
    - `max_steps`: step limit of the optimistix solvers.
    - `init`: natural parameter values for the first start (defaults: the model's).
    - `size`: padded sample count (default `size_class` of the largest set).
    - `coarse`: the JAX and optimistix solvers first converge loosely on every `coarse`-th
      sample, then fully on all of them (the fine phase's criteria decide convergence, so
      the result is that of the full data). Default `coarse_stride(size)`; 1 turns it off;
      it must divide `size`.

    **Returns:** one `FitResult` per sample set, in order.
    """
    if loss not in LOSSES:
        raise ValueError(f"unknown loss {loss!r}; known: {', '.join(LOSSES)}")
    info = solver_info(solver)
    starts = _positive_int("starts", starts)
    max_steps = _positive_int("max_steps", max_steps)
    if not sample_sets:
        raise ValueError("sample_sets: nothing to fit (an empty list)")
    param = Parametrization.of(model)
    names = [s.meta.get("source", f"sample set {i}") for i, s in enumerate(sample_sets)]
    for s, name in zip(sample_sets, names, strict=True):
        check_fittable(s, str(name))
    size = size or size_class(max(len(s) for s in sample_sets))
    memory.check(fit_bytes(param.size, starts, size, len(sample_sets)),
                 f"fitting {param.spec.name} to {len(sample_sets)} sample set(s) of {size} "
                 f"samples from {starts} starts")
    scales = [data_scale(s) for s in sample_sets]
    data = stack_samples(sample_sets, size, scales)
    batch = len(sample_sets)
    y0 = initial_points(param, starts, seed, init)
    settings = SolveSettings(param=param, loss=loss, solver=solver, max_steps=max_steps,
                             starts=starts, seed=seed)

    if info.library in ("jax", "optimistix"):
        coarse = coarse_stride(size) if coarse is None else coarse
        if coarse < 1 or size % coarse:
            raise ValueError(f"coarse = {coarse} must be a positive divisor of the padded "
                             f"sample count {size}")
        settings = dataclasses.replace(settings, coarse=coarse)
        out, t_compile, t_run = _solve_and_rescue(settings, y0, data)
        evals = np.zeros(batch, dtype=int)
        statuses = [Termination(int(c)).name for c in out.code]
    else:
        stage = run_nlopt(settings, y0, data)
        polish = dataclasses.replace(settings, solver="lm",
                                     max_steps=max_steps if info.is_global else 1)
        out, t_compile, t_polish = run_lsq(polish, stage.y[:, None, :], data)
        t_compile, t_run = t_compile + stage.compile_s, stage.run_s + t_polish
        evals, statuses = stage.evaluations, stage.statuses

    results = []
    for b, samples in enumerate(sample_sets):
        one = jax.tree_util.tree_map(lambda a, b=b: a[b], out)
        results.append(_result(settings, samples, one, source=names[b], y0=y0,
                               evals=int(evals[b]), status=statuses[b], t_compile=t_compile,
                               t_run=t_run / batch, batch=batch, scale=scales[b]))
    return results


def _solve_and_rescue(settings: SolveSettings, y0, data: FitData):
    """The compiled solve of every set from the starts `y0 (S, P)`, then up to
    `RESCUE_ROUNDS` rescue rounds (`_rescue_saturated`) for the sets whose best result has a
    coordinate on a bound. Returns `(SolveOutput, compile seconds, run seconds)`."""
    batch = data.wi.shape[0]
    y0s = np.broadcast_to(y0, (batch,) + y0.shape)
    out, t_compile, t_run = run_lsq(settings, y0s, data)
    for round_index in range(RESCUE_ROUNDS):
        saturated = settings.param.saturated(out.y)
        if not saturated.any():
            break
        rng = np.random.default_rng([settings.seed, round_index + 1])
        out, t_rescue = _rescue_saturated(settings, data, out, saturated, rng)
        t_run += t_rescue
    return out, t_compile, t_run


def _rescue_saturated(settings: SolveSettings, data: FitData, out: SolveOutput, saturated,
                      rng: np.random.Generator):
    """One rescue round for the sets whose best result has a coordinate on a bound.

    A logistic or log coordinate that runs off to a bound has a vanishing gradient, so a
    local solver cannot come back even when the optimum lies inside (a conductor's edge tint
    is the typical case). The round starts `starts` solves per set from its best point with
    the `saturated (B, P)` coordinates re-drawn (`random_points` of `rng`, which the caller
    seeds from the user's seed and the round's index, so that rounds differ and the fit is
    reproducible). The same compiled solve runs it (every set, for the same shapes), and each
    set keeps the better of its two results. Returns the merged outputs and the run time.
    """
    draws = random_points(settings.param, rng, (saturated.shape[0], settings.starts))
    y_new = np.where(saturated[:, None, :], draws, out.y[:, None, :])
    second, _, t_run = run_lsq(settings, y_new, data)
    better = second.objective < out.objective

    def merge(a, b):
        mask = better.reshape(better.shape + (1,) * (np.ndim(a) - 1))
        return np.where(mask, b, a)

    return jax.tree_util.tree_map(merge, out, second), t_run


def _result(settings: SolveSettings, samples: Samples, out: SolveOutput, *, source, y0,
            evals: int, status: str, t_compile: float, t_run: float, batch: int,
            scale: float = 1.0) -> FitResult:
    """The `FitResult` of one set from its `SolveOutput` row (and `evals` objective
    evaluations of an nlopt stage, counted into the iterations); the set was fitted as
    `value / scale`."""
    param, loss = settings.param, settings.loss
    flags = []
    y, natural = out.y, param.split(out.natural)
    rank = int(out.rank)
    if scale != 1.0:
        flags.append(f"scaled: fitted to value / 2^{round(math.log2(scale))}; its largest "
                     f"value lies outside [2^-40, 2^40] 1/sr")
    finite = (np.isfinite(out.objective) and np.isfinite(out.losses[loss])
              and np.all(np.isfinite(out.natural)))
    if not finite:
        flags.append("nonfinite: every start failed; parameters are the first start's")
        y = y0[0]
        natural = param.split(param.clipped_natural(jnp.asarray(y)))
        status = "failed"
    if rank < param.size or np.count_nonzero(samples.weight > 0) * 3 < param.size:
        flags.append(f"underdetermined: Jacobian rank {rank} < {param.size} parameters")
    return FitResult(
        model=param.spec.name,
        params={k: v.tolist() for k, v in natural.items()},
        losses={k: float(v) for k, v in out.losses.items()},
        loss=loss,
        solver=settings.solver,
        iterations=int(out.steps) + evals,
        status=status,
        converged=converged(status),
        time_compile=t_compile,
        time_run=t_run,
        on_bound=param.on_bound(y),
        uncertainty={k: v.tolist() for k, v in param.split(out.sigma).items()},
        flags=flags,
        num_samples=len(samples),
        starts=settings.starts,
        batch_size=batch,
        source=str(source),
        scale=float(scale),
    )
