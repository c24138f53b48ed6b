"""The nlopt stage of a sample fit (`fitting.fitter`): each sample set's loss and gradient
as one compiled function, minimised by an nlopt algorithm (`fitting.solvers.SOLVERS`) in
the parametrization's search box, from the starts a fit gives it.

nlopt runs on the host and calls the compiled objective once per evaluation; the best point
it evaluated is kept even when it raises (round-off). The fit then polishes the stage's
points with the compiled `lm` solve (`fitting.compiled_solve.run_lsq`), which also yields
the diagnostics: to the last digits after a global method, one step after a local one.
"""

from __future__ import annotations

import dataclasses
import time

import jax
import jax.numpy as jnp
import nlopt
import numpy as np

from fitting.compiled_solve import (
    SOLVES,
    FitData,
    LossData,
    SolveSettings,
    every_chunk,
    loss_data,
    residual_fn,
)
from fitting.parametrize import Parametrization
from fitting.solvers import NLOPT_RESULTS, solver_info

NLOPT_MAXEVAL = 2000


@dataclasses.dataclass(frozen=True, kw_only=True)
class NloptStage:
    """The stage's outcome per set: the best point `y (B, P)`, the objective `evaluations
    (B,)`, nlopt's `statuses` (names of `fitting.solvers.NLOPT_RESULTS`, or `failure: ...`),
    and the seconds spent compiling the objective and running the stage."""

    y: np.ndarray
    evaluations: np.ndarray
    statuses: list[str]
    compile_s: float
    run_s: float


def make_objective(param: Parametrization, loss: str):
    """`(y, LossData) -> (Σ r², ∂/∂y)` of one prepared sample set, jit-compiled."""
    every = every_chunk(residual_fn(param, loss))

    def objective(y, prepared: LossData):
        r = every(y, prepared)
        return jnp.sum(r * r)

    return jax.jit(jax.value_and_grad(objective))


def run_nlopt(settings: SolveSettings, y0, data: FitData) -> NloptStage:
    """The nlopt stage of every set of `data` (global methods: one run from the first
    start `y0[0]`; local ones: a run from every start of `y0 (S, P)`), each set's best
    point kept."""
    param, loss = settings.param, settings.loss
    info = solver_info(settings.solver)
    # each set's LossData is prepared once, not in every objective evaluation
    prepare = jax.jit(lambda d: loss_data(loss, d, 1))
    one = prepare(jax.tree_util.tree_map(lambda a: a[0], data))
    vg, t_compile = SOLVES.compiled(("vg", param.spec.name, loss, one.wi.shape),
                                    lambda: make_objective(param, loss), jnp.asarray(y0[0]),
                                    one)
    lo, hi = param.box()
    t0 = time.perf_counter()
    best_y, evals, statuses = [], [], []
    for b in range(data.wi.shape[0]):
        data_b = prepare(jax.tree_util.tree_map(lambda a, b=b: a[b], data))
        points = y0[:1] if info.is_global else y0
        runs = [_nlopt_run(vg, data_b, info, np.clip(p, lo, hi), lo, hi, settings.seed)
                for p in points]
        y, value, n, status = min(runs, key=lambda r: r[1])
        best_y.append(y)
        evals.append(sum(r[2] for r in runs))
        statuses.append(status)
    return NloptStage(y=np.stack(best_y).astype(np.float32), evaluations=np.array(evals),
                      statuses=statuses, compile_s=t_compile,
                      run_s=time.perf_counter() - t0)


def _nlopt_run(vg, data, info, y0, lo, hi, seed):
    """One nlopt optimisation; returns the best point it evaluated (nlopt loses it when it
    raises, e.g. on round-off), its value, the evaluation count and the status."""
    nlopt.srand(seed)
    opt = nlopt.opt(info.algorithm, y0.size)
    opt.set_lower_bounds(lo)
    opt.set_upper_bounds(hi)
    best = {"y": y0.astype(np.float64), "value": np.inf, "evals": 0}

    def objective(y, grad):
        value, g = vg(jnp.asarray(y, dtype=jnp.float32), data)
        if grad.size:
            grad[:] = np.asarray(g, dtype=np.float64)
        value = float(value)
        best["evals"] += 1
        if np.isfinite(value) and value < best["value"]:
            best.update(y=np.array(y, dtype=np.float64), value=value)
        return value if np.isfinite(value) else 1e30

    opt.set_min_objective(objective)
    if info.algorithm == nlopt.G_MLSL_LDS:
        local = nlopt.opt(nlopt.LD_LBFGS, y0.size)
        local.set_ftol_rel(1e-7)
        opt.set_local_optimizer(local)
    opt.set_maxeval(NLOPT_MAXEVAL)
    opt.set_ftol_rel(1e-7)
    opt.set_xtol_rel(1e-6)
    try:
        opt.optimize(y0.astype(np.float64))
        status = NLOPT_RESULTS.get(opt.last_optimize_result(), "other")
    except nlopt.RoundoffLimited:
        status = "roundoff_limited"
    except (RuntimeError, nlopt.runtime_error) as exc:  # seen from MLSL with L-BFGS
        status = f"failure: {exc}" if str(exc) else "failure"
    return best["y"], best["value"], best["evals"], status
