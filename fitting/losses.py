"""Fitting losses. Every fit reports all of them, whichever one it optimised.

Notation: sample `j` has light and viewer directions `wi_j`, `wo_j`, measured RGB value
`d_j` (1/sr), model value `m_j`, and solid-angle weight `w_j` (sr², so that `Σ_j w_j g_j`
approximates `∫∫ g dωi dωo`); `c_j = cos θi_j`. Sums run over samples and the 3 channels.

| name | metric | reference |
| --- | --- | --- |
| `l2cos` | `Σ w (m c - d c)² / (3 Σ w)` | cosine-weighted L2, Ngan et al. 2005 |
| `log` | `Σ w (log(1 + m c) - log(1 + d c))² / (3 Σ w)` | Löw et al. 2012 |
| `rel` | `Σ w (m - d)² / Σ w d²` | relative L2 (squared) |
| `cbrt` | `Σ w (∛(m c) - ∛(d c))² / (3 Σ w)` | cube-root metric (perceptual compression of the dynamic range) |

Each is a weighted mean of squared residuals, so least-squares solvers minimise it through
`residuals(name, ...)`: `loss = Σ r²` exactly.
"""

from __future__ import annotations

import jax.numpy as jnp

LOSSES = ("l2cos", "log", "rel", "cbrt")


def _cbrt(x):
    """Cube root with a finite gradient at 0 (the cube-root metric's only singular point)."""
    ok = x > 1e-12
    return jnp.where(ok, jnp.cbrt(jnp.where(ok, x, 1.0)), x * 1e8)


def transform(name: str, f, cos_i):
    """The loss' transform of BRDF values `f (N, 3)` at samples with `cos θi = cos_i (N,)`:
    the quantity whose weighted squared differences the loss sums (`rel`: `f` itself)."""
    c = cos_i[..., None]
    if name == "rel":
        return f
    if name == "l2cos":
        return f * c
    if name == "log":
        return jnp.log1p(f * c)
    if name == "cbrt":
        return _cbrt(f * c)
    raise ValueError(f"unknown loss {name!r}; known: {', '.join(LOSSES)}")


def loss_weights(name: str, data_value, weight):
    """Per-sample weights `(N,)` with the loss' normalisation folded in, so that
    `loss = Σ_j Σ_channels w'_j (T(m) - T(d))²`: `w / (3 Σ w)`, or `w / Σ w d²` for `rel`."""
    if name == "rel":
        total = jnp.sum(weight[:, None] * data_value**2)
    else:
        total = 3.0 * jnp.sum(weight)
    return weight / jnp.maximum(total, 1e-30)


def weighted_residuals(model_t, data_t, loss_weight):
    """Residual vector `(N * 3,)` from transformed model and data values and `loss_weights`."""
    return ((model_t - data_t) * jnp.sqrt(loss_weight)[:, None]).ravel()


def residuals(name: str, model_value, data_value, cos_i, weight):
    """Residual vector `(N * 3,)` whose squared norm is the loss `name`."""
    return weighted_residuals(transform(name, model_value, cos_i),
                              transform(name, data_value, cos_i),
                              loss_weights(name, data_value, weight))


def loss(name: str, model_value, data_value, cos_i, weight):
    """The loss `name` (see the module table)."""
    r = residuals(name, model_value, data_value, cos_i, weight)
    return jnp.sum(r * r)


def all_losses(model_value, data_value, cos_i, weight) -> dict:
    """Every loss of the module table, as a dict of scalars."""
    return {name: loss(name, model_value, data_value, cos_i, weight) for name in LOSSES}
