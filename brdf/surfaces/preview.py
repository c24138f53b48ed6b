"""UsdPreviewSurface as a `brdf` model, as the current specification (2.6) says.

| input | default | mapping |
| --- | --- | --- |
| `diffuseColor` `d` | (0.18, 0.18, 0.18) | diffuse lobe `Lambertian(d · (1 - metallic))`; specular workflow: `Lambertian(d)` |
| `useSpecularWorkflow` | 0 | 1: the specular lobe's `F0 = specularColor`, `F90 = 1` |
| `specularColor` | (0, 0, 0) | specular workflow only |
| `metallic` `m` | 0 | metallic workflow: `F0 = lerp(R, d, m)`, `F90 = lerp(1, d, m)` |
| `ior` | 1.5 | `R = ((1 - ior) / (1 + ior))²` (0.04 at the default) |
| `roughness` `r` | 0.5 | specular lobe `GGX(α = r²)`, α clamped to [1e-4, 1] |
| `clearcoat` `c` | 0 | second lobe `GGX(α = clearcoatRoughness², GeneralizedSchlick(c · R, c))`: the white coat's Schlick curve `R → 1` weighted by `c` |
| `clearcoatRoughness` | 0.01 | the coat's roughness |
| `emissiveColor` | (0, 0, 0) | emitted radiance |
| `opacity`, `opacityThreshold` | 1, 0 | not part of the BRDF: with a positive threshold, the surface is cut out where the opacity is below it (a textured opacity per point, `renderer.textures.cut_out`; a constant one removes the material's surfaces at load, `renderer.usd.materials`) and opaque elsewhere; with threshold 0, an opacity below 1 is noted (rendered opaque) |
| `displacement` | 0 | not represented (noted when not at the default) |
| `normal` | (0, 0, 1) | a constant is not represented (noted); a texture on it is a normal map that the renderer applies to the shading frame (`renderer.textures`) |
| `occlusion` | 1 | ignored: it only affects indirect light in real-time renderers |

Textures set `diffuseColor`, `specularColor`, `metallic` and `roughness` per point: the
renderer applies `lobe_parameters` (the rule of this table, for NumPy or JAX arrays) at each
point to a model built with `to_brdf(..., all_lobes=True)`, whose lobes stay present where
their values are black, so that its structure does not depend on the values.

The specular lobes use `GeneralizedSchlick(F0, F90)`, `F = F0 + (F90 - F0)(1 - cos θ)^5`,
the Fresnel the specification names. So a pure metal (`m = 1`) reflects its albedo at every
angle (`F0 = F90 = d`), and a dielectric rises from `R` to white.

**What differs from a full implementation.** The lobes are summed without energy coupling:
the diffuse lobe is not attenuated by the specular lobe's reflectance, and the base is not
attenuated by the clearcoat (MaterialX's graph layers them with `layer`, which scales the
base by one minus the top's directional albedo `E`), so the diffuse part is brighter by the
factor `1 / (1 - E)`: about 4 % for the default `ior` near normal incidence, more at grazing
angles where `E` grows. MaterialX's graph also mixes in a conductor (`artistic_ior` of the albedo) for the
metallic part where the specification has Schlick's curve; this module follows the
specification.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from .base import (
    Inputs,
    SurfaceModel,
    alpha_from_roughness,
    finish,
    ior_to_f0,
    lambert,
    schlick_lobe,
)

NODE = "UsdPreviewSurface"

DEFAULTS: dict = {
    "diffuseColor": (0.18, 0.18, 0.18),
    "emissiveColor": (0.0, 0.0, 0.0),
    "useSpecularWorkflow": 0,
    "specularColor": (0.0, 0.0, 0.0),
    "metallic": 0.0,
    "roughness": 0.5,
    "clearcoat": 0.0,
    "clearcoatRoughness": 0.01,
    "opacity": 1.0,
    "opacityThreshold": 0.0,
    "ior": 1.5,
    "normal": (0.0, 0.0, 1.0),
    "displacement": 0.0,
    "occlusion": 1.0,
}


def fresnel_colors(values: Mapping) -> tuple[np.ndarray, np.ndarray]:
    """`(F0, F90)` of the specular lobe for the inputs `values` (over `DEFAULTS`)."""
    inputs = Inputs(DEFAULTS, values)
    p = _parameters(inputs)
    return p[2], p[3]


def lobe_parameters(diffuse, metallic, roughness, specular, use_specular, ior, xp=np):
    """`(base, alpha, F0, F90)` of the diffuse lobe's albedo and the specular lobe (module
    docstring), from inputs broadcast over leading axes (colours `(..., 3)`, scalars
    `(...)`, `use_specular` true for the specular workflow), of NumPy or JAX (`xp`) arrays.
    Inputs are used as given (the caller clips them to their ranges)."""
    metallic = xp.asarray(metallic)[..., None]
    use = xp.asarray(use_specular)[..., None] != 0
    r = ior_to_f0(ior, xp)[..., None]
    f0 = xp.where(use, specular, r + (diffuse - r) * metallic)
    f90 = xp.where(use, 1.0, 1.0 + (diffuse - 1.0) * metallic)
    base = xp.where(use, diffuse, diffuse * (1.0 - metallic))
    return base, alpha_from_roughness(roughness, xp), f0, f90


def _parameters(inputs: Inputs):
    return lobe_parameters(inputs.color("diffuseColor"), inputs.number("metallic", 0.0, 1.0),
                           inputs.number("roughness", 0.0, 1.0), inputs.color("specularColor"),
                           inputs.flag("useSpecularWorkflow"), inputs.number("ior"))


def to_brdf(values: Mapping, *, all_lobes: bool = False) -> SurfaceModel:
    """The `brdf` model of UsdPreviewSurface inputs `values` (names as the specification's,
    missing ones at their defaults); see the module docstring. `all_lobes` keeps the
    diffuse and specular lobes even where they are black, so that the model's structure
    does not depend on the values (for inputs that textures set per point)."""
    inputs = Inputs(DEFAULTS, values)
    base, alpha, f0, f90 = _parameters(inputs)
    lobes = [lambert(base, all_lobes), schlick_lobe(alpha, alpha, f0, f90, keep=all_lobes)]
    coat = inputs.number("clearcoat", 0.0, 1.0)
    if coat > 0:
        coat_alpha = alpha_from_roughness(inputs.number("clearcoatRoughness", 0.0, 1.0))
        r = float(ior_to_f0(inputs.number("ior")))
        lobes.append(schlick_lobe(coat_alpha, coat_alpha, coat * r, coat))
    inputs.note_unless(inputs.number("opacity") >= 1.0 or inputs.number("opacityThreshold") > 0.0,
                       "opacity < 1 is not supported (rendered opaque)")
    inputs.note_unless(inputs.number("displacement") == 0.0, "displacement is not supported")
    inputs.note_unless(np.allclose(inputs.color("normal", -1.0, 1.0), (0.0, 0.0, 1.0)),
                       "the normal input is not supported")
    return finish(inputs, lobes, inputs.color("emissiveColor", 0.0, np.inf))
