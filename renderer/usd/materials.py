"""UsdShade materials as `brdf` models: the material table of a scene.

**Binding.** `UsdShade.MaterialBindingAPI.ComputeBoundMaterial` with the `full` purpose (which
falls back to `allPurpose`), per gprim and per `GeomSubset` of the `materialBind` family.
A gprim without a usable material gets a Lambertian of its constant `displayColor` (the
mean when it is not constant, warned), or of grey 0.18 when it has none.

**Surface shader**, from the first render context of `RENDER_CONTEXTS` that the material
connects: `brdf` (the workbench's exact fitted model), `mtlx` (MaterialX), then the universal
`outputs:surface`. `MaterialCollector(contexts=...)` chooses others (e.g. `("",)` for what every
renderer sees). By `info:id`:

- `UsdPreviewSurface` (universal context) and `ND_UsdPreviewSurface_surfaceshader` (MaterialX):
  `brdf.surfaces.preview`, the specification's current rule (metallic workflow
  `F0 = lerp(R, diffuseColor, metallic)`, `F90 = lerp(1, diffuseColor, metallic)`,
  `GeneralizedSchlick` Fresnel); its module docstring documents every input.
- `ND_open_pbr_surface_surfaceshader` and `ND_standard_surface_surfaceshader` (MaterialX, any
  version suffix): `brdf.surfaces.open_pbr` and `brdf.surfaces.standard_surface`.
- Whatever a mapping cannot represent is warned, naming the input and the shader.
- **Textures** (`renderer.usd.textures`): a `UsdPreviewSurface` input of
  `renderer.textures.TEXTURABLE` (`diffuseColor`, `specularColor`, `roughness`, `metallic`,
  `normal`, `opacity` with `opacityThreshold` cut-outs) connected to a `UsdUVTexture` output is recorded in
  `MaterialRecord.textures`, and the renderers evaluate it per point; the record's model is
  built with every lobe kept (`brdf.surfaces.preview.to_brdf(all_lobes=True)`) from the
  texture's mean value (its fallback when unreadable), which is what a renderer without
  textures sees. Other inputs driven by a texture or another shader use the model's default
  (warned). The MaterialX
  materials of a stage's `.mtlx` references arrive through `renderer.usd.materialx`.
- **MaterialX node graphs** (a shader whose id is a MaterialX nodedef, `ND_...`): inputs
  connected to nodes are reduced on the host (`renderer.usd.mtlx_graphs`); one that reads an
  image makes the material textured through the same per-point slots
  (`renderer.usd.mtlx_textures`).
- **Cut-away materials** (`MaterialCollector.cut_away`): a UsdPreviewSurface whose constant
  `opacity` is below a positive `opacityThreshold` is not there; the loader drops the
  triangles bound to it (warned). Both values are those the surface is built from: authored,
  reached through interface connections, or reduced from MaterialX node graphs.
- `emissiveColor` (or the MaterialX emission) is the material's emitted radiance; emitting
  triangles become area lights.
- `info:id = "brdf:<model>"`: the registry model `brdf.get_model(model)`, built from the
  shader's inputs, named as the model's parameters by `fitting.usd_export.input_to_param`
  (USD property names hold neither `.` nor `-`: a sum's `ggx.alpha` is written
  `inputs:ggx:alpha`, `blinn-phong.ks` is `inputs:blinn_phong:ks`). Scalars broadcast to RGB
  parameters; missing parameters take their defaults and unknown inputs are ignored (both
  warned, naming the inputs the model expects).
- anything else is warned, and the gprim falls back to its `displayColor`.

`MaterialRecord.source` names what was read: `UsdPreviewSurface`, `mtlx:<node>` (e.g.
`mtlx:open_pbr_surface`) or `brdf:<model>`.

**Mitsuba ground truth** (stored as `MaterialRecord.mitsuba`, for the Mitsuba reference
renderer), found in this order:

1. the material's `outputs:mitsuba:surface` (the `mitsuba` render context) connected to a
   shader with `info:id = "mitsuba:<plugin>"`: the dict `{"type": "<plugin>", ...}` with one
   entry per input: numbers, booleans and strings as they are, a 3-vector as
   `{"type": "rgb", "value": [...]}`, and an input connected to another `mitsuba:` shader as
   that shader's nested dict (e.g. `twosided` around a `roughconductor`);
2. a string attribute `mitsuba:bsdf` on the material prim holding the dict as JSON.
"""

from __future__ import annotations

import json
import re
from typing import Any, NamedTuple

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade

import brdf
from brdf import Lambertian
from brdf.surfaces import SHADING_MODELS, preview
from common.colour import as_rgb
from fitting.usd_export import input_to_param, param_to_input
from renderer.scene import MaterialRecord
from renderer.textures import NUM_SLOTS, SLOTS, TEXTURABLE, MaterialTextures
from renderer.usd import mtlx_graphs, mtlx_textures
from renderer.usd.opengl import material_overrides
from renderer.usd.textures import OUTPUT_CHANNELS, TextureReader
from renderer.usd.util import WarningLog

RENDER_CONTEXTS = ("brdf", "mtlx", "")
"""Render contexts of `outputs:surface` in the reader's order of preference ("" is the
universal one)."""
_MTLX_SURFACE = re.compile(r"^ND_(\w+?)_surfaceshader(_\w+)?$")
DEFAULT_COLOR = (0.18, 0.18, 0.18)


def python_value(value):
    """A USD value as plain Python/NumPy: vectors and arrays as float arrays, tokens and
    asset paths as strings."""
    if isinstance(value, (Gf.Vec2f, Gf.Vec3f, Gf.Vec4f, Gf.Vec2d, Gf.Vec3d, Gf.Vec4d)):
        return np.asarray(value, dtype=np.float64)
    if isinstance(value, Sdf.AssetPath):
        return value.path
    if hasattr(value, "__len__") and not isinstance(value, str):
        try:
            return np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            return list(value)
    return value


class _Surface(NamedTuple):
    """A shading-model surface as read: its model, emitted radiance, textures
    (`MaterialTextures` or None) and `values`, the inputs as resolved (interface connections
    followed, node graphs reduced; a textured input at its model default)."""

    model: brdf.AbstractBRDF
    emission: np.ndarray
    textures: MaterialTextures | None
    values: dict


def _cut_away(surface: _Surface) -> bool:
    """Whether a UsdPreviewSurface's resolved constant `opacity` is below its positive
    resolved `opacityThreshold` (a textured opacity is cut per point instead)."""
    if surface.textures is not None and surface.textures.textures("opacity"):
        return False
    opacity, threshold = (float(np.asarray(surface.values.get(name, default)).reshape(-1)[0])
                          for name, default in (("opacity", 1.0), ("opacityThreshold", 0.0)))
    return 0.0 < threshold and opacity < threshold


class MaterialCollector:
    """Builds the material table while the loader walks the stage.

    `material_for(prim)` returns the table row for a gprim or `GeomSubset`; `records` is the
    table. Materials are read once per prim path; fallbacks are shared per colour.
    `contexts` lists the render contexts of the surface output to read, in order of
    preference (default `RENDER_CONTEXTS`).
    """

    def __init__(self, time: Usd.TimeCode, log: WarningLog,
                 contexts: tuple[str, ...] = RENDER_CONTEXTS):
        self.time, self.log, self.contexts = time, log, tuple(contexts)
        self.textures = TextureReader(time, log)
        self.graphs = mtlx_graphs.GraphEvaluator(time)
        self.records: list[MaterialRecord] = []
        self._by_material: dict[str, int | None] = {}
        self._by_color: dict[tuple, int] = {}  # (source, r, g, b) -> row
        self.cut_away: set[int] = set()
        """Rows whose surfaces are not there: a constant `opacity` below a positive
        `opacityThreshold`, both as resolved for the surface (UsdPreviewSurface's cut-out
        rule); the loader drops their triangles, so every mode and the reference see the
        same scene."""

    # -- public ------------------------------------------------------------------------------
    def material_for(self, prim: Usd.Prim, gprim: Usd.Prim | None = None) -> int:
        """Row of the material bound to `prim` (a gprim or one of its subsets); `gprim`
        supplies the `displayColor` fallback (default: `prim` itself)."""
        material, _ = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial(UsdShade.Tokens.full)
        if material:
            row = self._material_row(material)
            if row is not None:
                return row
        return self._fallback_row(gprim or prim)

    # -- fallbacks ---------------------------------------------------------------------------
    def _color_row(self, color, source, name) -> int:
        key = (source, *np.round(color, 6))
        if key not in self._by_color:
            model = Lambertian(np.asarray(color, dtype=np.float32))
            record = MaterialRecord(name=name, model=model, source=source, emission=np.zeros(3))
            self._by_color[key] = self._append(record)
        return self._by_color[key]

    def _fallback_row(self, prim) -> int:
        primvar = UsdGeom.PrimvarsAPI(prim).GetPrimvar("displayColor")
        if primvar and primvar.HasAuthoredValue():
            values = primvar.ComputeFlattened(self.time)
            if values is not None and len(values):
                values = np.asarray(values, dtype=np.float64).reshape(-1, 3)
                if primvar.GetInterpolation() != UsdGeom.Tokens.constant and len(values) > 1:
                    self.log.add("non-constant displayColor is averaged", prim.GetPath())
                color = self._unit(values.mean(axis=0), "displayColor", prim.GetPath())
                name = "displayColor (" + ", ".join(f"{c:.4g}" for c in color) + ")"
                return self._color_row(color, "displayColor", name)
        return self._color_row(np.asarray(DEFAULT_COLOR), "default", "default")

    def _append(self, record: MaterialRecord) -> int:
        self.records.append(record)
        return len(self.records) - 1

    def _unit(self, value, what, path) -> np.ndarray:
        v = as_rgb(value)
        if (v < 0).any() or (v > 1).any() or not np.isfinite(v).all():
            self.log.add(f"{what} outside [0, 1] clipped", path)
            v = np.clip(np.nan_to_num(v), 0.0, 1.0)
        return v

    # -- materials ---------------------------------------------------------------------------
    def _material_row(self, material: UsdShade.Material) -> int | None:
        path = str(material.GetPath())
        if path not in self._by_material:
            self._by_material[path] = self._read_material(material)
        return self._by_material[path]

    def _read_material(self, material: UsdShade.Material) -> int | None:
        path = material.GetPath()
        mitsuba = self._mitsuba(material)
        found = self._surface_shader(material)
        if found is None:
            self.log.add("material without a surface shader; displayColor used", path)
            return None
        shader, context = found
        shader_id = shader.GetIdAttr().Get() or ""
        inputs = {
            inp.GetBaseName(): python_value(inp.Get(self.time))
            for inp in shader.GetInputs()
            if inp.GetAttr().HasAuthoredValue()
        }
        inputs.update(self._custom_attributes(material.GetPrim()))
        node = self._shading_node(shader_id)
        surface = None
        if node is not None:
            surface = self._surface(shader, node)
            model, emission = surface.model, surface.emission
            source = node if context == "" and node == "UsdPreviewSurface" else f"mtlx:{node}"
        elif shader_id.startswith("brdf:"):
            model = self._registry_model(shader, shader_id[len("brdf:") :])
            if model is None:
                return None
            emission, source = np.zeros(3), shader_id
        else:
            self.log.add(
                f"surface shader id {shader_id!r} is not supported; displayColor used",
                shader.GetPath(),
            )
            return None
        if node == "UsdPreviewSurface" and _cut_away(surface):
            self.log.add(f"opacity below opacityThreshold: the surfaces bound to {path} are cut "
                         "out (not rendered)", shader.GetPath())
            self.cut_away.add(len(self.records))
        return self._append(
            MaterialRecord(
                name=str(path),
                model=model,
                source=source,
                emission=emission,
                mitsuba=mitsuba,
                inputs=inputs,
                textures=surface.textures if surface is not None else None,
                opengl=material_overrides(material.GetPrim(), self.time),
            )
        )

    def _surface_shader(self, material) -> tuple[UsdShade.Shader, str] | None:
        """The shader of the first connected context of `self.contexts`, and that context."""
        for context in self.contexts:
            output = material.GetSurfaceOutput(context)
            if not output:
                continue
            sources = output.GetConnectedSources()[0]
            if not sources:
                continue
            shader = UsdShade.Shader(sources[0].source.GetPrim())
            if shader:
                return shader, context
        return None

    @staticmethod
    def _shading_node(shader_id: str) -> str | None:
        """The node of `brdf.surfaces.SHADING_MODELS` that a shader id names, or None."""
        if shader_id in SHADING_MODELS:
            return shader_id
        match = _MTLX_SURFACE.match(shader_id)
        return match.group(1) if match and match.group(1) in SHADING_MODELS else None

    def _custom_attributes(self, prim) -> dict:
        out = {}
        for attr in prim.GetAttributes():
            name = attr.GetName()
            if attr.IsCustom() and attr.HasAuthoredValue():
                out[name] = python_value(attr.Get(self.time))
        return out

    def _input_value(self, shader, name, default, textured: dict | None = None):
        """An input's value, following interface connections. A `UsdUVTexture` output
        driving it is recorded in `textured` (`{name: (node, channels)}`) where given, and
        the texture's mean value is returned; any other shader output is warned and
        `default` is used."""
        inp = shader.GetInput(name)
        if not inp:
            return default
        attrs = inp.GetValueProducingAttributes()
        if not attrs:
            return default
        attr = attrs[0]
        if UsdShade.Output.IsOutput(attr):
            source = UsdShade.Shader(attr.GetPrim())
            output = attr.GetBaseName()
            if (textured is not None and name in TEXTURABLE
                    and self.textures.is_texture(source) and output in OUTPUT_CHANNELS):
                node = self.textures.node(source)
                channels = OUTPUT_CHANNELS[output]
                textured[name] = [(node, channels[min(k, len(channels) - 1)])
                                  for k in range(SLOTS[name][1])]
                if name in ("normal", "opacity"):  # the renderers apply them per point
                    return default
                return self._texture_mean(textured[name], np.size(default))
            self.log.add(
                f"textures and shader networks are ignored (input {name!r} uses its default)",
                shader.GetPath(),
            )
            return default
        value = attr.Get(self.time)
        return default if value is None else python_value(value)

    def _texture_mean(self, lookups, size):
        """The mean of texture lookups `[(node, channel) or None, ...]` (after `scale` and
        `bias`; the fallback where a node has no image; None, a constant channel, counts 0),
        as `size` values (one lookup repeated for a colour). Each image is averaged once
        (`TextureReader.image_mean`)."""
        means = []
        for lookup in lookups:
            if lookup is None:
                means.append(0.0)
                continue
            n = self.textures.nodes[lookup[0]]
            if n.image >= 0:
                mean = self.textures.image_mean(n.image) * n.scale + n.bias
            else:
                mean = n.fallback
            means.append(float(mean[lookup[1]]))
        return means[0] if size == 1 else np.resize(np.asarray(means, np.float64), size)

    def _surface(self, shader, node: str) -> _Surface:
        """The `_Surface` of a shading-model shader (`brdf.surfaces`), its notes warned;
        its `textures` for a textured UsdPreviewSurface or MaterialX surface
        (`renderer.usd.mtlx_textures`)."""
        module = SHADING_MODELS[node]
        if (shader.GetIdAttr().Get() or "").startswith("ND_"):
            return self._materialx_surface(shader, node, module)
        textured: dict | None = {} if node == "UsdPreviewSurface" else None
        values = {name: self._input_value(shader, name, default, textured)
                  for name, default in module.DEFAULTS.items()}
        surface = module.to_brdf(values, all_lobes=True) if textured else module.to_brdf(values)
        for note in surface.notes:
            self.log.add(note, shader.GetPath())
        bound = self._bound_textures(shader, surface.model, values, textured) if textured else None
        return _Surface(surface.model, surface.emission, bound, values)

    def _materialx_surface(self, shader, node: str, module) -> _Surface:
        """`_surface` of a MaterialX surface shader: its node graphs reduced
        (`renderer.usd.mtlx_graphs`); with an image among them, the material renders with
        its textures through the UsdPreviewSurface slots (`renderer.usd.mtlx_textures`)."""
        connected = mtlx_textures.connected_inputs(shader)
        graphs = mtlx_textures.graph_values(shader, self.graphs, self.log)
        values = {}
        for name, default in module.DEFAULTS.items():
            value = graphs.get(name)
            if name in connected and (value is None or not value.constant):
                values[name] = default  # a graph that did not reduce (warned) or a texture
            elif value is None:
                values[name] = self._input_value(shader, name, default)
            else:
                numbers = mtlx_graphs.resized(value, np.size(default)).numbers()
                values[name] = float(numbers[0]) if np.size(default) == 1 else numbers
        per_point = {n for names in mtlx_textures.SLOT_INPUTS[node].values() for n in names}
        for name in sorted(n for n, v in graphs.items() if not v.constant and n not in per_point):
            self.log.add(f"MaterialX input {name!r} is textured but has no per-point slot; "
                         "its default is used", shader.GetPath())
        surface = module.to_brdf(values)
        if all(v.constant for v in graphs.values()):
            return self._untextured(shader, surface, values)
        preview_values, lookups = self._materialx_slots(shader, node, graphs, values)
        if not lookups:
            return self._untextured(shader, surface, values)
        textured = preview.to_brdf(preview_values, all_lobes=True)
        for note in textured.notes:
            self.log.add(note, shader.GetPath())
        if node != "UsdPreviewSurface":
            self.log.add(f"textured {node} renders with UsdPreviewSurface's lobes at each point "
                         "(its coat, sheen and specular tint are not represented)",
                         shader.GetPath())
        bound = self._bound_textures(shader, textured.model, preview_values, lookups)
        return _Surface(textured.model, surface.emission, bound, preview_values)

    def _untextured(self, shader, surface, values) -> _Surface:
        """The `_Surface` of a `brdf.surfaces` result without textures, built from the
        inputs `values`; its notes warned."""
        for note in surface.notes:
            self.log.add(note, shader.GetPath())
        return _Surface(surface.model, surface.emission, None, values)

    def _materialx_slots(self, shader, node, graphs, values):
        """`(preview values, {slot: [(node, channel) or None, ...]})` of a MaterialX
        surface with textured graphs (`None`: a constant channel); a slot that does not
        reduce is warned and keeps UsdPreviewSurface's default."""
        try:
            slots = mtlx_textures.slot_values(node, graphs, values)
        except mtlx_graphs.Unsupported as exc:
            self.log.add(f"MaterialX textures: {exc}; the material renders without them",
                         shader.GetPath())
            return {}, {}
        preview_values, lookups = dict(preview.DEFAULTS), {}
        for slot, value in slots.items():
            count = SLOTS[slot][1]
            channels = mtlx_graphs.resized(value, count).channels
            constant = np.array([c.bias if c.constant else 0.0 for c in channels])
            if value.constant or (slot == "normal" and not value.tangent_normal):
                if not value.constant:
                    self.log.add("MaterialX normal not from a normalmap node; ignored",
                                 shader.GetPath())
                elif slot != "normal":
                    preview_values[slot] = float(constant[0]) if count == 1 else constant
                continue
            try:
                reads = [None if c.constant else mtlx_textures.channel_lookup(c)
                         for c in channels]
            except mtlx_graphs.Unsupported as exc:
                self.log.add(f"MaterialX input of {slot}: {exc}; its default is used",
                             shader.GetPath())
                continue
            placed = iter(self.textures.lookups([r for r in reads if r is not None],
                                                shader.GetPath()))
            lookups[slot] = [None if r is None else next(placed) for r in reads]
            if slot not in ("normal", "opacity"):  # the renderers apply those per point
                preview_values[slot] = self._texture_mean(lookups[slot], count) + (
                    constant if count > 1 else float(constant[0]))
        return preview_values, lookups

    def _bound_textures(self, shader, model, values, textured) -> MaterialTextures:
        """The `MaterialTextures` of a material whose inputs `textured` names
        (`{slot: [(node, channel) or None, ...]}`, None: that channel's constant in
        `values`)."""
        nodes = list(dict.fromkeys(lookup[0] for reads in textured.values()
                                   for lookup in reads if lookup is not None))
        constant = np.zeros(NUM_SLOTS, np.float32)
        sources = {}
        for name, (first, count) in SLOTS.items():
            constant[first: first + count] = np.resize(
                np.asarray(values[name], np.float64).reshape(-1), count)
            for k, lookup in enumerate(textured.get(name, ())):
                if lookup is not None:
                    sources[first + k] = (nodes.index(lookup[0]), lookup[1])
        primvars = list(dict.fromkeys(self.textures.nodes[n].primvar for n in nodes
                                      if self.textures.nodes[n].primvar is not None))
        if len(primvars) > 1:
            self.log.add(f"textures of one material read several uv sets {primvars}; "
                         f"{primvars[0]!r} is used for all", shader.GetPath())
        return MaterialTextures(model, tuple(nodes), sources, constant,
                                primvars[0] if primvars else "st",
                                self.textures.uv_fallback[nodes[0]])

    def _registry_model(self, shader, name):
        path = shader.GetPath()
        try:
            spec = brdf.get_model(name)
        except ValueError as exc:
            self.log.add(f"unknown brdf model ({exc})", path)
            return None
        wanted = {p.name: p for p in spec.params}
        given = {input_to_param(inp.GetBaseName()): inp for inp in shader.GetInputs()}
        unknown = sorted(inp.GetFullName() for pname, inp in given.items() if pname not in wanted)
        if unknown:
            expected = ", ".join(f"inputs:{param_to_input(pname)}" for pname in wanted)
            self.log.add(
                f"unknown inputs {unknown} of brdf model {name!r} ignored "
                f"(the model's inputs: {expected})",
                path,
            )
        params = {}
        for pname, p in wanted.items():
            if pname not in given:
                self.log.add(
                    f"parameter {pname!r} (inputs:{param_to_input(pname)}) of brdf model "
                    f"{name!r} missing; default {p.default} used",
                    path,
                )
                params[pname] = np.full(p.shape, p.default, dtype=np.float32)
                continue
            value = self._input_value(shader, given[pname].GetBaseName(), p.default)
            arr = np.asarray(value, dtype=np.float64)
            if arr.size not in (1, int(np.prod(p.shape, dtype=int))):
                self.log.add(
                    f"parameter {pname!r} of brdf model {name!r} has {arr.size} values, "
                    f"expected shape {p.shape}; default used",
                    path,
                )
                arr = np.asarray(p.default)
            params[pname] = np.broadcast_to(
                arr.reshape(-1) if arr.size > 1 else arr.reshape(()), p.shape
            ).astype(np.float32)
        try:
            return spec(**params)
        except ValueError as exc:
            self.log.add(f"invalid brdf model parameters ({exc}); displayColor used", path)
            return None

    # -- Mitsuba ground truth ------------------------------------------------------------------
    def _mitsuba(self, material) -> dict | None:
        output = material.GetSurfaceOutput("mitsuba")
        if output:
            sources = output.GetConnectedSources()[0]
            if sources:
                result = self._mitsuba_shader(UsdShade.Shader(sources[0].source.GetPrim()), 0)
                if result is not None:
                    return result
        attr = material.GetPrim().GetAttribute("mitsuba:bsdf")
        if attr and attr.HasAuthoredValue():
            text = attr.Get(self.time)
            try:
                value = json.loads(text)
            except (TypeError, json.JSONDecodeError) as exc:
                self.log.add(f"mitsuba:bsdf is not valid JSON ({exc}); ignored", material.GetPath())
                return None
            if not isinstance(value, dict) or "type" not in value:
                self.log.add(
                    "mitsuba:bsdf is not a Mitsuba dict with a 'type'; ignored", material.GetPath()
                )
                return None
            return value
        return None

    def _mitsuba_shader(self, shader, depth) -> dict | None:
        shader_id = (shader.GetIdAttr().Get() or "") if shader else ""
        if not shader_id.startswith("mitsuba:") or depth > 16:
            self.log.add(
                "mitsuba render-context shader needs info:id 'mitsuba:<plugin>'; ignored",
                shader.GetPath() if shader else "?",
            )
            return None
        out: dict[str, Any] = {"type": shader_id[len("mitsuba:") :]}
        for inp in shader.GetInputs():
            name = inp.GetBaseName()
            sources = inp.GetConnectedSources()[0]
            if sources:
                nested = self._mitsuba_shader(
                    UsdShade.Shader(sources[0].source.GetPrim()), depth + 1
                )
                if nested is not None:
                    out[name] = nested
                continue
            value = python_value(inp.Get(self.time))
            if isinstance(value, np.ndarray) and value.shape == (3,):
                out[name] = {"type": "rgb", "value": [float(x) for x in value]}
            elif isinstance(value, np.generic):
                out[name] = value.item()
            else:
                out[name] = value
        return out
