"""The OpenGL lighting model's custom attributes, read from the stage once, when the scene is
built (`renderer.integrators.opengl_mapping` documents what they mean and applies them).

**Materials** (`material_overrides`): `opengl:NAME` for `NAME` in `MATERIAL_ATTRIBUTES`,
found, first to last, as an input of the material's surface shader (`inputs:opengl:NAME`,
also where it is connected to the material's interface), as an interface input of the
material prim (`inputs:opengl:NAME`), or as an attribute of the material prim itself
(`opengl:NAME`, `custom` or not). Keys `"opengl:NAME"`, values float64 arrays as authored.

**Lights** (`light_overrides`): `opengl:NAME` for `NAME` in `LIGHT_ATTRIBUTES` on the light
prim; keys are the OpenGL light's fields (`ambient`, `diffuse`, `specular`, `attenuation`,
`spot_exponent`, `spot_cutoff`), float64 arrays, the cutoff converted from degrees to
radians.

Attributes are read at the scene's time code. After the scene is built no module opens the
stage again: the overrides travel in `MaterialRecord.opengl` and `Scene.light_opengl`.
"""

from __future__ import annotations

import numpy as np
from pxr import Usd, UsdShade

MATERIAL_ATTRIBUTES = ("ka", "kd", "ks", "emission", "shininess")
LIGHT_ATTRIBUTES = {"ambient": "ambient", "diffuse": "diffuse", "specular": "specular",
                    "attenuation": "attenuation", "spotExponent": "spot_exponent",
                    "spotCutoff": "spot_cutoff"}
"""`USD attribute name (after "opengl:") -> OpenGL light field`."""


def material_overrides(prim: Usd.Prim, time: Usd.TimeCode) -> dict[str, np.ndarray]:
    """The `opengl:*` attributes of the material prim `prim`, from every place the module
    docstring lists (`{"opengl:kd": value, ...}`)."""
    material = UsdShade.Material(prim)
    shader = material.ComputeSurfaceSource()[0] if material else UsdShade.Shader()
    out = {}
    for name in MATERIAL_ATTRIBUTES:
        inp = shader.GetInput(f"opengl:{name}") if shader else None
        producers = [a for a in inp.GetValueProducingAttributes()
                     if not UsdShade.Output.IsOutput(a)] if inp else []
        places = [prim.GetAttribute(n) for n in (f"inputs:opengl:{name}", f"opengl:{name}")]
        for attr in producers + places:
            if attr and attr.HasAuthoredValue():
                out[f"opengl:{name}"] = np.asarray(attr.Get(time), np.float64)
                break
    return out


def light_overrides(prim: Usd.Prim, time: Usd.TimeCode) -> dict[str, np.ndarray]:
    """The `opengl:*` custom attributes of the light prim `prim`, keyed by OpenGL light field
    (module docstring)."""
    out = {}
    for name, field in LIGHT_ATTRIBUTES.items():
        attr = prim.GetAttribute(f"opengl:{name}")
        if attr and attr.HasAuthoredValue():
            value = np.asarray(attr.Get(time), np.float64)
            out[field] = np.radians(value) if name == "spotCutoff" else value
    return out
