"""Fitted materials as a USD layer, for the renderer to bind.

One `UsdShade.Material` per fitted sample set, at `/Materials/<name>`, with one `Shader` child
`Shader` whose `info:id` is `brdf:<model>` (for example `brdf:ggx+lambert`) and whose inputs
are the model's parameters: scalars as `float`, RGB as `color3f`. A summed model's parameter
`ggx.alpha` becomes the input `inputs:ggx:alpha` (USD property names cannot hold `.`; the
namespace separator `:` stands for it). The material's `outputs:surface` connects to the
shader's `outputs:surface`. The fit's losses and source are kept as `customData`.

`param_to_input` and `input_to_param` are the two directions of that naming rule; the
renderer's loader uses `input_to_param`.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from pathlib import Path

from .atomic import atomic_path
from .result import FitResult

SHADER_ID_PREFIX = "brdf:"


def param_to_input(name: str) -> str:
    """USD input name (without `inputs:`) of a model parameter: `ggx.alpha -> ggx:alpha`."""
    return name.replace(".", ":")


def input_to_param(name: str) -> str:
    """Model parameter of a USD input name (with or without `inputs:`)."""
    if name.startswith("inputs:"):
        name = name[len("inputs:"):]
    return name.replace(":", ".")


def prim_name(text: str) -> str:
    """A valid USD prim name from any label (invalid characters become `_`)."""
    name = re.sub(r"[^A-Za-z0-9_]", "_", text)
    return name if name and not name[0].isdigit() else f"m_{name}"


def write_material_layer(fits: Mapping[str, FitResult], path) -> Path:
    """Write `fits` (material name -> result) as a `.usda` layer at `path` (atomically)."""
    from pxr import Sdf, Usd, UsdShade

    path = Path(path)
    stage = Usd.Stage.CreateInMemory()
    root = stage.DefinePrim("/Materials", "Scope")
    stage.SetDefaultPrim(root)
    used = set()
    for label, result in fits.items():
        name = prim_name(label)
        while name in used:
            name += "_"
        used.add(name)
        material = UsdShade.Material.Define(stage, f"/Materials/{name}")
        shader = UsdShade.Shader.Define(stage, f"/Materials/{name}/Shader")
        shader.CreateIdAttr(SHADER_ID_PREFIX + result.model)
        for param, value in result.params.items():
            if isinstance(value, list):
                inp = shader.CreateInput(param_to_input(param), Sdf.ValueTypeNames.Color3f)
                inp.Set(tuple(float(v) for v in value))
            else:
                inp = shader.CreateInput(param_to_input(param), Sdf.ValueTypeNames.Float)
                inp.Set(float(value))
        out = shader.CreateOutput("surface", Sdf.ValueTypeNames.Token)
        material.CreateSurfaceOutput().ConnectToSource(out)
        material.GetPrim().SetCustomDataByKey("brdf:source", result.source or label)
        material.GetPrim().SetCustomDataByKey("brdf:loss", result.loss)
        for key, value in result.losses.items():
            material.GetPrim().SetCustomDataByKey(f"brdf:losses:{key}", float(value))
    with atomic_path(path) as tmp:
        tmp.write_text(stage.GetRootLayer().ExportToString())
    return path
