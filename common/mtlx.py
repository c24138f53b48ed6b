"""MaterialX documents with the `materialx` package, and their translation into UsdShade.

usd-core ships no MaterialX file format plugin (`usdMtlx`), so a stage that references a
`.mtlx` file cannot compose it; this module reads the document with MaterialX itself and
writes the same prims `usdMtlx` would, into a layer or into a given stage:

| MaterialX | UsdShade |
| --- | --- |
| `<surfacematerial name="M">` | `Material` at `<root>/Materials/M`; `outputs:mtlx:surface` (and `outputs:mtlx:displacement`) connected to its shader |
| a shader node `SR` (`open_pbr_surface`, `standard_surface`, `UsdPreviewSurface`, ...) | `Shader` child of the material, `info:id` = its nodedef's name (`ND_open_pbr_surface_surfaceshader`), one typed input per authored input, output `outputs:surface` (a `surfaceshader`; other outputs keep their names) |
| a shader node alone | also at `<root>/Shaders/SR` |
| `nodename="n"` | the upstream node as a sibling `Shader`, connected to its `outputs:<output or out>` |
| `nodegraph="NG"` | a `NodeGraph` child `NG` holding its nodes; `outputs:<name>` connected inside; `interfacename` inputs connect to the graph's `inputs:` |
| `value` | the input's value, typed by the table `SDF_TYPES`; a `filename` resolved (with `fileprefix`) against the document's folder |

```python
from common import mtlx
doc = mtlx.read_document("materials.mtlx")      # MaterialXError names the file on failure
ok, message = mtlx.validate(doc)               # MaterialX's own Document.validate()
layer = mtlx.document_layer(doc)                # an anonymous Sdf layer, root /MaterialX
```

The standard data libraries (the nodedefs) come from the `materialx` package and are loaded
once per process (`libraries()`); every document made or read here uses them as its data
library, so `validate()` checks node inputs against their declarations.

This module imports nothing of the project (`common`'s rule).
"""

from __future__ import annotations

import functools
import os
import re
from pathlib import Path

import MaterialX as mx
from pxr import Sdf, Tf, Usd, UsdShade

SDF_TYPES = {
    "float": Sdf.ValueTypeNames.Float,
    "integer": Sdf.ValueTypeNames.Int,
    "boolean": Sdf.ValueTypeNames.Bool,
    "string": Sdf.ValueTypeNames.String,
    "filename": Sdf.ValueTypeNames.Asset,
    "color3": Sdf.ValueTypeNames.Color3f,
    "color4": Sdf.ValueTypeNames.Color4f,
    "vector2": Sdf.ValueTypeNames.Float2,
    "vector3": Sdf.ValueTypeNames.Float3,
    "vector4": Sdf.ValueTypeNames.Float4,
    "matrix33": Sdf.ValueTypeNames.Matrix3d,
    "matrix44": Sdf.ValueTypeNames.Matrix4d,
    "floatarray": Sdf.ValueTypeNames.FloatArray,
    "integerarray": Sdf.ValueTypeNames.IntArray,
}
"""MaterialX type -> USD value type; shader-valued types (`surfaceshader`, `BSDF`, ...)
become `token` outputs."""

_SHADER_OUTPUT = {"surfaceshader": "surface", "displacementshader": "displacement",
                  "volumeshader": "volume"}
_NAME = re.compile(r"[^A-Za-z0-9_]")


class MaterialXError(Exception):
    """A MaterialX document that cannot be read; the message names the file."""


@functools.cache
def libraries() -> mx.Document:
    """The standard data libraries of the `materialx` package (loaded once)."""
    lib = mx.createDocument()
    mx.loadLibraries(mx.getDefaultDataLibraryFolders(), mx.getDefaultDataSearchPath(), lib)
    return lib


def new_document() -> mx.Document:
    """An empty document whose data library is `libraries()`."""
    doc = mx.createDocument()
    doc.setDataLibrary(libraries())
    return doc


def read_document(path) -> mx.Document:
    """Read a `.mtlx` file (with its `xi:include`s) into a document with the standard
    libraries, or raise `MaterialXError` naming the file."""
    path = Path(path)
    if not path.is_file():
        raise MaterialXError(f"no such MaterialX file: {path}")
    doc = new_document()
    try:
        mx.readFromXmlFile(doc, str(path))
    except Exception as exc:  # noqa: BLE001 - MaterialX raises its own exception types
        raise MaterialXError(f"MaterialX cannot read {path}: {exc}") from None
    return doc


def write_document(doc: mx.Document, path) -> None:
    """Write `doc` as a `.mtlx` file at `path` (without its data library)."""
    mx.writeToXmlFile(doc, str(path))


def validate(doc: mx.Document) -> tuple[bool, str]:
    """MaterialX's own `Document.validate()`: `(ok, message)`."""
    ok, message = doc.validate()
    return bool(ok), message.strip()


def node_inputs(node: mx.Node) -> dict:
    """The authored input values of a node as plain Python (floats, tuples, strings);
    inputs connected to other nodes or graphs are left out."""
    out = {}
    for inp in node.getInputs():
        if inp.getNodeName() or inp.getNodeGraphString() or inp.getInterfaceName():
            continue
        if inp.getValueString():
            out[inp.getName()] = parse_value(inp.getType(), inp.getValueString())
    return out


CHANNELS = {"float": 1, "integer": 1, "boolean": 1, "vector2": 2, "color3": 3, "vector3": 3,
            "color4": 4, "vector4": 4, "matrix33": 9, "matrix44": 16}
"""How many numbers a value of each MaterialX numeric type holds."""
_SEPARATORS = re.compile(r"[\s,;]+")


def parse_value(mx_type: str, text: str):
    """A MaterialX value string as Python: numbers, booleans, strings, or tuples of floats
    for vector, colour and matrix types (`floatarray`, `integerarray`: tuples of any length).

    Numbers may be separated by commas (MaterialX's own `"0.5, 0.5"`), spaces (documents
    written by hand or by older tools: `"0.5 0.5"`) or semicolons, in any mix. Raises
    `ValueError` saying what the text is not (`'red' is not a float value`, or a count that
    does not fit the type: `'1, 2, 3' is not a vector2 value (3 numbers, 2 expected)`)."""
    if mx_type in ("string", "filename"):
        return text
    if mx_type == "stringarray":
        return tuple(word.strip() for word in text.split(","))
    article = "an" if mx_type[:1] in tuple("aeiou") else "a"
    if mx_type == "boolean":
        word = text.strip().lower()
        if word not in ("true", "false", "1", "0"):
            raise ValueError(f"{text!r} is not a boolean value (true or false)")
        return word in ("true", "1")
    words = [w for w in _SEPARATORS.split(text.strip()) if w]
    try:
        if mx_type == "integer" and len(words) == 1:
            return int(words[0])
        if mx_type == "integerarray":
            return tuple(int(w) for w in words)
        values = tuple(float(w) for w in words)
    except ValueError:
        raise ValueError(f"{text!r} is not {article} {mx_type} value") from None
    expected = CHANNELS.get(mx_type)
    if expected is not None and len(values) != expected:
        raise ValueError(f"{text!r} is not {article} {mx_type} value ({len(values)} numbers, "
                         f"{expected} expected)")
    if mx_type == "float":
        return values[0]
    if mx_type == "matrix33":
        return tuple(values[i:i + 3] for i in range(0, 9, 3))
    if mx_type == "matrix44":
        return tuple(values[i:i + 4] for i in range(0, 16, 4))
    return values


def prim_name(name: str) -> str:
    """A valid USD prim name for a MaterialX element name."""
    name = _NAME.sub("_", name)
    return name if name and not name[0].isdigit() else f"_{name}"


def surface_material(doc: mx.Document, name: str, node: str, inputs: dict) -> mx.Node:
    """Add a surface shader node of category `node` (e.g. `open_pbr_surface`) with
    `inputs` (name -> float, bool or RGB triple), and a `surfacematerial` named `name`
    that uses it; returns the material node.

    Raises `ValueError` naming the input when the node has no such input.
    """
    shader = doc.addNode(node, f"SR_{name}", "surfaceshader")
    nodedef = shader.getNodeDef()
    if nodedef is None:
        raise ValueError(f"MaterialX has no surfaceshader nodedef for node {node!r}")
    for key, value in inputs.items():
        declared = nodedef.getActiveInput(key)
        if declared is None:
            raise ValueError(f"MaterialX node {node!r} has no input {key!r}")
        shader.setInputValue(key, _mx_value(declared.getType(), value), declared.getType())
    return doc.addMaterialNode(name, shader)


def _mx_value(mx_type: str, value):
    if mx_type == "color3":
        return mx.Color3(*(float(v) for v in value))
    if mx_type == "vector3":
        return mx.Vector3(*(float(v) for v in value))
    if mx_type == "float":
        return float(value)
    if mx_type == "boolean":
        return bool(value)
    if mx_type == "integer":
        return int(value)
    return value


def document_layer(doc: mx.Document, root: str = "/MaterialX",
                   problems: list[str] | None = None) -> Sdf.Layer:
    """An anonymous layer with the document's materials at `<root>/Materials/<name>` and
    its shader nodes at `<root>/Shaders/<name>` (the layout of `usdMtlx`). An input whose
    value does not parse as its type (`value="red"` on a float) is left unset, so that its
    default applies, and described in `problems` (its element path, the text and the type),
    for the caller to report with the document's name."""
    layer = Sdf.Layer.CreateAnonymous(_layer_name(doc))
    stage = Usd.Stage.Open(layer)
    root_path = Sdf.Path(root)
    stage.DefinePrim(root_path, "Scope")
    stage.DefinePrim(root_path.AppendChild("Materials"), "Scope")
    for material in doc.getMaterialNodes():
        author_material(material, stage,
                        root_path.AppendPath(f"Materials/{prim_name(material.getName())}"),
                        problems)
    shaders = root_path.AppendChild("Shaders")
    for material in doc.getMaterialNodes():
        for shader in mx.getShaderNodes(material):
            if not stage.GetPrimAtPath(shaders):
                stage.DefinePrim(shaders, "Scope")
            _Author(stage, _source_dir(doc), problems).node(shader, shaders)
    return layer


def _layer_name(doc: mx.Document) -> str:
    uri = doc.getSourceUri()
    return f"{Path(uri).stem if uri else 'materialx'}.usda"


def _source_dir(doc: mx.Document) -> Path | None:
    uri = doc.getSourceUri()
    return Path(uri).resolve().parent if uri else None


def author_material(material: mx.Node, stage: Usd.Stage, path,
                    problems: list[str] | None = None) -> UsdShade.Material:
    """Write the `surfacematerial` node `material` (with the nodes and graphs it uses) as
    the UsdShade material at `path` of `stage` (defined if absent), on the `mtlx` render
    context; returns the material. Inputs that do not parse go to `problems`
    (`document_layer`)."""
    path = Sdf.Path(str(path))
    usd_material = UsdShade.Material.Define(stage, path)
    author = _Author(stage, _source_dir(material.getDocument()), problems)
    for inp in material.getInputs():
        upstream = inp.getConnectedNode()
        if upstream is None:
            continue
        shader = author.node(upstream, path)
        kind = _SHADER_OUTPUT.get(inp.getType())
        if kind == "surface":
            usd_material.CreateSurfaceOutput("mtlx").ConnectToSource(shader.GetOutput("surface"))
        elif kind == "displacement":
            usd_material.CreateDisplacementOutput("mtlx").ConnectToSource(
                shader.GetOutput("displacement"))
        elif kind == "volume":
            usd_material.CreateVolumeOutput("mtlx").ConnectToSource(shader.GetOutput("volume"))
    return usd_material


class _Author:
    """Writes MaterialX nodes and node graphs as UsdShade prims under a parent prim."""

    def __init__(self, stage: Usd.Stage, source_dir: Path | None,
                 problems: list[str] | None = None):
        self.stage, self.source_dir = stage, source_dir
        self.problems = problems if problems is not None else []

    def _set(self, usd_input, inp, sdf_type) -> None:
        """Set `usd_input` to the value of the MaterialX input `inp`, or leave it unset and
        record the problem when the value does not parse. The input's colour space
        (its own `colorspace` or the nearest enclosing element's) becomes the attribute's
        `colorSpace` metadata, as `usdMtlx` writes it."""
        space = inp.getActiveColorSpace()
        if space:
            usd_input.GetAttr().SetColorSpace(space)
        try:
            usd_input.Set(self._value(inp, sdf_type))
        except (ValueError, Tf.ErrorException) as exc:
            self.problems.append(f"input {inp.getNamePath()}: {exc}; left unset (its default "
                                 "applies)")

    def node(self, node: mx.Node, parent: Sdf.Path, graph: UsdShade.NodeGraph | None = None):
        path = parent.AppendChild(prim_name(node.getName()))
        existing = self.stage.GetPrimAtPath(path)
        if existing and existing.IsA(UsdShade.Shader):
            return UsdShade.Shader(existing)
        shader = UsdShade.Shader.Define(self.stage, path)
        nodedef = node.getNodeDef()
        shader.CreateIdAttr(nodedef.getName() if nodedef is not None
                            else f"ND_{node.getCategory()}_{node.getType()}")
        for inp in node.getInputs():
            self._input(shader, inp, parent, graph)
        self._outputs(shader, node, nodedef)
        return shader

    def _outputs(self, shader, node, nodedef):
        if node.getType() in _SHADER_OUTPUT:
            shader.CreateOutput(_SHADER_OUTPUT[node.getType()], Sdf.ValueTypeNames.Token)
            return
        outputs = nodedef.getActiveOutputs() if nodedef is not None else []
        for out in outputs or [None]:
            name, mx_type = (out.getName(), out.getType()) if out is not None else ("out", node.getType())
            shader.CreateOutput(name, SDF_TYPES.get(mx_type, Sdf.ValueTypeNames.Token))

    def _input(self, shader, inp, parent, graph):
        sdf_type = SDF_TYPES.get(inp.getType(), Sdf.ValueTypeNames.Token)
        usd_input = shader.CreateInput(inp.getName(), sdf_type)
        output = inp.getOutputString()
        if inp.getNodeName():
            upstream = inp.getConnectedNode()
            if upstream is not None:
                source = self.node(upstream, parent, graph)
                usd_input.ConnectToSource(_output(source, upstream, output))
        elif inp.getNodeGraphString():
            ng = inp.getDocument().getNodeGraph(inp.getNodeGraphString())
            if ng is not None:
                usd_graph = self.graph(ng, parent)
                name = output or (ng.getOutputs()[0].getName() if ng.getOutputs() else "out")
                if usd_graph.GetOutput(name):
                    usd_input.ConnectToSource(usd_graph.GetOutput(name))
                else:
                    self.problems.append(f"input {inp.getNamePath()}: node graph "
                                         f"{ng.getName()} has no output {name!r}; left "
                                         "unconnected (its default applies)")
        elif inp.getInterfaceName() and graph is not None:
            usd_input.ConnectToSource(graph.GetInput(inp.getInterfaceName()))
        elif inp.getValueString():
            self._set(usd_input, inp, sdf_type)

    def graph(self, ng: mx.NodeGraph, parent: Sdf.Path) -> UsdShade.NodeGraph:
        path = parent.AppendChild(prim_name(ng.getName()))
        existing = self.stage.GetPrimAtPath(path)
        if existing:
            return UsdShade.NodeGraph(existing)
        usd_graph = UsdShade.NodeGraph.Define(self.stage, path)
        for inp in ng.getInputs():
            graph_input = usd_graph.CreateInput(
                inp.getName(), SDF_TYPES.get(inp.getType(), Sdf.ValueTypeNames.Token))
            if inp.getValueString():
                self._set(graph_input, inp, graph_input.GetTypeName())
        for out in ng.getOutputs():
            graph_output = usd_graph.CreateOutput(
                out.getName(), SDF_TYPES.get(out.getType(), Sdf.ValueTypeNames.Token))
            upstream = out.getConnectedNode()
            if upstream is not None:
                source = self.node(upstream, path, usd_graph)
                graph_output.ConnectToSource(_output(source, upstream, out.getOutputString()))
        return usd_graph

    def _value(self, inp, sdf_type):
        mx_type = inp.getType()
        if mx_type == "filename":
            text = inp.getResolvedValueString()
            if self.source_dir is not None and text and not os.path.isabs(text):
                text = str(self.source_dir / text)
            return Sdf.AssetPath(text)
        if mx_type not in SDF_TYPES:  # written as its text, on a token input
            return inp.getValueString()
        value = parse_value(mx_type, inp.getValueString())
        return sdf_type.type.pythonClass(value) if isinstance(value, tuple) and mx_type.startswith(
            "matrix") else value


def _output(shader: UsdShade.Shader, node: mx.Node, name: str):
    """The UsdShade output of `shader` for MaterialX output `name` of `node` ('' = its
    only output)."""
    if node.getType() in _SHADER_OUTPUT:
        return shader.GetOutput(_SHADER_OUTPUT[node.getType()])
    if name:
        return shader.GetOutput(name)
    outputs = shader.GetOutputs()
    return outputs[0] if outputs else shader.CreateOutput("out", Sdf.ValueTypeNames.Token)
