"""Fresnel reflectance terms for the microfacet models.

Each term maps `cos θ` between the incident direction and the microfacet normal (in [0, 1]) to
an RGB reflectance `(..., 3)`:

| class | parameters | formula |
| --- | --- | --- |
| `NoFresnel` | none | `F = 1` |
| `Schlick` | `f0` RGB in [0, 1] | `F = f0 + (1 - f0)(1 - cos θ)^5` (Schlick 1994) |
| `GeneralizedSchlick` | `f0`, `f90`, `f82` RGB in [0, 1], `exponent` > 0 | `F = lerp(f0, f90, (1 - cos θ)^e) - a cos θ (1 - cos θ)^6`, `a` from the tint `f82` at `cos θ = 1/7` (Hoffman 2019; MaterialX's `generalized_schlick_bsdf`) |
| `ScaledFresnel` | `fresnel`, `scale` RGB in [0, 1] | `F = scale · fresnel(cos θ)`: a lobe weight (a partly metallic MaterialX surface) |
| `Dielectric` | `eta` > 0 (interior / exterior IOR) | exact unpolarised dielectric Fresnel, total internal reflection for `eta < 1` |
| `Conductor` | `eta`, `k` RGB > 0 (complex IOR `eta + i k`) | exact unpolarised conductor Fresnel, as Mitsuba's `fresnel_conductor` |

`Conductor.from_artistic_ior` is MaterialX's `artistic_ior` node (Gulbrandsen 2014, the
linear rule) for the MaterialX surfaces that use it.
`brdf.mitsuba.presets.conductor_preset("Au")` takes `eta` and `k` from Mitsuba's own tables (its `material` presets,
converted to RGB by Mitsuba itself), never typed in by hand.
"""

from __future__ import annotations

import abc
from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from .frame import safe_sqrt
from .params import (
    ParamSpec,
    Positive,
    UnitInterval,
    as_float_array,
    check_params,
    domain_converter,
)


class AbstractFresnel(eqx.Module):
    """A Fresnel term `F(cos θ) -> (..., 3)`; `params` lists its parameters."""

    params: ClassVar[tuple[ParamSpec, ...]] = ()

    def __check_init__(self):
        check_params(self)

    @abc.abstractmethod
    def __call__(self, cos_theta):
        """The reflectance `(..., 3)` at `cos_theta` (the cosine between the direction and
        the microfacet normal)."""

    def normal_reflectance(self):
        """Reflectance at normal incidence, RGB `(3,)`."""
        return self(jnp.ones((), dtype=jnp.result_type(float)))


class NoFresnel(AbstractFresnel):
    """`F = 1`: a perfect mirror micro-surface (the white-furnace case)."""

    def __call__(self, cos_theta):
        return jnp.ones(jnp.shape(cos_theta) + (3,), dtype=jnp.result_type(cos_theta))


class Schlick(AbstractFresnel):
    """Schlick's approximation `F = f0 + (1 - f0)(1 - cos θ)^5`."""

    f0: Float[Array, "... 3"] = eqx.field(converter=domain_converter(UnitInterval()))

    params: ClassVar = (
        ParamSpec("f0", (3,), UnitInterval(), 0.5, "reflectance at normal incidence"),
    )

    def __call__(self, cos_theta):
        m = jnp.clip(1.0 - cos_theta, 0.0, 1.0)[..., None]
        return self.f0 + (1.0 - self.f0) * (m * m) * (m * m) * m


F82_COS = 1.0 / 7.0
"""`cos θ` at which `GeneralizedSchlick`'s tint `f82` applies (θ ≈ 81.8°)."""
_F82_FACTOR = 1.0 / (F82_COS * (1.0 - F82_COS) ** 6)


class GeneralizedSchlick(AbstractFresnel):
    """Schlick's curve between two colours, with an optional F82 tint.

    `F(μ) = lerp(f0, f90, (1 - μ)^e) - a μ (1 - μ)^6`, `μ = cos θ`, with
    `a = lerp(f0, f90, (6/7)^e) (1 - f82) / (μ̄ (1 - μ̄)^6)` at `μ̄ = 1/7`, so that
    `F(1/7) = f82 · lerp(f0, f90, (6/7)^e)`: the reflectance near 82° is the Schlick value
    tinted by `f82` (Hoffman 2019, "Fresnel equations considered harmful"; the OpenPBR metal).
    This is MaterialX's `mx_fresnel_hoffman_schlick`, the Fresnel of its
    `generalized_schlick_bsdf` node.

    - `f82 = 1` (the default) is the generalised Schlick curve `f0 + (f90 - f0)(1 - μ)^e`,
      the Fresnel that the UsdPreviewSurface specification asks for (`F90` is the edge
      colour: white for a dielectric, the albedo for a metal).
    - `f0 = f90` gives a constant `F = f0`.
    - Scaling `f0` and `f90` by `w` scales `F` by `w` (a lobe weight), `f82` unchanged.

    **Arguments:** `f0`, `f90`, `f82` RGB in [0, 1]; `exponent` > 0 (5 for Schlick).
    """

    f0: Float[Array, "... 3"]
    f90: Float[Array, "... 3"]
    f82: Float[Array, "... 3"]
    exponent: Float[Array, ...]

    params: ClassVar = (
        ParamSpec("f0", (3,), UnitInterval(), 0.04, "reflectance at normal incidence"),
        ParamSpec("f90", (3,), UnitInterval(), 1.0, "reflectance at grazing incidence"),
        ParamSpec("f82", (3,), UnitInterval(), 1.0, "tint of the reflectance near 82°"),
        ParamSpec("exponent", (), Positive(1e-3, 100.0), 5.0, "exponent of (1 - cos θ)"),
    )

    def __init__(self, f0, f90=1.0, f82=1.0, exponent=5.0):
        f0 = as_float_array(f0)
        shape = jnp.broadcast_shapes(f0.shape, jnp.shape(f90), jnp.shape(f82), (3,))
        self.f0 = jnp.broadcast_to(f0, shape)
        self.f90 = jnp.broadcast_to(jnp.asarray(f90, f0.dtype), shape)
        self.f82 = jnp.broadcast_to(jnp.asarray(f82, f0.dtype), shape)
        self.exponent = jnp.asarray(exponent, f0.dtype)

    def __call__(self, cos_theta):
        x = jnp.clip(cos_theta, 0.0, 1.0)[..., None]
        m = 1.0 - x
        schlick = self.f0 + (self.f90 - self.f0) * m**self.exponent
        edge = self.f0 + (self.f90 - self.f0) * (1.0 - F82_COS) ** self.exponent
        a = edge * (1.0 - self.f82) * _F82_FACTOR
        m2 = m * m
        return schlick - a * x * (m2 * m2 * m2)


class ScaledFresnel(AbstractFresnel):
    """`F = scale · fresnel(cos θ)`: a Fresnel term weighted per channel.

    It carries the weight of a partial lobe that no Fresnel parameter can express (a
    conductor's share of a partly metallic MaterialX surface).
    """

    fresnel: AbstractFresnel
    scale: Float[Array, "... 3"] = eqx.field(converter=as_float_array)

    params: ClassVar = (
        ParamSpec("scale", (3,), UnitInterval(), 1.0, "per-channel weight"),
    )

    def __call__(self, cos_theta):
        return self.scale * self.fresnel(cos_theta)


class Dielectric(AbstractFresnel):
    """Exact unpolarised Fresnel reflectance of a dielectric interface.

    `eta` is the relative index (inside over outside, e.g. 1.5 for glass in air); the same on
    all channels.
    """

    eta: Float[Array, ...] = eqx.field(converter=domain_converter(Positive(1e-3, 10.0)))

    params: ClassVar = (
        ParamSpec("eta", (), Positive(1e-3, 10.0), 1.5, "relative index of refraction"),
    )

    def __call__(self, cos_theta):
        c = jnp.clip(cos_theta, 0.0, 1.0)
        eta = self.eta
        cos_t2 = 1.0 - (1.0 - c * c) / (eta * eta)
        tir = cos_t2 <= 0.0
        cos_t = safe_sqrt(cos_t2)
        r_s = (c - eta * cos_t) / jnp.maximum(c + eta * cos_t, 1e-30)
        r_p = (eta * c - cos_t) / jnp.maximum(eta * c + cos_t, 1e-30)
        r = jnp.where(tir, 1.0, 0.5 * (r_s * r_s + r_p * r_p))
        return jnp.broadcast_to(r[..., None], jnp.shape(r) + (3,))


CONDUCTOR_ETA = Positive(1e-7, 1e7)
"""Domain of `Conductor.eta`: `from_reflectivity` gives `n_min = (1-r)/(1+r)` down to 5e-7
and `n_max = (1+√r)/(1-√r)` up to 4e6 at its reflectivity clip `1 - 1e-6` (float32)."""
CONDUCTOR_K = Positive(1e-3, 1e7)
"""Domain of `Conductor.k`: `from_reflectivity` floors `k` at 1e-3 and reaches 2e6 near
`r = 1`."""


class Conductor(AbstractFresnel):
    """Exact unpolarised Fresnel reflectance of a conductor with complex IOR `eta + i k`.

    The formula is the one of Mitsuba 3's `fresnel_conductor` (after Pharr et al.), so that
    values agree with `roughconductor` to float32 rounding. The domain of `eta` and `k`
    (`CONDUCTOR_ETA`, `CONDUCTOR_K`) is every index that `from_reflectivity` reaches for a
    reflectivity and an edge tint in [0, 1]: near `r = 1` that is far beyond any real metal
    (`eta` up to 4e6), but a conductor model fitted to the edge of its parameters' box must
    build (a narrower domain refused fits that ended with an edge tint at 0). Traced `eta`
    and `k` are not clipped: a clip would zero their gradient in the fitted reflectivity and
    edge tint.
    """

    eta: Float[Array, "... 3"] = eqx.field(converter=as_float_array)
    k: Float[Array, "... 3"] = eqx.field(converter=as_float_array)

    params: ClassVar = (
        ParamSpec("eta", (3,), CONDUCTOR_ETA, 0.2, "real part of the complex IOR"),
        ParamSpec("k", (3,), CONDUCTOR_K, 3.0, "imaginary part of the complex IOR"),
    )

    @classmethod
    def from_reflectivity(cls, reflectivity, edge_tint) -> Conductor:
        """The conductor with normal-incidence reflectance `reflectivity` and edge tint
        `edge_tint` (both RGB in [0, 1]).

        After Gulbrandsen 2014 ("Artist friendly metallic Fresnel", JCGT 3(4)): every real
        index `n` between `n_min = (1-r)/(1+r)` and `n_max = (1+√r)/(1-√r)` has exactly one
        `k = sqrt((r (n+1)² - (n-1)²) / (1-r))` with normal reflectance `r`. Gulbrandsen
        interpolates `n` linearly by the edge tint; here it is interpolated **geometrically**,
        `n = n_min^g · n_max^(1-g)`, which keeps real metals well inside the domain (gold's
        red channel sits at `g ≈ 0.76`, against 0.9989 with the linear rule, where a fit's
        gradient vanishes). `g = 1` is the brightest edge (`n = n_min`).

        Fits use this parametrisation: `(eta, k)` jointly are badly conditioned, `(r, g)` are
        not, and `r` is exactly the reflectance at normal incidence. Traceable.
        """
        r = jnp.clip(as_float_array(reflectivity), 1e-6, 1.0 - 1e-6)
        g = as_float_array(edge_tint)
        sqrt_r = jnp.sqrt(r)
        log_n_min = jnp.log((1.0 - r) / (1.0 + r))
        log_n_max = jnp.log((1.0 + sqrt_r) / (1.0 - sqrt_r))
        n = jnp.exp(g * log_n_min + (1.0 - g) * log_n_max)
        k = safe_sqrt((r * (n + 1.0) ** 2 - (n - 1.0) ** 2) / (1.0 - r))
        return cls(eta=n, k=jnp.maximum(k, 1e-3))

    @classmethod
    def from_artistic_ior(cls, reflectivity, edge_color) -> Conductor:
        """MaterialX's `artistic_ior` node: Gulbrandsen 2014 with the linear rule
        `n = lerp(n_max, n_min, edge_color)` and `r` clamped to [0, 0.99], as MaterialX's
        `mx_artistic_ior` computes it (Autodesk Standard Surface's metal, and the metallic
        part of MaterialX's UsdPreviewSurface graph). `n` and `k` are clipped to [1e-3, 50]
        (only bright metals with an edge colour near 0 reach 50; `k` is
        computed from the clipped `n`, so the normal reflectance stays `r` unless `k` is
        clipped too). Host-side or traceable."""
        r = jnp.clip(as_float_array(reflectivity), 0.0, 0.99)
        g = as_float_array(edge_color)
        sqrt_r = jnp.sqrt(r)
        n_min = (1.0 - r) / (1.0 + r)
        n_max = (1.0 + sqrt_r) / (1.0 - sqrt_r)
        n = jnp.clip(n_max + (n_min - n_max) * g, 1e-3, 50.0)
        k2 = ((n + 1.0) ** 2 * r - (n - 1.0) ** 2) / (1.0 - r)
        return cls(eta=n, k=jnp.clip(safe_sqrt(k2), 1e-3, 50.0))

    def reflectivity_and_edge_tint(self):
        """The inverse of `from_reflectivity`: `(r, g)` of this conductor."""
        n, k = self.eta, self.k
        r = ((n - 1.0) ** 2 + k * k) / ((n + 1.0) ** 2 + k * k)
        sqrt_r = jnp.sqrt(r)
        log_n_min = jnp.log((1.0 - r) / (1.0 + r))
        log_n_max = jnp.log((1.0 + sqrt_r) / (1.0 - sqrt_r))
        return r, (log_n_max - jnp.log(n)) / (log_n_max - log_n_min)

    def __call__(self, cos_theta):
        c = jnp.clip(cos_theta, 0.0, 1.0)[..., None]
        c2 = c * c
        s2 = 1.0 - c2
        s4 = s2 * s2
        eta_r, eta_i = self.eta, self.k
        temp_1 = eta_r * eta_r - eta_i * eta_i - s2
        a2_pb2 = safe_sqrt(temp_1 * temp_1 + 4.0 * eta_i * eta_i * eta_r * eta_r)
        a = safe_sqrt(0.5 * (a2_pb2 + temp_1))
        term_1 = a2_pb2 + c2
        term_2 = 2.0 * c * a
        r_s = (term_1 - term_2) / (term_1 + term_2)
        term_3 = a2_pb2 * c2 + s4
        term_4 = term_2 * s2
        r_p = r_s * (term_3 - term_4) / (term_3 + term_4)
        return 0.5 * (r_s + r_p)
