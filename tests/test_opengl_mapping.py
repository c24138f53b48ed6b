"""The OpenGL mode's custom material attributes (`opengl:ka`, `kd`, `ks`, `emission`,
`shininess`) in each place `renderer.usd.opengl` reads them when the stage is loaded: the
surface shader's inputs (authored, or connected to the material's interface), the material
prim's interface inputs, and the material prim's own attributes; and that they travel with
the scene (`MaterialRecord.opengl`), so that no render opens the stage again."""

from __future__ import annotations

import numpy as np
import pytest

from renderer.integrators.opengl_mapping import gl_materials
from renderer.rendering import RenderOptions, render
from renderer.usd import load_stage


def material(name, on_material="", on_shader=""):
    return f'''
    def Material "{name}"
    {{{on_material}
        token outputs:surface.connect = </M/{name}/Surface.outputs:surface>
        def Shader "Surface"
        {{
            uniform token info:id = "UsdPreviewSurface"
            color3f inputs:diffuseColor = (0.5, 0.5, 0.5){on_shader}
            token outputs:surface
        }}
    }}'''


def cube(name, look, x):
    return f'''
def Cube "{name}" (
    prepend apiSchemas = ["MaterialBindingAPI"]
)
{{
    double size = 0.8
    rel material:binding = </M/{look}>
    double3 xformOp:translate = ({x}, 0, 0)
    uniform token[] xformOpOrder = ["xformOp:translate"]
}}'''


# Each material sets `kd` in one place (the last two in two places, where the first wins).
MATERIALS = {
    "prim_attribute": (material("prim_attribute", "\n        color3f opengl:kd = (1, 0, 0)"),
                       (1, 0, 0)),
    "custom_prim_attribute": (
        material("custom_prim_attribute", "\n        custom color3f opengl:kd = (0, 1, 0)"),
        (0, 1, 0)),
    "interface_input": (
        material("interface_input", "\n        color3f inputs:opengl:kd = (0, 0, 1)"),
        (0, 0, 1)),
    "connected_shader_input": (
        material("connected_shader_input", "\n        color3f inputs:opengl:kd = (0, 1, 1)",
                 "\n            color3f inputs:opengl:kd.connect = "
                 "</M/connected_shader_input.inputs:opengl:kd>"),
        (0, 1, 1)),
    "shader_input": (material("shader_input", "",
                              "\n            color3f inputs:opengl:kd = (1, 1, 0)"), (1, 1, 0)),
    "shader_over_prim": (
        material("shader_over_prim", "\n        color3f opengl:kd = (0.2, 0.2, 0.2)",
                 "\n            color3f inputs:opengl:kd = (1, 0, 1)"), (1, 0, 1)),
    "interface_over_prim": (
        material("interface_over_prim", "\n        color3f opengl:kd = (0.2, 0.2, 0.2)\n"
                 "        color3f inputs:opengl:kd = (0.3, 0.6, 0.9)"), (0.3, 0.6, 0.9)),
}


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    body = "".join(text for text, _ in MATERIALS.values())
    cubes = "".join(cube(f"c{i}", name, 2 * i) for i, name in enumerate(MATERIALS))
    path = tmp_path_factory.mktemp("opengl") / "attributes.usda"
    path.write_text(f'#usda 1.0\n(\n    metersPerUnit = 1\n)\ndef Scope "M"\n{{{body}\n}}\n'
                    f'{cubes}\n')
    return load_stage(path, sphere_level=0).scene


def test_material_attributes_are_read_in_every_documented_place(scene):
    kd = np.asarray(gl_materials(scene, half_vector=False).kd)
    for record, row in zip(scene.materials, kd, strict=True):
        expected = MATERIALS[record.name.rsplit("/", 1)[1]][1]
        np.testing.assert_allclose(row, expected, rtol=1e-6, err_msg=record.name)


def test_the_attributes_travel_with_the_scene(tmp_path):
    """Loaded once, the scene renders its custom attributes with the file gone: nothing
    after the loader reads the stage."""
    path = tmp_path / "gone.usda"
    text = material("prim_attribute", "\n        color3f opengl:kd = (1, 0, 0)")
    path.write_text(f'#usda 1.0\n(\n    metersPerUnit = 1\n)\ndef Scope "M"\n{{{text}\n}}\n'
                    f'{cube("box", "prim_attribute", 0)}\n')
    scene = load_stage(path).scene
    path.unlink()
    np.testing.assert_allclose(np.asarray(gl_materials(scene, half_vector=False).kd)[0],
                               (1, 0, 0), rtol=1e-6)


def test_the_opengl_mode_renders_a_material_prim_attribute(tmp_path):
    """`opengl:kd = (1, 0, 0)` and `opengl:ks = 0` on the material prim make the cube red in
    the image (read when the stage is loaded): under the default light, green and blue
    are 0."""
    path = tmp_path / "red.usda"
    text = material("prim_attribute", "\n        color3f opengl:kd = (1, 0, 0)\n"
                    "        color3f opengl:ks = (0, 0, 0)")
    path.write_text(f'#usda 1.0\n(\n    metersPerUnit = 1\n)\ndef Scope "M"\n{{{text}\n}}\n'
                    f'{cube("box", "prim_attribute", 0)}\n')
    scene = load_stage(path).scene
    image = render(scene, RenderOptions(mode="opengl", width=8, height=8, spp=1)).image
    seen = image.max(axis=-1) > 0
    assert seen.mean() > 0.2
    assert np.all(image[seen][:, 0] > 0.1)
    np.testing.assert_array_equal(image[..., 1:], 0.0)
