"""A compact Levenberg-Marquardt solver in pure JAX, for small parameter counts.

Madsen, Nielsen & Tingleff (2004), "Methods for non-linear least squares problems",
algorithm 3.16, with Marquardt's diagonal scaling: each step solves
`(JᵀJ + μ D) h = -Jᵀr`, `D = diag(JᵀJ)` (floored), the gain ratio `ρ` updates `μ` by
Nielsen's rule. The residuals and the Jacobian come from one `jax.linearize` and a `vmap` of
its JVP over the `P` unit vectors (forward mode: `P` is small, the residual count large).

Why not only optimistix' `LevenbergMarquardt`? On our problems (P <= 7, 60,000 residuals)
it needs several times more steps and work per step (it solves the augmented QR system and
counts rejected steps) — see `benchmarks/bench_fit.py`. Both are offered (`lm`, `optx-lm`).

Stops when both the actual and the predicted relative decrease of `Σr²` over an accepted
step are below `ftol` (MINPACK's test), the step is below `xtol · (|y| + xtol)`, the gradient's max-norm is below `gtol`, or after `max_steps`.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

CONVERGED, MAX_STEPS = 0, 1


class LMState(NamedTuple):
    y: jax.Array
    r: jax.Array
    cost: jax.Array
    jtj: jax.Array
    g: jax.Array
    mu: jax.Array
    nu: jax.Array
    step: jax.Array
    done: jax.Array


def linearize(fn, y, args):
    """Residuals `fn(y, args)` and their Jacobian `(M, P)`, from one forward pass."""
    r, jvp = jax.linearize(lambda z: fn(z, args), y)
    jac = jax.vmap(jvp, out_axes=1)(jnp.eye(y.shape[0], dtype=y.dtype))
    return r, jac


def levenberg_marquardt(fn, y0, args, *, max_steps=200, ftol=1e-7, xtol=1e-7, gtol=1e-12,
                        tau=1e-3):
    """Minimise `Σ fn(y, args)²` from `y0`.

    **Returns:** `(y, num_steps, code)`, `code` 0 when a tolerance was met, 1 at `max_steps`.
    Non-finite trial points are rejected like uphill steps, so `y` stays finite.
    """
    r, jac = linearize(fn, y0, args)
    jtj = jac.T @ jac
    state = LMState(
        y=y0, r=r, cost=jnp.sum(r * r), jtj=jtj, g=jac.T @ r,
        mu=tau * jnp.max(jnp.diag(jtj)), nu=jnp.asarray(2.0, y0.dtype),
        step=jnp.asarray(0), done=jnp.asarray(False),
    )
    eye = jnp.eye(y0.shape[0], dtype=y0.dtype)

    def cond(s):
        return (~s.done) & (s.step < max_steps)

    def body(s):
        d = jnp.maximum(jnp.diag(s.jtj), 1e-12 * jnp.max(jnp.diag(s.jtj)) + 1e-30)
        h = jnp.linalg.solve(s.jtj + s.mu * d * eye, -s.g)
        small_step = jnp.linalg.norm(h) <= xtol * (jnp.linalg.norm(s.y) + xtol)
        y_new = s.y + h
        r_new, jac_new = linearize(fn, y_new, args)
        cost_new = jnp.sum(r_new * r_new)
        predicted = jnp.dot(h, s.mu * d * h - s.g)  # 2 (L(0) - L(h)) of the MNT gain ratio
        rho = (s.cost - cost_new) / jnp.where(predicted > 0, predicted, 1e-30)
        accept = jnp.isfinite(cost_new) & (cost_new < s.cost) & jnp.all(jnp.isfinite(h))
        jtj_new = jac_new.T @ jac_new
        g_new = jac_new.T @ r_new
        rel_drop = (s.cost - cost_new) / jnp.maximum(s.cost, 1e-30)
        mu_acc = s.mu * jnp.maximum(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
        rel_predicted = predicted / jnp.maximum(s.cost, 1e-30)
        converged = small_step | (accept & (
            ((rel_drop < ftol) & (rel_predicted < ftol)) | (jnp.max(jnp.abs(g_new)) < gtol)))
        pick = lambda a, b: jnp.where(accept, a, b)  # noqa: E731
        return LMState(
            y=pick(y_new, s.y), r=pick(r_new, s.r), cost=pick(cost_new, s.cost),
            jtj=pick(jtj_new, s.jtj), g=pick(g_new, s.g),
            mu=pick(mu_acc, s.mu * s.nu), nu=pick(jnp.asarray(2.0, s.nu.dtype), 2.0 * s.nu),
            step=s.step + 1, done=converged | (s.cost == 0),
        )

    final = jax.lax.while_loop(cond, body, state)
    code = jnp.where(final.done, CONVERGED, MAX_STEPS)
    return final.y, final.step, code
