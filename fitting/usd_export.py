"""Fitted materials as a USD layer that every renderer can show, and the workbench reads
back exactly.

One `UsdShade.Material` per fitted sample set, at `/Materials/<name>`, with three surface
outputs:

| output (render context) | shader | what it is |
| --- | --- | --- |
| `outputs:surface` (universal) | `PreviewSurface`, `info:id = "UsdPreviewSurface"` | the best UsdPreviewSurface stand-in (`fitting.approximations`): usdview, Omniverse, Houdini, Blender and every Hydra delegate render it |
| `outputs:brdf:surface` (`brdf`) | `Shader`, `info:id = "brdf:<model>"` (for example `brdf:ggx+lambert`) | the exact fit: inputs are the model's parameters, scalars as `float`, RGB as `color3f` |
| `outputs:mtlx:surface` (`mtlx`) | `SR_<name>`, `info:id = "ND_open_pbr_surface_surfaceshader"` (or `ND_standard_surface_surfaceshader`) | the best OpenPBR Surface and Autodesk Standard Surface stand-ins, one per variant of the material's variant set `mtlxSurface` (`open_pbr_surface`, selected by default, and `standard_surface`; or the ones chosen, first selected); a MaterialX document built with the `materialx` package (`common.mtlx`), checked by its `validate()`, written as UsdShade prims as `usdMtlx` does and as a `.mtlx` file beside the layer, where the first surface's material is `<name>` and the other's `<name>_<surface>` |

Readers pick the context they know; the workbench prefers `brdf` (`renderer.usd.materials`).

**customData** on the material prim (nested dictionaries under `brdf`): `brdf:source`,
`brdf:loss` (the optimised loss's name), `brdf:losses:<name>` (every loss of the fit), and
per stand-in `brdf:approximations:<UsdPreviewSurface|open_pbr_surface|standard_surface>:`
`variant` (the
candidate chosen), `log` (its own `log` loss) and `reference` (`samples`: against the fit's
samples, when `write_material_layer` is given them; `fit`: against the fitted model on a
uniform plan).

**Input names.** A USD property name is a list of identifiers (`[A-Za-z_][A-Za-z0-9_]*`)
joined by the namespace separator `:`, so neither the `.` of a summed model's parameter nor
the `-` of a lobe name can appear in it. The rule, in both directions:

| parameter | input |
| --- | --- |
| `alpha_u` (a single lobe's parameter) | `inputs:alpha_u` |
| `ggx.alpha` | `inputs:ggx:alpha` |
| `blinn-phong.ks` | `inputs:blinn_phong:ks` |
| `ggx-conductor.edge_tint` | `inputs:ggx_conductor:edge_tint` |

`.` becomes `:`, and in the lobe part (every token but the last) `-` becomes `_`. It is
reversible because lobe names contain no `_` and parameter names no `-`; `param_to_input`
raises `ValueError` for a name that breaks this. `param_to_input` and `input_to_param` are
the two directions; the renderer's loader (`renderer.usd.materials`) uses `input_to_param`.
"""

from __future__ import annotations

import contextlib
import re
from collections.abc import Mapping, Sequence
from pathlib import Path

from common.atomic import atomic_path

from .approximations import Approximation, approximate
from .result import FitResult
from .samples import Samples

MTLX_SURFACES = ("open_pbr_surface", "standard_surface")
"""The MaterialX surface shaders a fitted layer can carry (`write_material_layer`)."""
MTLX_VARIANT_SET = "mtlxSurface"
"""The variant set choosing which of them the material's `outputs:mtlx:surface` reads."""
SHADER_ID_PREFIX = "brdf:"
RENDER_CONTEXT = "brdf"
"""The render context of the exact fitted shader (`outputs:brdf:surface`)."""


_IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def param_to_input(name: str) -> str:
    """USD input name (without `inputs:`) of a model parameter: `ggx.alpha -> ggx:alpha`,
    `blinn-phong.ks -> blinn_phong:ks` (the rule in the module docstring).

    Raises `ValueError` when `name` has no reversible USD spelling (a lobe name with `_`, a
    parameter name with `-`, or characters that no USD identifier can hold).
    """
    *lobes, param = name.split(".")
    if any("_" in lobe for lobe in lobes) or "-" in param:
        raise ValueError(
            f"parameter {name!r} has no reversible USD input name (lobe names may not "
            "contain '_', parameter names may not contain '-')"
        )
    tokens = [lobe.replace("-", "_") for lobe in lobes] + [param]
    if not all(_IDENTIFIER.fullmatch(token) for token in tokens):
        raise ValueError(f"parameter {name!r} has no valid USD input name")
    return ":".join(tokens)


def input_to_param(name: str) -> str:
    """Model parameter of a USD input name (with or without `inputs:`): `ggx:alpha ->
    ggx.alpha`, `blinn_phong:ks -> blinn-phong.ks`; the inverse of `param_to_input`."""
    if name.startswith("inputs:"):
        name = name[len("inputs:"):]
    *lobes, param = name.split(":")
    return ".".join([lobe.replace("_", "-") for lobe in lobes] + [param])


def prim_name(text: str) -> str:
    """A valid USD prim name from any label (invalid characters become `_`)."""
    name = re.sub(r"[^A-Za-z0-9_]", "_", text)
    return name if name and not name[0].isdigit() else f"m_{name}"


def define_shader(stage, path: str, result: FitResult):
    """Define at `path` of `stage` the `brdf:<model>` shader of a fit (inputs as in the module
    docstring) and return it (a `UsdShade.Shader` with an `outputs:surface`)."""
    from pxr import Sdf, UsdShade

    shader = UsdShade.Shader.Define(stage, path)
    shader.CreateIdAttr(SHADER_ID_PREFIX + result.model)
    for param, value in result.params.items():
        if isinstance(value, list):
            inp = shader.CreateInput(param_to_input(param), Sdf.ValueTypeNames.Color3f)
            inp.Set(tuple(float(v) for v in value))
        else:
            inp = shader.CreateInput(param_to_input(param), Sdf.ValueTypeNames.Float)
            inp.Set(float(value))
    shader.CreateOutput("surface", Sdf.ValueTypeNames.Token)
    return shader



def write_material_layer(fits: Mapping[str, FitResult], path,
                         samples: Mapping[str, Samples] | None = None,
                         surfaces: Sequence[str] = MTLX_SURFACES) -> Path:
    """Write `fits` (material name -> result) as a `.usda` layer at `path` and its MaterialX
    materials as a MaterialX document beside it (`path` with the suffix `.mtlx`), both
    atomically; see the module docstring.

    **Arguments:**

    - `fits`: the fitted results by material name (prim names are made valid and unique).
    - `path`: the `.usda` file to write.
    - `samples`: the samples each fit was made from, by the same names; the stand-ins are
      chosen and scored against them (against the fitted model where a name is missing).
    - `surfaces`: the MaterialX surface shaders written (`MTLX_SURFACES`, in order of
      preference: the first is the `mtlx` surface's variant selected by default).

    A result whose parameters no model accepts (a failed fit) gets its exact shader only,
    and the reason in `customData` (`brdf:approximations:error`); the others go on.

    **Returns:** `path`.
    """
    from pxr import Usd, UsdGeom

    from common import mtlx

    unknown = [name for name in surfaces if name not in MTLX_SURFACES]
    if unknown or not surfaces:
        raise ValueError(f"MaterialX surfaces {unknown or list(surfaces)} are not among "
                         f"{', '.join(MTLX_SURFACES)}")
    path = Path(path)
    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    root = stage.DefinePrim("/Materials", "Scope")
    stage.SetDefaultPrim(root)
    doc = mtlx.new_document()
    used = set()
    for label, result in fits.items():
        name = prim_name(label)
        while name in used:
            name += "_"
        used.add(name)
        try:
            stand_ins = approximate(result.brdf(), (samples or {}).get(label))
        except ValueError as exc:  # parameters no model accepts (a failed fit): exact shader only
            stand_ins = {}
            error = f"no stand-ins: {exc}"
        material = write_material(stage, f"/Materials/{name}", label, result, stand_ins)
        if not stand_ins:
            material.GetPrim().SetCustomDataByKey("brdf:approximations:error", error)
            continue
        variants = material.GetPrim().GetVariantSets().AddVariantSet(MTLX_VARIANT_SET)
        for k, surface in enumerate(surfaces):
            node = mtlx.surface_material(doc, name if k == 0 else f"{name}_{surface}", surface,
                                         stand_ins[surface].inputs)
            variants.AddVariant(surface)
            variants.SetVariantSelection(surface)
            with variants.GetVariantEditContext():
                mtlx.author_material(node, stage, material.GetPath())
        variants.SetVariantSelection(surfaces[0])
    ok, message = mtlx.validate(doc)
    if not ok:
        raise ValueError(f"{path}: the MaterialX document does not validate: {message}")
    with contextlib.ExitStack() as stack:
        usda = stack.enter_context(atomic_path(path))
        usda.write_text(stage.GetRootLayer().ExportToString())
        mtlx_file = stack.enter_context(atomic_path(path.with_suffix(".mtlx")))
        mtlx.write_document(doc, mtlx_file)
    return path


def write_material(stage, material_path: str, label: str, result: FitResult,
                   stand_ins: Mapping[str, Approximation], *, shader_name: str = "Shader"):
    """Define (or, over a sublayered stage, override) the material at `material_path`: its
    exact `brdf:` shader `shader_name` on the `brdf` render context, the UsdPreviewSurface
    stand-in (if `stand_ins` has one) on the universal `outputs:surface`, and the fit's
    source (`label` when the result names none), losses and stand-in errors as `customData`.
    Returns the `UsdShade.Material`."""
    from pxr import UsdShade

    material = UsdShade.Material.Define(stage, material_path)
    shader = define_shader(stage, f"{material_path}/{shader_name}", result)
    material.CreateSurfaceOutput(RENDER_CONTEXT).ConnectToSource(shader.GetOutput("surface"))

    if "UsdPreviewSurface" in stand_ins:
        material.CreateSurfaceOutput().ConnectToSource(_preview_shader(
            stage, f"{material_path}/PreviewSurface", stand_ins["UsdPreviewSurface"].inputs))

    prim = material.GetPrim()
    prim.SetCustomDataByKey("brdf:source", result.source or label)
    prim.SetCustomDataByKey("brdf:loss", result.loss)
    for key, value in result.losses.items():
        prim.SetCustomDataByKey(f"brdf:losses:{key}", float(value))
    for name, approximation in stand_ins.items():
        key = f"brdf:approximations:{name}"
        prim.SetCustomDataByKey(f"{key}:variant", approximation.variant)
        prim.SetCustomDataByKey(f"{key}:log", float(approximation.log_loss))
        prim.SetCustomDataByKey(f"{key}:reference", approximation.reference)
    return material


def _preview_shader(stage, shader_path: str, inputs: Mapping):
    """A `UsdPreviewSurface` shader with `inputs`, each typed as the shader's Sdr
    definition declares it; returns its `outputs:surface`."""
    from pxr import Sdf, Sdr, UsdShade

    node = Sdr.Registry().GetShaderNodeByIdentifier("UsdPreviewSurface")
    shader = UsdShade.Shader.Define(stage, shader_path)
    shader.CreateIdAttr("UsdPreviewSurface")
    for name, value in inputs.items():
        sdf_type = node.GetShaderInput(name).GetTypeAsSdfType().GetSdfType()
        shader.CreateInput(name, sdf_type).Set(
            tuple(float(v) for v in value) if isinstance(value, tuple) else value)
    return shader.CreateOutput("surface", Sdf.ValueTypeNames.Token)


UNKNOWN_TO_USD_CORE = ("brdf:", "ND_")
"""Shader ids that usd-core's shader registry cannot know: the workbench's own and
MaterialX nodedefs (known to USD builds with MaterialX)."""


def schema_errors(path) -> list[str]:
    """The errors of every validator that usd-core registers (`UsdValidation`: shader
    inputs typed as their Sdr definitions, encapsulation, bindings, stage metadata, ...) on
    the layer at `path`, one line each naming its validator; a shader id of
    `UNKNOWN_TO_USD_CORE` not being in usd-core's registry is not an error here."""
    from pxr import Usd, UsdValidation

    registry = UsdValidation.ValidationRegistry()
    names = [m.name for m in registry.GetAllValidatorMetadata() if not m.isSuite]
    context = UsdValidation.ValidationContext(registry.GetOrLoadValidatorsByName(names))
    stage = Usd.Stage.Open(str(path))
    unknown = tuple(f"shaderId '{prefix}" for prefix in UNKNOWN_TO_USD_CORE)
    return [f"{e.GetValidator().GetMetadata().name}: {e.GetMessage()}"
            for e in context.Validate(stage)
            if e.GetType() == UsdValidation.ValidationErrorType.Error
            and not (e.GetMessage().startswith(unknown) and "not found in sdrRegistry" in e.GetMessage())]
