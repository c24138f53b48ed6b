"""Direction geometry in the local shading frame.

**Conventions** (DESIGN.md): the shading normal is `+z`; `wi` points towards the light, `wo`
towards the viewer, both away from the surface; arrays are `(..., 3)`. Angles are in radians.
Every function here is pure JAX, broadcasts over leading axes and is safe under `jax.grad`
(no `0/0` on the degenerate inputs that the models meet).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

TINY = 1e-30


def dot(a, b):
    """Dot product over the last axis: `(..., 3), (..., 3) -> (...)`.

    Written out by component rather than as `sum(a * b, -1)`: XLA on CPU fuses the three
    products into the surrounding element-wise loop, where a reduction over an axis of
    length 3 becomes a separate, unvectorised kernel (7x slower on 10⁶ pairs).
    """
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def cos_theta(w):
    """Cosine of the polar angle of `w` (its z component)."""
    return w[..., 2]


def safe_sqrt(x):
    """`sqrt(max(x, 0))` with a finite gradient at 0 (the gradient there is taken as 0)."""
    positive = x > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, x, 1.0)), 0.0)


def normalize(v):
    """`v / |v|`; a zero vector maps to `+z` with a finite gradient (double-`where`).

    A `v` that is already unit to working precision (`| |v|² - 1 | <= 8 ε`) is returned
    unchanged: rescaling it would only add rounding, which the cancellation in `wi + wo` at
    `wi ≈ -wo` amplifies by orders of magnitude. The gradient is that of `v / |v|` everywhere.
    """
    n2 = dot(v, v)
    ok = n2 > TINY
    up = jnp.array([0.0, 0.0, 1.0], dtype=v.dtype)
    safe = jnp.where(ok[..., None], v, up)
    scale = jax.lax.rsqrt(dot(safe, safe))
    # Value 1, derivative that of `scale`, where `v` is unit already.
    unit_scale = 1.0 + (scale - jax.lax.stop_gradient(scale))
    is_unit = jnp.abs(n2 - 1.0) <= 8 * jnp.finfo(v.dtype).eps
    unit = safe * jnp.where(is_unit, unit_scale, scale)[..., None]
    return jnp.where(ok[..., None], unit, up)


def reflect(w, n):
    """Mirror `w` about the unit vector `n`: `2 (w·n) n - w` (both point away from the surface)."""
    return 2.0 * dot(w, n)[..., None] * n - w


def spherical_direction(sin_theta, cos_theta_, phi):
    """Unit vector from polar angle (as sine and cosine) and azimuth `phi`."""
    return jnp.stack(
        [sin_theta * jnp.cos(phi), sin_theta * jnp.sin(phi), cos_theta_], axis=-1
    )


def from_angles(theta, phi):
    """Unit vector from polar angle `theta` and azimuth `phi` (radians)."""
    return spherical_direction(jnp.sin(theta), jnp.cos(theta), phi)


def to_angles(w):
    """`(theta, phi)` of a unit vector, `theta` in [0, pi], `phi` in (-pi, pi]."""
    return jnp.arccos(jnp.clip(w[..., 2], -1.0, 1.0)), jnp.arctan2(w[..., 1], w[..., 0])


def basis_around(n):
    """An orthonormal frame `(s, t)` completing the unit vector `n` (Duff et al. 2017).

    Returns `(s, t)` such that `(s, t, n)` is right-handed.
    """
    sign = jnp.where(n[..., 2] >= 0, 1.0, -1.0)
    a = -1.0 / (sign + n[..., 2])
    b = n[..., 0] * n[..., 1] * a
    s = jnp.stack([1.0 + sign * n[..., 0] ** 2 * a, sign * b, -sign * n[..., 0]], axis=-1)
    t = jnp.stack([b, sign + n[..., 1] ** 2 * a, -n[..., 1]], axis=-1)
    return s, t


def to_world(local, n):
    """Express a direction given in the frame around `n` (pole = `n`) in the outer frame."""
    s, t = basis_around(n)
    return local[..., 0:1] * s + local[..., 1:2] * t + local[..., 2:3] * n


def power_lobe_direction(u, exponent):
    """Sample a direction from the density `(n+1)/(2 pi) cos^n(theta)` about `+z`.

    `u` is `(..., 2)` in [0, 1). `cos theta = u0^(1/(n+1))`; `sin theta` comes from `expm1` so
    that exponents up to 1e6 keep their precision in float32.
    """
    log_u = jnp.log(jnp.maximum(u[..., 0], TINY))
    e = log_u / (exponent + 1.0)
    cos_t = jnp.exp(e)
    sin_t = safe_sqrt(-jnp.expm1(2.0 * e))
    return spherical_direction(sin_t, cos_t, 2.0 * jnp.pi * u[..., 1])


def power_lobe_pdf(cos_alpha, exponent):
    """Density `(n+1)/(2 pi) max(cos alpha, 0)^n` per steradian of `power_lobe_direction`."""
    return (exponent + 1.0) / (2.0 * jnp.pi) * safe_pow(cos_alpha, exponent)


def safe_pow(c, exponent):
    """`max(c, 0)^exponent` for `exponent >= 0`, with finite gradients in both arguments.

    At `c <= 0` the value and its gradients are 0 (`0^0` is taken as 0: the lobe is off).
    """
    ok = c > 0
    log_c = jnp.log(jnp.where(ok, c, 1.0))
    return jnp.where(ok, jnp.exp(exponent * log_c), 0.0)


def _sincos_octant(x):
    """`(sin x, cos x)` for `|x| <= π/4` by the minimax polynomials of Cephes' `sinf` and
    `cosf` (within 1-2 float32 ulps there): no range reduction is needed on that interval,
    and both come from one `x²`."""
    x2 = x * x
    sin = x + x * x2 * (-1.6666654611e-1 + x2 * (8.3321608736e-3 + x2 * -1.9515295891e-4))
    cos = 1.0 - 0.5 * x2 + x2 * x2 * (4.166664568298827e-2 + x2 * (
        -1.388731625493765e-3 + x2 * 2.443315711809948e-5))
    return sin, cos


def cosine_hemisphere(u):
    """Cosine-weighted hemisphere sample about `+z` (concentric disk map, Shirley-Chiu).

    Returns unit vectors with density `cos(theta) / pi`. The disk point's angle is
    `φ = θ` or `π/2 - θ` with `|θ| <= π/4`, so its cosine and sine are those of `θ`
    (`_sincos_octant`), swapped in the second case.
    """
    a = 2.0 * u[..., 0] - 1.0
    b = 2.0 * u[..., 1] - 1.0
    first = jnp.abs(a) > jnp.abs(b)
    safe_a = jnp.where(a == 0, 1.0, a)
    safe_b = jnp.where(b == 0, 1.0, b)
    r = jnp.where(first, a, b)
    sin, cos = _sincos_octant(jnp.where(first, (jnp.pi / 4) * (b / safe_a),
                                        (jnp.pi / 4) * (a / safe_b)))
    # `z` from `r²`, not from `x² + y²`: in the fused kernel that writes the stacked
    # result, each component is computed apart, and `z` would recompute the others.
    z = safe_sqrt(1.0 - r * r)
    return jnp.stack([r * jnp.where(first, cos, sin), r * jnp.where(first, sin, cos), z],
                     axis=-1)


def stratified_grid(n, dtype=jnp.float32):
    """`n x n` cell-centred points in [0, 1)^2, shape `(n*n, 2)`: deterministic quadrature."""
    c = (jnp.arange(n, dtype=dtype) + 0.5) / n
    u0, u1 = jnp.meshgrid(c, c, indexing="ij")
    return jnp.stack([u0.ravel(), u1.ravel()], axis=-1)
