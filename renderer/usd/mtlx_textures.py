"""MaterialX surface shaders whose inputs come from node graphs, as textured materials.

The graphs are reduced by `renderer.usd.mtlx_graphs`. A shader with at least one input that
reads an image renders with its textures through the per-point inputs of
`renderer.textures` (the UsdPreviewSurface slots), so every mode evaluates it per point and
the Mitsuba reference gets `bitmap`s of the same texels. Its inputs map onto the slots as
the table says; a graph that reduces to a constant is used as that constant, and the
material keeps its own model (`brdf.surfaces.open_pbr`, `standard_surface`).

| slot | `standard_surface` | `open_pbr_surface` | `UsdPreviewSurface` |
| --- | --- | --- | --- |
| `diffuseColor` | `base_color · base` | `base_color · base_weight` | `diffuseColor` |
| `metallic` | `metalness` | `base_metalness` | `metallic` |
| `roughness` | `specular_roughness` | `specular_roughness` | `roughness` |
| `ior` | `specular_IOR` | `specular_ior` | `ior` |
| `opacity` | `opacity` (its first channel) | `geometry_opacity` | `opacity` |
| `normal` | `normal` from a `normalmap` | `geometry_normal` from a `normalmap` | `normal` |
| `specularColor`, `useSpecularWorkflow`, `opacityThreshold` | defaults | defaults | as authored |

**Approximation, warned once per material:** a textured `standard_surface` or
`open_pbr_surface` renders with UsdPreviewSurface's lobes at each point (metallic workflow:
`F0 = lerp(F0(ior), diffuseColor, metallic)`), so its coat, sheen, specular tint and the
exact artistic-IOR conductor are not represented where it is textured.
"""

from __future__ import annotations

import numpy as np
from pxr import UsdShade

from renderer.textures import SLOTS
from renderer.usd import mtlx_graphs
from renderer.usd.mtlx_graphs import Affine, GraphEvaluator, Unsupported, Value

SLOT_INPUTS = {
    "standard_surface": {"diffuseColor": ("base_color", "base"), "metallic": ("metalness",),
                         "roughness": ("specular_roughness",), "ior": ("specular_IOR",),
                         "opacity": ("opacity",), "normal": ("normal",)},
    "open_pbr_surface": {"diffuseColor": ("base_color", "base_weight"),
                         "metallic": ("base_metalness",), "roughness": ("specular_roughness",),
                         "ior": ("specular_ior",), "opacity": ("geometry_opacity",),
                         "normal": ("geometry_normal",)},
    "UsdPreviewSurface": {name: (name,) for name in SLOTS},
}
"""Per MaterialX surface: preview slot -> the shader inputs whose product it is."""


def connected_inputs(shader: UsdShade.Shader) -> list[str]:
    """The inputs of `shader` connected to a node output (after interface connections)."""
    names = []
    for inp in shader.GetInputs():
        attrs = inp.GetValueProducingAttributes()
        if attrs and UsdShade.Output.IsOutput(attrs[0]):
            names.append(inp.GetBaseName())
    return names


def graph_values(shader, evaluator: GraphEvaluator, log) -> dict[str, Value]:
    """The value of every input of `shader` that a node graph drives; a graph that does not
    reduce is warned (naming its node) and left out, so that the input's default applies."""
    out = {}
    for name in connected_inputs(shader):
        try:
            out[name] = evaluator.input_value(shader, name)
        except (Unsupported, KeyError, RecursionError) as exc:
            log.add(f"MaterialX input {name!r}: {exc}; its default is used", shader.GetPath())
    return out


def slot_values(node: str, graphs: dict[str, Value], constants: dict) -> dict[str, Value]:
    """The preview slots (`SLOT_INPUTS`) of a MaterialX surface of node `node` whose inputs
    are `graphs` (reduced graphs) over `constants` (every input's authored or default
    value); a factor with more channels than its slot (`renderer.textures.SLOTS`) keeps its
    first ones (`standard_surface`'s colour `opacity`: its first channel); a slot's
    `Unsupported` product propagates."""
    out = {}
    for slot, names in SLOT_INPUTS[node].items():
        count = SLOTS[slot][1]
        value = None
        for name in names:
            if name in graphs:
                factor = graphs[name]
            elif name in constants:
                factor = mtlx_graphs.constant(constants[name])
            else:
                break
            if len(factor.channels) > count:
                factor = Value(factor.channels[:count], factor.tangent_normal)
            value = factor if value is None else mtlx_graphs.multiply(value, factor)
        else:
            if value is not None:
                out[slot] = value
    return out


def channel_lookup(channel: Affine):
    """`(key, weights, bias)` of a channel that reads one image lookup: `weights` the
    weight of each of its four channels. Raises `Unsupported` for anything else."""
    keys = {t[1] for t, _ in channel.terms if t[0] == "tex"}
    if any(t[0] != "tex" for t, _ in channel.terms):
        raise Unsupported("a texture coordinate used as a colour or a number")
    if len(keys) != 1:
        raise Unsupported("a value that adds several images")
    weights = np.zeros(4)
    for (_, _, k), w in channel.terms:
        weights[k] += w
    return keys.pop(), tuple(float(w) for w in weights), channel.bias
