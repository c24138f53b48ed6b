"""A fitted `brdf` model as the shading models that other renderers show: UsdPreviewSurface,
OpenPBR Surface and Autodesk Standard Surface inputs, chosen by their own loss against the
fit's samples.

**The fitted model's parts.** The lobes of the model (one, or those of a `Sum`) are read as

- the **diffuse albedo** `ρ`: the sum of its `Lambertian` albedos (clipped to 1);
- the **specular lobe**: the lobe with the largest reflectance at normal incidence of the
  others (further specular lobes are dropped; the approximation's loss shows what that
  costs), as
  - a microfacet lobe (`GGX`, `Beckmann`: read as GGX of the same α): `α = √(αu αv)`, and
    its Fresnel as `F0` (normal-incidence reflectance) plus, for the OpenPBR metal, the F82
    tint `F(1/7) / Schlick(F0)(1/7)` (1 for `Schlick`, the conductor's own for `Conductor`);
  - a `Phong` or `BlinnPhong` lobe: `F0` its directional albedo at normal incidence and
    `α = √(2 / (n + 2))` (Walter et al. 2007's Blinn-Phong-Beckmann equivalence; Phong's
    exponent counted as `4n` in the half-vector form);
  - anything else (tabulated, neural): no specular lobe; `ρ` its directional albedo at
    normal incidence.

**Candidates** (`roughness = √α` for both models):

| shading model | variant | inputs |
| --- | --- | --- |
| UsdPreviewSurface | `specular` | `useSpecularWorkflow = 1`, `diffuseColor = ρ`, `specularColor = F0` (edge white: exact for a `Schlick` lobe) |
| UsdPreviewSurface | `metallic` | `metallic = 1`, `diffuseColor = F0` (`F0 = F90`: a flat curve; the diffuse lobe is lost) |
| UsdPreviewSurface | `dielectric` | `metallic = 0`, `ior` from the mean `F0` (`(1 + √F0)/(1 - √F0)`), `diffuseColor = ρ` |
| OpenPBR | `metal` | `base_metalness = 1`, `base_color = F0`, `specular_color` = the F82 tint (exact for a `Schlick` or F82 lobe; the diffuse lobe is lost) |
| OpenPBR | `dielectric` | `base_metalness = 0`, `base_color = ρ`, `specular_ior` from the mean `F0`, `specular_color = F0 / F0(ior)` (per-channel tint, clipped to 1) |
| Standard Surface | `metal` | `metalness = 1`, `base_color = F0`, `specular_color = 1` (the artistic-IOR conductor of reflectivity `F0` and a white edge; the diffuse lobe is lost) |
| Standard Surface | `metal_tint` | as `metal`, with the edge tint `specular_color` = the F82 tint |
| Standard Surface | `dielectric` | `metalness = 0`, `base_color = ρ`, `specular_IOR` from the mean `F0`, `specular_color = F0 / F0(ior)` |

Standard Surface's roughness is `specular_roughness = α^(1/2)` with `specular_anisotropy
= 1 - αv/αu` for `αu > αv` (its `αx = α/s`, `αy = α s`, `s = √(1 - a)`, capped at 0.98).

Each candidate is mapped back to lobes by `brdf.surfaces` (the same mapping the reader
uses) and scored by the `log` loss against the samples (`fitting.losses`); the lowest wins.
Without samples, the reference is the fitted model itself on a 4096-pair uniform plan
(`reference = "fit"`).
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from brdf import AbstractBRDF, BlinnPhong, Lambertian, Phong, Schlick, Sum
from brdf.fresnel import F82_COS
from brdf.microfacet import AbstractMicrofacet
from brdf.surfaces import open_pbr, preview, standard_surface
from brdf.surfaces.base import ior_to_f0
from common.colour import as_rgb

from . import losses, plans
from .samples import Samples

SHADING_MODELS = ("UsdPreviewSurface", "open_pbr_surface", "standard_surface")
_REFERENCE_PAIRS = 4096


@dataclasses.dataclass(frozen=True)
class Approximation:
    """One shading model's stand-in for a fitted model.

    - `shading_model`: `UsdPreviewSurface` or `open_pbr_surface`.
    - `variant`: the candidate chosen (the module table).
    - `inputs`: the shading model's input values (floats, RGB triples, ints).
    - `log_loss`: its `log` loss against the reference.
    - `reference`: `samples` (the fit's samples) or `fit` (the fitted model on a plan).
    - `candidates`: every candidate's loss, by variant.
    """

    shading_model: str
    variant: str
    inputs: dict
    log_loss: float
    reference: str
    candidates: dict


@dataclasses.dataclass(frozen=True)
class Parts:
    """The parts of a fitted model that the shading models can hold (module docstring)."""

    diffuse: np.ndarray
    alpha_u: float
    alpha_v: float
    f0: np.ndarray
    f82: np.ndarray
    has_specular: bool



def _normal_albedo(lobe: AbstractBRDF) -> np.ndarray:
    return np.asarray(lobe.directional_albedo(jnp.array([0.0, 0.0, 1.0])), dtype=np.float64)


def _fresnel_f82(fresnel) -> np.ndarray:
    f0 = np.clip(as_rgb(fresnel.normal_reflectance()), 0.0, 1.0)
    schlick = f0 + (1.0 - f0) * (1.0 - F82_COS) ** 5
    actual = as_rgb(fresnel(jnp.asarray(F82_COS)))
    return np.clip(actual / np.maximum(schlick, 1e-6), 0.0, 1.0)


def parts(model: AbstractBRDF) -> Parts:
    """Split a fitted model into diffuse albedo and one specular lobe (module docstring)."""
    lobes = model.lobes if isinstance(model, Sum) else (model,)
    diffuse = np.zeros(3)
    best = None  # (normal reflectance, alpha_u, alpha_v, f0, f82)
    for lobe in lobes:
        if isinstance(lobe, Lambertian):
            diffuse += as_rgb(lobe.albedo)
            continue
        if isinstance(lobe, AbstractMicrofacet):
            fresnel = lobe.fresnel
            f0 = np.clip(as_rgb(fresnel.normal_reflectance()), 0.0, 1.0)
            f82 = np.ones(3) if isinstance(fresnel, Schlick) else _fresnel_f82(fresnel)
            entry = (float(f0.mean()), float(lobe.alpha_u), float(lobe.alpha_v), f0, f82)
        elif isinstance(lobe, (Phong, BlinnPhong)):
            n = float(lobe.exponent) * (4.0 if isinstance(lobe, Phong) else 1.0)
            alpha = float(np.sqrt(2.0 / (n + 2.0)))
            f0 = np.clip(_normal_albedo(lobe), 0.0, 1.0)
            entry = (float(f0.mean()), alpha, alpha, f0, np.ones(3))
        else:
            diffuse += _normal_albedo(lobe)
            continue
        if best is None or entry[0] > best[0]:
            best = entry
    diffuse = np.clip(diffuse, 0.0, 1.0)
    if best is None:
        return Parts(diffuse, 1.0, 1.0, np.zeros(3), np.ones(3), False)
    _, au, av, f0, f82 = best
    return Parts(diffuse, au, av, f0, f82, True)


def _ior_of(f0: float) -> float:
    s = float(np.sqrt(np.clip(f0, 1e-6, 0.95)))
    return (1.0 + s) / (1.0 - s)


def _roughness(parts: Parts) -> float:
    return float(np.clip((parts.alpha_u * parts.alpha_v) ** 0.25, 0.0, 1.0))


def _t(x) -> tuple[float, float, float]:
    return tuple(float(v) for v in np.clip(x, 0.0, 1.0))


def preview_candidates(p: Parts) -> dict[str, dict]:
    """UsdPreviewSurface inputs per variant (module table)."""
    roughness = _roughness(p)
    out = {"dielectric": {"diffuseColor": _t(p.diffuse), "metallic": 0.0, "roughness": roughness,
                          "ior": _ior_of(float(p.f0.mean()))}}
    if p.has_specular:
        out["specular"] = {"useSpecularWorkflow": 1, "diffuseColor": _t(p.diffuse),
                           "specularColor": _t(p.f0), "roughness": roughness}
        out["metallic"] = {"diffuseColor": _t(p.f0), "metallic": 1.0, "roughness": roughness}
    return out


def _open_pbr_roughness(p: Parts) -> tuple[float, float]:
    """`(specular_roughness, specular_roughness_anisotropy)` with OpenPBR's
    `αx = r² √(2 / (1 + (1 - a)²))`, `αy = (1 - a) αx` equal to `(αu, αv)` when `αu >= αv`
    (isotropic with `α = √(αu αv)` otherwise: OpenPBR's anisotropy stretches along x)."""
    au, av = p.alpha_u, p.alpha_v
    if au <= av:
        return _roughness(p), 0.0
    inverse = av / au
    r2 = au / np.sqrt(2.0 / (1.0 + inverse * inverse))
    return float(np.clip(np.sqrt(r2), 0.0, 1.0)), float(1.0 - inverse)


def open_pbr_candidates(p: Parts) -> dict[str, dict]:
    """OpenPBR Surface inputs per variant (module table)."""
    roughness, anisotropy = _open_pbr_roughness(p)
    common = {"specular_roughness": roughness, "specular_roughness_anisotropy": anisotropy}
    ior = _ior_of(float(p.f0.mean()))
    tint = p.f0 / max(float(ior_to_f0(ior)), 1e-6)
    out = {"dielectric": {"base_color": _t(p.diffuse), "base_metalness": 0.0,
                          "specular_ior": ior, "specular_color": _t(tint), **common}}
    if p.has_specular:
        out["metal"] = {"base_color": _t(p.f0), "base_metalness": 1.0,
                        "specular_color": _t(p.f82), **common}
    return out


def _standard_surface_roughness(p: Parts) -> tuple[float, float]:
    """`(specular_roughness, specular_anisotropy)` with Standard Surface's
    `α = r²`, `αx = α / s`, `αy = α s`, `s = √(1 - a)` equal to `(αu, αv)` when `αu >= αv`
    (`α = √(αu αv)`, `s = √(αv / αu)`; isotropic otherwise, as for OpenPBR)."""
    au, av = p.alpha_u, p.alpha_v
    if au <= av:
        return _roughness(p), 0.0
    return _roughness(p), float(min(1.0 - av / au, 0.98))


def standard_surface_candidates(p: Parts) -> dict[str, dict]:
    """Standard Surface inputs per variant (module table)."""
    roughness, anisotropy = _standard_surface_roughness(p)
    common = {"base": 1.0, "specular": 1.0, "specular_roughness": roughness,
              "specular_anisotropy": anisotropy}
    ior = _ior_of(float(p.f0.mean()))
    tint = p.f0 / max(float(ior_to_f0(ior)), 1e-6)
    out = {"dielectric": {"base_color": _t(p.diffuse), "metalness": 0.0, "specular_IOR": ior,
                          "specular_color": _t(tint), **common}}
    if p.has_specular:
        out["metal"] = {"base_color": _t(p.f0), "metalness": 1.0,
                        "specular_color": (1.0, 1.0, 1.0), **common}
        out["metal_tint"] = {"base_color": _t(p.f0), "metalness": 1.0,
                             "specular_color": _t(p.f82), **common}
    return out


@eqx.filter_jit
def _log_loss(model, wi, wo, value, weight):
    return losses.loss("log", model.eval(wi, wo), value, wi[:, 2], weight)


def _reference(model: AbstractBRDF, samples: Samples | None):
    if samples is not None:
        arrays = (samples.wi, samples.wo, samples.value, samples.weight)
        return [jnp.asarray(a, dtype=jnp.float32) for a in arrays], "samples"
    plan = plans.uniform(_REFERENCE_PAIRS)
    wi, wo = (jnp.asarray(a, dtype=jnp.float32) for a in (plan.wi, plan.wo))
    return [wi, wo, model.eval(wi, wo), jnp.asarray(plan.weight, jnp.float32)], "fit"


def approximate(model: AbstractBRDF, samples: Samples | None = None) -> dict[str, Approximation]:
    """The best UsdPreviewSurface, OpenPBR and Standard Surface stand-ins for `model`, by
    `log` loss against
    `samples` (or against `model` itself when None); see the module docstring."""
    arrays, reference = _reference(model, samples)
    p = parts(model)
    out = {}
    for name, module, candidates in (
            ("UsdPreviewSurface", preview, preview_candidates(p)),
            ("open_pbr_surface", open_pbr, open_pbr_candidates(p)),
            ("standard_surface", standard_surface, standard_surface_candidates(p))):
        scores = {variant: float(_log_loss(module.to_brdf(inputs).model, *arrays))
                  for variant, inputs in candidates.items()}
        variant = min(scores, key=scores.get)
        out[name] = Approximation(name, variant, candidates[variant], scores[variant],
                                  reference, scores)
    return out


