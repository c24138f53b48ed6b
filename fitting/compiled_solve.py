"""The compiled least-squares solves of the sample fits (`fitting.fitter`): the residuals of
a loss on a padded sample set, the JAX and optimistix local solves with their coarse phase,
the diagnostics at the optimum, and the batched solve of a group of sets (`run_lsq`).

A solve is described by one `SolveSettings` (model parametrization, loss, solver, step
limit, coarse stride), the key of its compiled program together with the shapes of its
inputs; `SOLVES` keeps the compiled programs for the process (and JAX's persistent cache
on disk, where enabled).
"""

from __future__ import annotations

import dataclasses
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental.layout import Layout, with_layout_constraint

from common.aot_cache import AotCache
from fitting.lm import LevenbergMarquardt, Normal, least_squares, normal_equations, uncertainty
from fitting.losses import all_losses, loss_weights, transform, weighted_residuals
from fitting.parametrize import Parametrization
from fitting.solvers import optimistix_solver, termination_code

COARSE_MIN_SAMPLES = 2048  # the coarse phase's subsample keeps at least this many samples
COARSE_FTOL = 1e-4  # relative tolerance of the coarse phase (the fine phase converges fully)
VECTOR_SAMPLES = 8192  # solves are vectorised side by side until they hold this many samples


@dataclasses.dataclass(frozen=True, kw_only=True)
class SolveSettings:
    """What a fit's solves share: the model's `param`etrization, the optimised `loss`
    (`fitting.losses.LOSSES`), the `solver` (`fitting.solvers.SOLVERS`), its `max_steps`,
    the `coarse` stride (`coarse_stride`; 1: no coarse phase), the `starts` per set and the
    `seed` of the random starts, the rescue rounds and nlopt's stochastic methods."""

    param: Parametrization
    loss: str
    solver: str
    max_steps: int
    coarse: int = 1
    starts: int = 1
    seed: int = 0


class FitData(NamedTuple):
    """Padded sample arrays with a leading batch axis: `wi, wo, value (B, N, 3)`,
    `weight (B, N)`; padding samples have weight 0 and directions `+z`. Host (NumPy) arrays,
    sliced into groups on the host; the compiled solves take them (or one set of them)."""

    wi: np.ndarray
    wo: np.ndarray
    value: np.ndarray
    weight: np.ndarray


_SOA = Layout(major_to_minor=(1, 0))


def model_values(param: Parametrization, y, wi, wo):
    """The model's values `(N, 3)` at the samples, evaluated in component-major memory order.

    XLA:CPU keeps `(N, 3)` arrays row-major, so every `v[..., k]` the model takes is a
    stride-3 access and the fused loops stay scalar. Constraining the directions and the
    result to component-major layout (each component contiguous) lets the loops vectorise:
    the residuals and their Jacobian take about half the time (`benchmarks/bench_fit.py`).
    """
    wi = with_layout_constraint(wi, _SOA)
    wo = with_layout_constraint(wo, _SOA)
    return with_layout_constraint(param.build(y).eval(wi, wo), _SOA)


class LossData(NamedTuple):
    """One sample set prepared for one loss, split into `K` chunks (leading axis): the
    directions `wi, wo (K, N/K, 3)`, the loss-transformed data `target (K, N/K, 3)` and
    the normalised loss weights `loss_weight (K, N/K)` (`fitting.losses.loss_weights`).
    Chunk `k` holds samples `k, k + K, k + 2K, ...`: each chunk is a subsample of the whole."""

    wi: jax.Array
    wo: jax.Array
    target: jax.Array
    loss_weight: jax.Array


def loss_data(loss: str, data: FitData, chunks: int) -> LossData:
    """`LossData` of one set's (unbatched) `FitData`."""
    wi, wo, value, weight = data
    arrays = (wi, wo, transform(loss, value, wi[:, 2]), loss_weights(loss, value, weight))

    def split(a):
        return jnp.swapaxes(a.reshape((a.shape[0] // chunks, chunks) + a.shape[1:]), 0, 1)

    return LossData(*map(split, arrays))


def residual_fn(param: Parametrization, loss: str):
    """Residuals `(y, chunk) -> (n * 3,)` of one `LossData` chunk."""
    def fn(y, chunk: LossData):
        model_value = model_values(param, y, chunk.wi, chunk.wo)
        return weighted_residuals(transform(loss, model_value, chunk.wi[:, 2]), chunk.target,
                                  chunk.loss_weight)

    return fn


def every_chunk(fn):
    """Residuals of every chunk of a `LossData`, concatenated."""
    return lambda y, chunks: jax.vmap(fn, in_axes=(None, 0))(y, chunks).ravel()


def diagnostics(param: Parametrization, y, normal: Normal, data: FitData):
    """The natural parameters (clipped into their domains), all losses, and the
    Jacobian-based uncertainty and rank, at the optimum `y` whose normal equations (on every
    sample) are `normal`."""
    wi, wo, value, weight = data
    _, dx_dy = jax.jvp(param.natural, (y,), (jnp.ones_like(y),))  # a diagonal map
    sigma, rank = uncertainty(normal, 3.0 * jnp.sum(weight > 0), dx_dy)
    model_value = model_values(param, y, wi, wo)
    losses = all_losses(model_value, value, wi[:, 2], weight)
    return param.clipped_natural(y), losses, sigma, rank


def local_solve(fn, solver_name: str, max_steps: int, coarse: bool):
    """`(y0, chunks) -> (y, steps, result code, Normal at y)` for a JAX or optimistix solver
    name, with a coarse phase on the first chunk when `coarse` (see `fitting.lm`)."""
    if solver_name == "lm":
        solver = LevenbergMarquardt(max_steps=max_steps, coarse=coarse)
        return lambda y0, chunks: least_squares(fn, solver, y0, chunks)
    import optimistix as optx  # only for these solvers: half a second to import

    every = every_chunk(fn)
    fine_solver = optimistix_solver(solver_name)
    coarse_solver = optimistix_solver(solver_name, rtol=COARSE_FTOL)

    def run(solver, y0, chunks):
        # Residuals scaled to unit `Σr²` at the start: the losses are means of order 1e-3
        # and below, at which BFGS' identity start Hessian and line search stall (the
        # least-squares solvers are invariant to the scale).
        r0 = every(y0, chunks)
        scale = jax.lax.rsqrt(jnp.maximum(r0 @ r0, 1e-30))
        sol = optx.least_squares(lambda y, c: every(y, c) * scale, solver, y0, args=chunks,
                                 max_steps=max_steps, throw=False)
        return sol.value, sol.stats["num_steps"], termination_code(sol.result)

    def solve(y0, chunks):
        steps0 = 0
        if coarse:
            first = jax.tree_util.tree_map(lambda a: a[:1], chunks)
            y0, steps0, _ = run(coarse_solver, y0, first)
        y, steps, code = run(fine_solver, y0, chunks)
        count = jax.tree_util.tree_leaves(chunks)[0].shape[0]
        return y, steps + steps0, code, normal_equations(fn, y, chunks, count)

    return solve


def coarse_stride(size: int) -> int:
    """Chunk count `K` for a padded size: the coarse phase runs on every `K`-th sample, `K`
    the largest power of two that leaves it `COARSE_MIN_SAMPLES` (1: no coarse phase)."""
    k = 1
    while size % (2 * k) == 0 and size // (2 * k) >= COARSE_MIN_SAMPLES:
        k *= 2
    return k


def lanes_for(size: int, count: int) -> int:
    """How many solves of `size` samples run side by side (vectorised) in a batched map:
    enough to give the vector loops `VECTOR_SAMPLES` samples, at most `count`; larger
    problems run one after the other, each to its own convergence."""
    return max(1, min(count, VECTOR_SAMPLES // size))


def _map(f, xs, lanes: int):
    """`jax.lax.map` with `lanes` solves vectorised side by side (a plain loop for 1)."""
    return jax.lax.map(f, xs, batch_size=lanes if lanes > 1 else None)


class SolveOutput(NamedTuple):
    """The best start's result of each set (leading axis: the set): unconstrained `y (P,)`,
    natural values `natural (P,)` (clipped into their domains), the optimised loss
    `objective` (inf when every start failed), the `steps`, the solver's result `code`, every
    loss (`losses`, a dict), the uncertainty `sigma (P,)` of the natural values and the
    Jacobian's numerical `rank`."""

    y: np.ndarray
    natural: np.ndarray
    objective: np.ndarray
    steps: np.ndarray
    code: np.ndarray
    losses: dict
    sigma: np.ndarray
    rank: np.ndarray


def make_lsq(settings: SolveSettings):
    """The solve of a group of `G` sets: `(y0s (G, S, P), FitData of G sets) ->`
    `SolveOutput` of the `G` sets, from `S` starts each, jit-compiled."""
    param, loss, chunks = settings.param, settings.loss, settings.coarse
    fn = residual_fn(param, loss)
    solve = local_solve(fn, settings.solver, settings.max_steps, coarse=chunks > 1)

    def one_start(y0, prepared):
        y, steps, code, normal = solve(y0, prepared)
        finite = jnp.all(jnp.isfinite(y)) & jnp.isfinite(normal.cost)
        return y, jnp.where(finite, normal.cost, jnp.inf), steps, code, normal

    def one_set(y0s, data):
        prepared = loss_data(loss, data, chunks)
        size = data.weight.shape[0]
        ys, objs, steps, codes, normals = _map(
            lambda y0: one_start(y0, prepared), y0s, lanes_for(size, y0s.shape[0]))
        best = jnp.argmin(objs)
        normal = jax.tree_util.tree_map(lambda a: a[best], normals)
        natural, losses, sigma, rank = diagnostics(param, ys[best], normal, data)
        return SolveOutput(ys[best], natural, objs[best], steps[best], codes[best], losses,
                           sigma, rank)

    def group(y0s, data):
        if y0s.shape[0] == 1:
            first = jax.tree_util.tree_map(lambda a: a[0], data)
            return jax.tree_util.tree_map(lambda a: a[None], one_set(y0s[0], first))
        return jax.vmap(one_set)(y0s, data)

    return jax.jit(group)


SOLVES = AotCache("fit")  # the compiled solves and nlopt objectives, by their keys


def clear_cache() -> None:
    """Forget every compiled solve (for measuring compile times)."""
    SOLVES.clear()


def run_lsq(settings: SolveSettings, y0s, data: FitData) -> tuple:
    """Solve every set of the batch with the compiled solve of a group of `lanes_for` sets
    side by side (one set for large problems): the compile depends on the model, loss,
    solver, size class and starts, and on the number of sets only while it is below the
    group size. The batch is padded to whole groups by repeating its last set; groups are
    dispatched without waiting. Host arrays in and out (no small compiles around the solve).

    **Returns:** `(SolveOutput of NumPy arrays, compile seconds, run seconds)`."""
    batch = y0s.shape[0]
    lanes = lanes_for(data.weight.shape[1] * y0s.shape[1], batch)
    groups = -(-batch // lanes)
    pad = groups * lanes - batch

    def part(a, g):
        a = np.asarray(a, np.float32)
        rows = a[g * lanes : (g + 1) * lanes]
        return np.concatenate([rows, np.repeat(a[-1:], pad, axis=0)]) if len(rows) < lanes \
            else rows

    first = (part(y0s, 0), jax.tree_util.tree_map(lambda a: part(a, 0), data))
    key = ("lsq", settings.param.spec.name, settings.loss, settings.solver,
           settings.max_steps, settings.coarse, first[0].shape, first[1].wi.shape)
    compiled, t_compile = SOLVES.compiled(key, lambda: make_lsq(settings), *first)
    t0 = time.perf_counter()
    outs = [compiled(part(y0s, g), jax.tree_util.tree_map(lambda a, g=g: part(a, g), data))
            for g in range(groups)]
    out = jax.tree_util.tree_map(
        lambda *parts: np.concatenate([np.asarray(p) for p in parts])[:batch], *outs)
    return out, t_compile, time.perf_counter() - t0
