"""MaterialX node graphs: values of every type and separator, each covered node against a
value computed by hand, and a textured quad written as a UsdPreviewSurface network and as
MaterialX graphs (MaterialX's own style: comma vectors, `nodedef` references, `nodegraph`
outputs; and an older one with space-separated vectors) rendering the same image.

The quad, texture and camera are those of `test_textures` (its module docstring).
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import mtlx_document, mtlx_material
from PIL import Image
from pxr import Usd, UsdShade
from test_textures import (
    CAMERA,
    CORNERS,
    DIFFUSE,
    TEXELS,
    _options,
    look,
    quad,
    sun,
    texture_shader,
    write_stage,
)

from common import mtlx
from renderer.rendering import render
from renderer.usd import load_stage
from renderer.usd.mtlx_graphs import GraphEvaluator, Unsupported

# ---------------------------------------------------------------------------------------
# Values of every type, with every separator
# ---------------------------------------------------------------------------------------

VALUES = [
    ("float", "0.25", 0.25),
    ("integer", "3", 3),
    ("boolean", "true", True),
    ("boolean", "false", False),
    ("string", "a b, c", "a b, c"),
    ("filename", "tex/wood.png", "tex/wood.png"),
    ("color3", "0.1, 0.2, 0.3", (0.1, 0.2, 0.3)),
    ("color3", "0.1 0.2 0.3", (0.1, 0.2, 0.3)),
    ("color4", "0.1;0.2;0.3;1", (0.1, 0.2, 0.3, 1.0)),
    ("vector2", "0.5, 0.5", (0.5, 0.5)),
    ("vector2", "0.5 0.5", (0.5, 0.5)),
    ("vector2", " 0.5 ,0.5 ", (0.5, 0.5)),
    ("vector3", "1,2,3", (1.0, 2.0, 3.0)),
    ("vector4", "1 2 3 4", (1.0, 2.0, 3.0, 4.0)),
    ("matrix33", "1, 0, 0, 0, 1, 0, 0, 0, 1", ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))),
    ("matrix44", " ".join(str(float(i == j)) for i in range(4) for j in range(4)),
     tuple(tuple(float(i == j) for j in range(4)) for i in range(4))),
    ("floatarray", "1 2.5 3", (1.0, 2.5, 3.0)),
    ("integerarray", "1, 2", (1, 2)),
    ("stringarray", "a, b c", ("a", "b c")),
]


@pytest.mark.parametrize(("mx_type", "text", "expected"), VALUES)
def test_values_of_every_type_and_separator(mx_type, text, expected):
    assert mtlx.parse_value(mx_type, text) == expected


@pytest.mark.parametrize(("mx_type", "text", "message"), [
    ("vector2", "1 2 3", "3 numbers, 2 expected"),
    ("color3", "red", "is not a color3 value"),
    ("integer", "1.5", "is not an integer value"),
    ("boolean", "yes", "is not a boolean value"),
    ("matrix33", "1 0 0", "3 numbers, 9 expected"),
])
def test_values_that_do_not_fit_their_type_say_so(mx_type, text, message):
    with pytest.raises(ValueError, match=message):
        mtlx.parse_value(mx_type, text)


# ---------------------------------------------------------------------------------------
# Each covered node against a value computed by hand
# ---------------------------------------------------------------------------------------

TEXEL = np.array([0.2, 0.5, 0.7, 0.9])
"""The value every image lookup stands for when a reduced graph is evaluated by hand."""
UV = np.array([0.3, 0.8])


def _at(channel) -> float:
    """A reduced channel at the lookup `TEXEL` and texture coordinates `UV`."""
    total = channel.bias
    for term, weight in channel.terms:
        total += weight * (TEXEL[term[2]] if term[0] == "tex" else UV[term[2]])
    return total


def _graph_value(tmp_path, nodes: str, out_type: str, name="res"):
    """The value reaching a `standard_surface` input from a node graph holding `nodes`
    (its output `out` of `out_type`), through MaterialX's document API and the stage."""
    target = {"color3": "base_color", "float": "specular_roughness", "vector3": "normal"}[out_type]
    (tmp_path / "g.mtlx").write_text(mtlx_document(f'''  <nodegraph name="NG">
    {nodes}
    <output name="out" type="{out_type}" nodename="{name}" />
  </nodegraph>
''' + mtlx_material("M", "standard_surface",
                    f'    <input name="{target}" type="{out_type}" nodegraph="NG" output="out" />')))
    layer = mtlx.document_layer(mtlx.read_document(tmp_path / "g.mtlx"))
    stage = Usd.Stage.Open(layer)
    shader = UsdShade.Shader(stage.GetPrimAtPath("/MaterialX/Materials/M/SR"))
    return GraphEvaluator(Usd.TimeCode.Default()).input_value(shader, target)


IMAGE = '<image name="img" type="color3"><input name="file" type="filename" value="t.png" /></image>'
IMAGE_F = '<image name="imgf" type="float"><input name="file" type="filename" value="t.png" /></image>'
r, g, b, _ = TEXEL
s, t = UV
NODES = {
    "multiply": (IMAGE + '<multiply name="res" type="color3"><input name="in1" type="color3" '
                 'nodename="img" /><input name="in2" type="color3" value="0.5, 2, 1" />'
                 '</multiply>', "color3", [0.5 * r, 2 * g, b]),
    "add_subtract": (IMAGE + '<add name="a" type="color3"><input name="in1" type="color3" '
                     'nodename="img" /><input name="in2" type="color3" value="0.1, 0.1, 0.1" />'
                     '</add><subtract name="res" type="color3"><input name="in1" type="color3" '
                     'nodename="a" /><input name="in2" type="color3" value="0, 0.2, 0" />'
                     '</subtract>', "color3", [r + 0.1, g - 0.1, b + 0.1]),
    "divide": (IMAGE + '<divide name="res" type="color3"><input name="in1" type="color3" '
               'nodename="img" /><input name="in2" type="color3" value="2, 4, 1" /></divide>',
               "color3", [r / 2, g / 4, b]),
    "mix": (IMAGE_F + '<mix name="res" type="color3"><input name="fg" type="color3" '
            'value="1, 0, 0" /><input name="bg" type="color3" value="0, 0, 1" />'
            '<input name="mix" type="float" nodename="imgf" /></mix>',
            "color3", [r, 0.0, 1 - r]),
    "invert": (IMAGE + '<invert name="res" type="color3"><input name="in" type="color3" '
               'nodename="img" /></invert>', "color3", [1 - r, 1 - g, 1 - b]),
    "clamp_of_constants": ('<clamp name="res" type="float"><input name="in" type="float" '
                           'value="1.7" /></clamp>', "float", [1.0]),
    "power_of_constants": ('<power name="res" type="float"><input name="in1" type="float" '
                           'value="0.5" /><input name="in2" type="float" value="2" /></power>',
                           "float", [0.25]),
    "ifgreater_of_constants": ('<ifgreater name="res" type="float"><input name="value1" '
                               'type="float" value="2" /><input name="value2" type="float" '
                               'value="1" /><input name="in1" type="float" value="0.3" />'
                               '<input name="in2" type="float" value="0.9" /></ifgreater>',
                               "float", [0.3]),
    "constant_convert": ('<constant name="c" type="float"><input name="value" type="float" '
                         'value="0.4" /></constant><convert name="res" type="color3">'
                         '<input name="in" type="float" nodename="c" /></convert>',
                         "color3", [0.4, 0.4, 0.4]),
    "extract_combine": (IMAGE + '<extract name="e" type="float"><input name="in" type="color3" '
                        'nodename="img" /><input name="index" type="integer" value="2" />'
                        '</extract><combine3 name="res" type="color3"><input name="in1" '
                        'type="float" nodename="e" /><input name="in2" type="float" '
                        'value="0.5" /><input name="in3" type="float" nodename="e" />'
                        '</combine3>', "color3", [b, 0.5, b]),
    "separate3": (IMAGE + '<separate3 name="sep" type="multioutput"><input name="in" '
                  'type="color3" nodename="img" /></separate3><combine3 name="res" '
                  'type="color3"><input name="in1" type="float" nodename="sep" output="outb" />'
                  '<input name="in2" type="float" nodename="sep" output="outg" /><input '
                  'name="in3" type="float" nodename="sep" output="outr" /></combine3>',
                  "color3", [b, g, r]),
    "luminance": (IMAGE + '<luminance name="res" type="color3"><input name="in" type="color3" '
                  'nodename="img" /></luminance>', "color3",
                  [0.2722287 * r + 0.6740818 * g + 0.0536895 * b] * 3),
    "dot": (IMAGE + '<dot name="res" type="color3"><input name="in" type="color3" '
            'nodename="img" /></dot>', "color3", [r, g, b]),
    "normalmap": ('<image name="n" type="vector3"><input name="file" type="filename" '
                  'value="n.png" /></image><normalmap name="res" type="vector3"><input '
                  'name="in" type="vector3" nodename="n" /><input name="scale" type="float" '
                  'value="0.5" /></normalmap>', "vector3",
                  [0.5 * (2 * r - 1), 0.5 * (2 * g - 1), 2 * b - 1]),
}


@pytest.mark.parametrize("case", list(NODES))
def test_each_covered_node_against_its_value_by_hand(tmp_path, case):
    nodes, out_type, expected = NODES[case]
    value = _graph_value(tmp_path, nodes, out_type)
    np.testing.assert_allclose([_at(c) for c in value.channels], expected, rtol=1e-6,
                               atol=1e-9)


def _uv_map(tmp_path, nodes: str) -> np.ndarray:
    """The `(2, 3)` uv map of the lookup of an image whose texcoord comes from `nodes`
    (ending in a vector2 node `uv2`)."""
    graph = (nodes + '<image name="res" type="color3"><input name="file" type="filename" '
             'value="t.png" /><input name="texcoord" type="vector2" nodename="uv2" /></image>')
    value = _graph_value(tmp_path, graph, "color3")
    key = value.channels[0].terms[0][0][1]
    return np.asarray(key.uv)


def test_place2d_and_rotate2d_map_the_texture_coordinates_as_materialx_does(tmp_path):
    """`place2d`: `((uv - pivot) / scale) rotated by -rotate, - offset, + pivot` (its
    library graph); `rotate2d` by 90 degrees sends `(s, t)` to `(t, -s)` (MaterialX's GLSL)."""
    place = _uv_map(tmp_path, '<texcoord name="tc" type="vector2" /><place2d name="uv2" '
                    'type="vector2"><input name="texcoord" type="vector2" nodename="tc" />'
                    '<input name="scale" type="vector2" value="0.5 0.25" /><input '
                    'name="offset" type="vector2" value="0.1, 0.2" /><input name="pivot" '
                    'type="vector2" value="0.5, 0.5" /></place2d>')
    expected = [(s - 0.5) / 0.5 - 0.1 + 0.5, (t - 0.5) / 0.25 - 0.2 + 0.5]
    np.testing.assert_allclose(place @ [s, t, 1.0], expected, atol=1e-7)
    rotate = _uv_map(tmp_path, '<texcoord name="tc" type="vector2" /><rotate2d name="uv2" '
                     'type="vector2"><input name="in" type="vector2" nodename="tc" /><input '
                     'name="amount" type="float" value="90" /></rotate2d>')
    np.testing.assert_allclose(rotate @ [s, t, 1.0], [t, -s], atol=1e-9)
    tiled = _uv_map(tmp_path, '<texcoord name="uv2" type="vector2" />')
    np.testing.assert_allclose(tiled, [[1, 0, 0], [0, 1, 0]])


def test_a_product_of_two_textures_names_itself(tmp_path):
    graph = IMAGE + IMAGE.replace('"img"', '"img2"') + (
        '<multiply name="res" type="color3"><input name="in1" type="color3" nodename="img" />'
        '<input name="in2" type="color3" nodename="img2" /></multiply>')
    with pytest.raises(Unsupported, match="multiply of two textured values"):
        _graph_value(tmp_path, graph, "color3")


# ---------------------------------------------------------------------------------------
# The same textured quad as UsdPreviewSurface and as MaterialX
# ---------------------------------------------------------------------------------------

LOOKS_MTLX = mtlx_document('''  <nodegraph name="NG_checker">
    <texcoord name="uv" type="vector2" nodedef="ND_texcoord_vector2" />
    <place2d name="place" type="vector2" nodedef="ND_place2d_vector2">
      <input name="texcoord" type="vector2" nodename="uv" />
      <input name="scale" type="vector2" value="1.0, 1.0" />
    </place2d>
    <image name="checker" type="color3" nodedef="ND_image_color3">
      <input name="file" type="filename" value="checker.png" colorspace="lin_rec709" />
      <input name="texcoord" type="vector2" nodename="place" />
      <input name="uaddressmode" type="string" value="clamp" />
      <input name="vaddressmode" type="string" value="clamp" />
    </image>
    <multiply name="unit" type="color3" nodedef="ND_multiply_color3">
      <input name="in1" type="color3" nodename="checker" />
      <input name="in2" type="color3" value="1.0, 1.0, 1.0" />
    </multiply>
    <output name="base_color_out" type="color3" nodename="unit" />
  </nodegraph>
''' + mtlx_material("M_checker", "standard_surface", '''\
    <input name="base" type="float" value="1.0" />
    <input name="base_color" type="color3" nodegraph="NG_checker" output="base_color_out" />
    <input name="specular_roughness" type="float" value="0.6" />
    <input name="specular_IOR" type="float" value="1.5" />''', shader="SR_checker",
                    nodedef="ND_standard_surface_surfaceshader") + '''
  <nodegraph name="NG_tiled">
    <tiledimage name="tiles" type="color3">
      <input name="file" type="filename" value="checker.png" />
      <input name="uvtiling" type="vector2" value="2 2" />
    </tiledimage>
    <output name="out" type="color3" nodename="tiles" />
  </nodegraph>
''' + mtlx_material("M_tiled", "UsdPreviewSurface", '''\
    <input name="diffuseColor" type="color3" nodegraph="NG_tiled" output="out" />
    <input name="roughness" type="float" value="0.6" />''', shader="SR_tiled"),
    colorspace="lin_rec709")
def mtlx_look(name: str, material: str = "M") -> str:
    """A `Material` prim `name` for `write_stage`'s looks that references the MaterialX
    material `material` of the document `looks.mtlx` beside the stage."""
    return f'''
        def Material "{name}" (prepend references = @./looks.mtlx@</MaterialX/Materials/{material}>)
        {{
        }}'''


def _referencing_quad(folder, document: str, look_name: str = "Tex"):
    """The stage of the quad bound to the look `look_name`, which references material `M`
    of `document` (written as `looks.mtlx` in `folder`)."""
    (folder / "looks.mtlx").write_text(document)
    return write_stage(folder, "s", mtlx_look(look_name),
                       quad("Quad", look_name) + sun() + CAMERA)


TILED = '''
            def Shader "Tiling"
            {
                uniform token info:id = "UsdTransform2d"
                float2 inputs:in.connect = </World/Looks/{look}/Reader.outputs:result>
                float2 inputs:scale = (2, 2)
                float2 outputs:result
            }'''


@pytest.fixture(scope="module")
def quads(tmp_path_factory):
    """Stages of the textured quad: `preview` and `tiled_preview` (UsdPreviewSurface
    networks), `mtlx` and `tiled_mtlx` (MaterialX documents referenced by the stage)."""
    tmp = tmp_path_factory.mktemp("mtlx_quads")
    Image.fromarray(TEXELS).save(tmp / "checker.png")
    (tmp / "looks.mtlx").write_text(LOOKS_MTLX)
    tiled = texture_shader("Image", "checker.png", wrap="repeat",
                           st="</World/Looks/{look}/Tiling.outputs:result>") + TILED
    stages = {
        "preview": write_stage(tmp, "preview", look("Tex", DIFFUSE.format(name="Tex"),
                               texture_shader("Image", "checker.png")),
                               quad("Quad", "Tex") + sun() + CAMERA),
        "tiled_preview": write_stage(tmp, "tiled_preview", look(
            "Tex", DIFFUSE.format(name="Tex"), tiled), quad("Quad", "Tex") + sun() + CAMERA),
    }
    for name, material in (("mtlx", "M_checker"), ("tiled_mtlx", "M_tiled")):
        stages[name] = write_stage(tmp, name, mtlx_look("Tex", material),
                                   quad("Quad", "Tex") + sun() + CAMERA)
    return {name: load_stage(path) for name, path in stages.items()}


def test_materialx_textures_load_without_falling_back(quads):
    for name in ("mtlx", "tiled_mtlx"):
        scene, warnings = quads[name]
        record = next(r for r in scene.materials if r.name == "/World/Looks/Tex")
        assert record.textures is not None and record.textures.textures("diffuseColor"), name
        assert not any("default" in w or "ignored" in w for w in warnings), warnings


@pytest.mark.parametrize("mode", ["opengl", "direct", "path"])
@pytest.mark.parametrize("pair", [("preview", "mtlx"), ("tiled_preview", "tiled_mtlx")])
def test_the_same_texture_as_usdpreviewsurface_and_materialx_renders_the_same(quads, mode, pair):
    """Paired renders (same seed) of the quad whose texture is a UsdPreviewSurface network
    and a MaterialX graph (a `standard_surface` through `place2d` and `multiply`; a
    `tiledimage` with space-separated `uvtiling`) agree pixel by pixel, and show the texels."""
    options = _options(mode, spp=4, **({"max_depth": 3} if mode == "path" else {}))
    want, got = (render(quads[name].scene, options).image for name in pair)
    assert np.ptp(want[..., 0]) > 0.1
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-6)
    if pair[0] == "preview":
        for (row, col), where in CORNERS.items():
            colour = want[where].mean(axis=(0, 1))
            assert np.argmax(colour) == np.argmax(TEXELS[row, col]), (row, col)


@pytest.mark.mitsuba
def test_materialx_textured_quad_agrees_with_mitsuba(quads):
    from test_render_mitsuba import agreement, assert_agrees
    from test_textures import SIZE

    from renderer.reference.scene import load_scene

    scene = quads["mtlx"].scene
    assert load_scene(scene, SIZE, SIZE).warnings == ()
    assert_agrees(agreement(scene, 16, size=SIZE), "mtlx")


# ---------------------------------------------------------------------------------------
# Hostile graphs are warned, never a crash; MaterialX's edge rules
# ---------------------------------------------------------------------------------------


def _usd_graph(tmp_path, shaders: str, source: str):
    """The value reaching `specular_roughness` of a `standard_surface` from `source`
    (`<shader>.outputs:out`), with `shaders` authored directly as UsdShade prims."""
    (tmp_path / "g.usda").write_text(f'''#usda 1.0
def Material "M"
{{
    token outputs:mtlx:surface.connect = </M/SR.outputs:surface>
    def Shader "SR"
    {{
        uniform token info:id = "ND_standard_surface_surfaceshader"
        float inputs:specular_roughness.connect = </M/{source}.outputs:out>
        token outputs:surface
    }}
{shaders}
}}''')
    stage = Usd.Stage.Open(str(tmp_path / "g.usda"))
    shader = UsdShade.Shader(stage.GetPrimAtPath("/M/SR"))
    return GraphEvaluator(Usd.TimeCode.Default()).input_value(shader, "specular_roughness")


def _add(name: str, in1: str) -> str:
    return f'''
    def Shader "{name}"
    {{
        uniform token info:id = "ND_add_float"
        {in1}
        float inputs:in2 = 0.001
        float outputs:out
    }}'''


@pytest.mark.parametrize(("case", "shaders", "message"), [
    ("cycle", _add("A", "float inputs:in1.connect = </M/B.outputs:out>")
     + _add("B", "float inputs:in1.connect = </M/A.outputs:out>"), "cycle"),
    ("long chain", "".join(_add(f"N{k}", f"float inputs:in1.connect = </M/N{k + 1}.outputs:out>")
                           for k in range(300)) + _add("N300", "float inputs:in1 = 0"),
     "deeper than"),
    ("a string on a float", _add("A", 'string inputs:in1 = "red"'), "float value"),
    ("not finite", _add("A", "float inputs:in1 = nan"), "not finite"),
])
def test_hostile_graphs_do_not_reduce_and_say_why(tmp_path, case, shaders, message):
    source = {"cycle": "A", "long chain": "N0"}.get(case, "A")
    with pytest.raises(Unsupported, match=message):
        _usd_graph(tmp_path, shaders, source)


def test_convert_pads_and_switch_selects_as_the_library_graphs_do(tmp_path):
    convert = _graph_value(tmp_path, '<constant name="c" type="vector2"><input name="value" '
                           'type="vector2" value="0.3, 0.7" /></constant><convert name="v" '
                           'type="vector4"><input name="in" type="vector2" nodename="c" />'
                           '</convert><extract name="res" type="float"><input name="in" '
                           'type="vector4" nodename="v" /><input name="index" type="integer" '
                           'value="2" /></extract>', "float")
    assert [_at(c) for c in convert.channels] == [0.0]
    for which, expected in ((-1.0, 0.1), (0.0, 0.1), (1.5, 0.2), (12.0, 0.0)):
        value = _graph_value(tmp_path, f'<switch name="res" type="float"><input name="in1" '
                             f'type="float" value="0.1" /><input name="in2" type="float" '
                             f'value="0.2" /><input name="which" type="float" value="{which}" />'
                             '</switch>', "float")
        assert _at(value.channels[0]) == pytest.approx(expected), which


def test_only_colour_images_take_the_documents_colour_space(tmp_path):
    """A document in `srgb_texture`: its colour image is decoded from sRGB, its float
    (roughness) image is read as stored."""
    (tmp_path / "g.mtlx").write_text(mtlx_document('''\
  <image name="c" type="color3"><input name="file" type="filename" value="t.png" /></image>
  <image name="r" type="float"><input name="file" type="filename" value="t.png" /></image>
''' + mtlx_material("M", "standard_surface", '''\
    <input name="base_color" type="color3" nodename="c" />
    <input name="specular_roughness" type="float" nodename="r" />'''), colorspace="srgb_texture"))
    stage = Usd.Stage.Open(mtlx.document_layer(mtlx.read_document(tmp_path / "g.mtlx")))
    shader = UsdShade.Shader(stage.GetPrimAtPath("/MaterialX/Materials/M/SR"))
    evaluator = GraphEvaluator(Usd.TimeCode.Default())
    spaces = {name: evaluator.input_value(shader, name).channels[0].terms[0][0][1].space
              for name in ("base_color", "specular_roughness")}
    assert spaces == {"base_color": "sRGB", "specular_roughness": "raw"}


def test_an_unreadable_normal_map_leaves_the_normal_unperturbed(tmp_path):
    value = _graph_value(tmp_path, NODES["normalmap"][0], "vector3")
    key = value.channels[0].terms[0][0][1]
    default = np.asarray(key.default[:3])
    np.testing.assert_allclose([c.bias + sum(w * default[t[2]] for t, w in c.terms)
                                for c in value.channels], [0.0, 0.0, 1.0], atol=1e-12)


def test_array_inputs_translate_and_a_texture_without_a_slot_is_named(tmp_path):
    """A `color3array` input (a token in USD) translates without a problem; a textured
    `coat_color` (no per-point slot) is named in a warning and keeps its default."""
    Image.fromarray(TEXELS).save(tmp_path / "t.png")
    stage = _referencing_quad(tmp_path, mtlx_document('''\
  <image name="c" type="color3"><input name="file" type="filename" value="t.png" /></image>
''' + mtlx_material("M", "standard_surface", '''\
    <input name="base_color" type="color3" nodename="c" />
    <input name="coat_color" type="color3" nodename="c" />''') + '''
  <nodedef name="ND_palette" node="palette">
    <input name="colors" type="color3array" value="0.1, 0.2, 0.3, 0.4, 0.5, 0.6" />
    <output name="out" type="color3" />
  </nodedef>'''))
    problems = []
    mtlx.document_layer(mtlx.read_document(tmp_path / "looks.mtlx"), problems=problems)
    assert problems == []
    scene, warnings = load_stage(stage)
    assert any("'coat_color' is textured but has no per-point slot" in w for w in warnings)
    record = next(r for r in scene.materials if r.name == "/World/Looks/Tex")
    assert record.textures is not None and record.textures.textures("diffuseColor")


@pytest.mark.parametrize(("nodes", "expected"), [
    (IMAGE + '<power name="res" type="color3"><input name="in1" type="color3" nodename="img" />'
     '<input name="in2" type="float" value="2" /></power>', [r ** 2, g ** 2, b ** 2]),
    (IMAGE + '<multiply name="m" type="color3"><input name="in1" type="color3" nodename="img" />'
     '<input name="in2" type="float" value="3" /></multiply><subtract name="s" type="color3">'
     '<input name="in1" type="color3" nodename="m" /><input name="in2" type="float" '
     'value="1" /></subtract><clamp name="res" type="color3"><input name="in" type="color3" '
     'nodename="s" /></clamp>', [0.0, 0.5, 1.0]),
    (IMAGE_F + '<ifgreater name="res" type="color3"><input name="value1" type="float" '
     'nodename="imgf" /><input name="value2" type="float" value="0.1" /><input name="in1" '
     'type="color3" value="1, 1, 1" /><input name="in2" type="color3" value="0, 0, 0" />'
     '</ifgreater>', [1.0, 1.0, 1.0]),
])
def test_a_non_linear_node_of_one_image_reads_a_baked_image(tmp_path, nodes, expected):
    """`power`, `clamp` and `ifgreater` of an image: each channel reads a derived image whose
    texels are the node of the image's texels (here the one texel `TEXEL`)."""
    from renderer.usd.mtlx_graphs import bake

    value = _graph_value(tmp_path, nodes, "color3")
    got = []
    for channel in value.channels:
        (term, weight), = channel.terms
        assert term[0] == "tex" and term[1].recipe and term[2] == 0
        texel = bake(TEXEL.reshape(1, 1, 4), term[1].recipe)[0, 0]
        got.append(channel.bias + weight * texel[0])
    np.testing.assert_allclose(got, expected, rtol=1e-6, atol=1e-12)


def test_a_baked_image_is_what_the_scene_textures_hold(tmp_path):
    """A `standard_surface` whose `base_color` is `power(image, 2)`: the scene's texture
    node of `diffuseColor` reads an image whose texels are the file's squared."""
    Image.fromarray(TEXELS).save(tmp_path / "checker.png")
    scene, warnings = load_stage(_referencing_quad(tmp_path, mtlx_document(f'''\
  {IMAGE.replace("t.png", "checker.png")}
  <power name="p" type="color3"><input name="in1" type="color3" nodename="img" />
    <input name="in2" type="float" value="2" /></power>
''' + mtlx_material("M", "standard_surface",
                    '    <input name="base_color" type="color3" nodename="p" />'))))
    record = next(r for r in scene.materials if r.name == "/World/Looks/Tex")
    linear = TEXELS / 255.0  # a PNG without a colour space reads as stored (raw)
    for k in range(3):
        position, channel = record.textures.sources[k]
        node = scene.textures.nodes[record.textures.nodes[position]]
        texels = scene.textures.images[node.image][..., channel] * node.scale[channel] \
            + node.bias[channel]
        np.testing.assert_allclose(texels, linear[..., k] ** 2, rtol=1e-5, err_msg=str(k))


LUMA_TEXELS = np.array([[[0.9, 0.15, 0.6], [0.1, 0.8, 0.3]],
                        [[0.3, 0.05, 0.95], [0.55, 0.7, 0.1]]], np.float32)
"""A 2×2 linear image (row 0 at the top): the channels of each texel differ, and its
luminance is at least 0.05 from each of them."""


def test_a_luminance_roughness_reads_the_weighted_sum_of_the_image(tmp_path):
    """A `standard_surface` whose `specular_roughness` is `luminance` of a 2×2 EXR (its first
    channel, `extract`): looked up at the texel centres through the loaded scene's texture
    table (`TextureSet`, `inputs_at`), the `roughness` slot equals `Σ lumacoeffs · (r, g, b)`
    of each texel to float32 rounding, the coefficients read from MaterialX's
    `ND_luminance_color3`. A mix of channels of one image is no single node channel: it
    reads the derived image of `renderer.usd.textures` (`weighted_sum`, `bake`), here end
    to end. The texels' channels all differ and lie at least 0.05 from their luminance
    (asserted), so a single channel, or the coefficients in another order, would not pass."""
    import jax.numpy as jnp

    from common.exr import write_exr
    from renderer.textures import TextureSet, inputs_at, slot

    coefficients = np.asarray(mtlx.parse_value("color3", mtlx.libraries().getNodeDef(
        "ND_luminance_color3").getInput("lumacoeffs").getValueString()))
    expected = LUMA_TEXELS.astype(np.float64) @ coefficients
    assert np.abs(expected[..., None] - LUMA_TEXELS).min() > 0.05
    write_exr(tmp_path / "rgb.exr", LUMA_TEXELS)
    scene, warnings = load_stage(_referencing_quad(tmp_path, mtlx_document('''\
  <image name="img" type="color3"><input name="file" type="filename" value="rgb.exr" /></image>
  <luminance name="l" type="color3"><input name="in" type="color3" nodename="img" /></luminance>
  <extract name="e" type="float"><input name="in" type="color3" nodename="l" />
    <input name="index" type="integer" value="0" /></extract>
''' + mtlx_material("M", "standard_surface",
                    '    <input name="specular_roughness" type="float" nodename="e" />'))))
    assert not any("default" in w or "ignored" in w for w in warnings), warnings
    row, record = next((k, r) for k, r in enumerate(scene.materials)
                       if r.name == "/World/Looks/Tex")
    assert record.textures is not None and record.textures.textures("roughness")
    height, width = LUMA_TEXELS.shape[:2]
    rows, cols = np.mgrid[:height, :width]
    uv = np.stack([(cols + 0.5) / width, 1.0 - (rows + 0.5) / height], -1).reshape(-1, 2)
    inputs = inputs_at(TextureSet.build(scene.textures, scene.materials),
                       jnp.full(len(uv), row, jnp.int32), jnp.asarray(uv, jnp.float32))
    got = np.asarray(slot(inputs, "roughness")).reshape(height, width)
    np.testing.assert_allclose(got, expected, rtol=1e-6, atol=1e-7)

def test_an_opacity_from_a_constant_graph_is_cut_away(tmp_path):
    """A MaterialX UsdPreviewSurface whose `opacity` is a node graph's constant 0.2, under
    `opacityThreshold` 0.5, is cut away like an authored 0.2: its triangles are dropped."""
    scene, warnings = load_stage(_referencing_quad(tmp_path, mtlx_document('''\
  <nodegraph name="NG">
    <constant name="c" type="float"><input name="value" type="float" value="0.2" /></constant>
    <output name="out" type="float" nodename="c" />
  </nodegraph>
''' + mtlx_material("M", "UsdPreviewSurface", '''\
    <input name="opacity" type="float" nodegraph="NG" output="out" />
    <input name="opacityThreshold" type="float" value="0.5" />''')), look_name="Veil"))
    assert any("cut out" in w and "/World/Looks/Veil" in w for w in warnings), warnings
    assert len(scene.geometry.vertices) == 0


def test_each_slot_keeps_as_many_channels_as_it_holds():
    """`standard_surface`'s colour `opacity` fills the one-channel `opacity` slot with its
    first channel; `base_color · base` fills the three of `diffuseColor`."""
    from brdf.surfaces import SHADING_MODELS
    from renderer.usd import mtlx_graphs, mtlx_textures

    graphs = {"opacity": mtlx_graphs.constant([0.3, 0.6, 0.9]),
              "base_color": mtlx_graphs.constant([0.2, 0.4, 0.6, 1.0])}
    constants = {**SHADING_MODELS["standard_surface"].DEFAULTS, "base": 0.5}
    slots = mtlx_textures.slot_values("standard_surface", graphs, constants)
    np.testing.assert_allclose(slots["opacity"].numbers(), [0.3])
    np.testing.assert_allclose(slots["diffuseColor"].numbers(), [0.1, 0.2, 0.3])
