"""UsdPreviewSurface textures: image decoding, uv primvars, texture lookup against Mitsuba's
`bitmap`, a textured and a normal-mapped quad in every mode and against Mitsuba, and an
unreadable texture's fallback.

The quad spans `[-1, 1]²` in the plane `z = 0` and exactly fills the square image of the
camera at `z = 4` (50 mm lens, 25 mm aperture); its `st` runs from `(0, 0)` at the bottom
left to `(1, 1)` at the top right. Its 2 × 2 texture, clamped, is exactly one texel's value
on the outer quarter of each axis (the bilinear filter blends only between texel centres),
so at 16 × 16 pixels the 4 × 4 pixels of each image corner see one texel.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from PIL import Image
from test_render_mitsuba import agreement, assert_agrees

from brdf import Lambertian
from common.exr import write_exr
from renderer.integrators.materials import MaterialDispatch
from renderer.reference.scene import load_scene
from renderer.rendering import RenderOptions, render
from renderer.scene import MaterialLayout
from renderer.textures import SceneTextures, TextureNode, TextureSet, lookup
from renderer.textures.images import TextureFileError, read_texture
from renderer.usd import load_stage

SIZE = 16
TEXELS = np.array([[[200, 30, 30], [30, 200, 30]], [[30, 30, 200], [200, 200, 30]]], np.uint8)
"""Row 0 is the top of the image (`t = 1`)."""
CORNERS = {(0, 0): (slice(0, 4), slice(0, 4)), (0, 1): (slice(0, 4), slice(12, 16)),
           (1, 0): (slice(12, 16), slice(0, 4)), (1, 1): (slice(12, 16), slice(12, 16))}
"""Texel (row, column) -> the image corner that shows it alone."""
TILT = np.radians(30.0)
HEADER = '#usda 1.0\n(\n    defaultPrim = "World"\n    metersPerUnit = 1\n    upAxis = "Y"\n)\n'
QUAD_POINTS = "[(-1, -1, 0), (1, -1, 0), (1, 1, 0), (-1, 1, 0)]"
VERTEX_ST = 'texCoord2f[] primvars:st = [(0, 0), (1, 0), (1, 1), (0, 1)] (interpolation = "vertex")'


def srgb_to_linear(c):
    c = np.asarray(c, np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def texture_shader(name: str, file: str, *, space="raw", wrap="clamp", extra="",
                   st="</World/Looks/{look}/Reader.outputs:result>") -> str:
    return f'''
            def Shader "{name}"
            {{
                uniform token info:id = "UsdUVTexture"
                asset inputs:file = @{file}@
                token inputs:sourceColorSpace = "{space}"
                token inputs:wrapS = "{wrap}"
                token inputs:wrapT = "{wrap}"
                float2 inputs:st.connect = {st}{extra}
                float3 outputs:rgb
                float outputs:r
            }}'''


def look(name: str, surface: str, shaders: str = "") -> str:
    return f'''
        def Material "{name}"
        {{
            token outputs:surface.connect = </World/Looks/{name}/Surface.outputs:surface>
            def Shader "Surface"
            {{
                uniform token info:id = "UsdPreviewSurface"{surface}
                token outputs:surface
            }}
            def Shader "Reader"
            {{
                uniform token info:id = "UsdPrimvarReader_float2"
                string inputs:varname = "st"
                float2 outputs:result
            }}{shaders.replace("{look}", name)}
        }}'''


def quad(name: str, material: str, points: str = QUAD_POINTS, st: str = VERTEX_ST,
         counts="[4]", indices="[0, 1, 2, 3]") -> str:
    return f'''
    def Mesh "{name}" (
        prepend apiSchemas = ["MaterialBindingAPI"]
    )
    {{
        int[] faceVertexCounts = {counts}
        int[] faceVertexIndices = {indices}
        point3f[] points = {points}
        {st}
        uniform token subdivisionScheme = "none"
        rel material:binding = </World/Looks/{material}>
    }}'''


def sun(degrees: float = 0.0) -> str:
    return f'''
    def DistantLight "Sun"
    {{
        float inputs:intensity = 1
        float inputs:angle = 0
        bool inputs:normalize = 1
        float3 xformOp:rotateXYZ = (0, {degrees}, 0)
        uniform token[] xformOpOrder = ["xformOp:rotateXYZ"]
    }}'''


CAMERA = '''
    def Camera "Camera"
    {
        float focalLength = 50
        float horizontalAperture = 25
        float verticalAperture = 25
        float2 clippingRange = (0.01, 100)
        double3 xformOp:translate = (0, 0, 4)
        uniform token[] xformOpOrder = ["xformOp:translate"]
    }'''


def write_stage(folder, name: str, looks: str, body: str):
    path = folder / f"{name}.usda"
    path.write_text(HEADER + f'def Xform "World"\n{{\n    def Scope "Looks"\n    {{{looks}\n    }}'
                    f'{body}\n}}\n')
    return path


DIFFUSE = '''
                color3f inputs:diffuseColor.connect = </World/Looks/{name}/Image.outputs:rgb>
                float inputs:roughness = 0.6'''


def constant_look(name: str, color) -> str:
    return look(name, f'''
                color3f inputs:diffuseColor = ({color[0]}, {color[1]}, {color[2]})
                float inputs:roughness = 0.6''')


@pytest.fixture(scope="module")
def stages(tmp_path_factory):
    """The stages of this module, keyed by name."""
    tmp = tmp_path_factory.mktemp("textures")
    Image.fromarray(TEXELS).save(tmp / "checker.png")
    tilted = np.array([np.sin(TILT), 0.0, np.cos(TILT)])
    write_exr(tmp / "tilt.exr", np.broadcast_to((tilted + 1) / 2, (2, 2, 3)))
    out = {}
    out["textured"] = write_stage(
        tmp, "textured", look("Tex", DIFFUSE.format(name="Tex"),
                              texture_shader("Image", "checker.png")),
        quad("Quad", "Tex") + sun() + CAMERA)
    # The same quad as four quads of the texels' constant colours.
    looks, body = "", ""
    for (row, col), _ in CORNERS.items():
        color = TEXELS[row, col] / 255.0
        looks += constant_look(f"C{row}{col}", color)
        x0, y0 = col - 1, -row
        pts = f"[({x0}, {y0}, 0), ({x0 + 1}, {y0}, 0), ({x0 + 1}, {y0 + 1}, 0), ({x0}, {y0 + 1}, 0)]"
        body += quad(f"Q{row}{col}", f"C{row}{col}", pts)
    out["constant"] = write_stage(tmp, "constant", looks, body + sun() + CAMERA)
    normal = '''
                color3f inputs:diffuseColor = (0.5, 0.5, 0.5)
                int inputs:useSpecularWorkflow = 1
                color3f inputs:specularColor = (0, 0, 0)
                float inputs:roughness = 1
                normal3f inputs:normal.connect = </World/Looks/Bumpy/Normal.outputs:rgb>'''
    out["normal"] = write_stage(
        tmp, "normal", look("Bumpy", normal, texture_shader(
            "Normal", "tilt.exr", wrap="repeat",
            extra="\n                float4 inputs:scale = (2, 2, 2, 1)"
                  "\n                float4 inputs:bias = (-1, -1, -1, 0)")),
        quad("Quad", "Bumpy") + sun(30.0) + CAMERA)
    fallback = '''
                color3f inputs:diffuseColor.connect = </World/Looks/Lost/Image.outputs:rgb>'''
    Image.fromarray(np.array([[0, 255], [0, 255]], np.uint8)).save(tmp / "mask.png")
    leaf = '''
                color3f inputs:diffuseColor = (0.8, 0.8, 0.8)
                float inputs:roughness = 0.6
                float inputs:opacity.connect = </World/Looks/Leaf/Mask.outputs:r>
                float inputs:opacityThreshold = 0.5'''
    front = "[(-1, -1, 1), (1, -1, 1), (1, 1, 1), (-1, 1, 1)]"
    half = "[(0, -1, 1), (1, -1, 1), (1, 1, 1), (0, 1, 1)]"
    back = constant_look("Back", (0.2, 0.6, 0.2)) + constant_look("Half", (0.8, 0.8, 0.8))
    out["cutout"] = write_stage(
        tmp, "cutout", look("Leaf", leaf, texture_shader("Mask", "mask.png")) + back,
        quad("Front", "Leaf", front) + quad("Wall", "Back") + sun(30.0) + CAMERA)
    out["half"] = write_stage(tmp, "half", back, quad("Front", "Half", half) + quad("Wall", "Back")
                              + sun(30.0) + CAMERA)
    out["missing"] = write_stage(
        tmp, "missing", look("Lost", fallback, texture_shader(
            "Image", "missing.png", extra="\n                float4 inputs:fallback = (0.2, 0.4, 0.6, 1)")),
        quad("Quad", "Lost") + sun() + CAMERA)
    return out


@pytest.fixture(scope="module")
def scenes(stages):
    return {name: load_stage(path) for name, path in stages.items()}


def _options(mode, **kw):
    return RenderOptions(mode=mode, width=SIZE, height=SIZE, spp=kw.pop("spp", 16),
                         progress=False, **kw)


# ---------------------------------------------------------------------------------------
# Images
# ---------------------------------------------------------------------------------------


def test_png_and_jpeg_decode_by_colour_space(tmp_path):
    """`auto` and `sRGB` decode 8-bit colour images from sRGB, `raw` keeps the stored
    values; one- and two-channel images spread as UsdUVTexture says; JPEG reads."""
    Image.fromarray(TEXELS).save(tmp_path / "c.png")
    for space in ("auto", "sRGB"):
        got = read_texture(tmp_path / "c.png", space)
        assert got.srgb and got.channels == 3
        np.testing.assert_allclose(got.texels[..., :3], srgb_to_linear(TEXELS / 255.0),
                                   atol=2e-4)
        np.testing.assert_array_equal(got.texels[..., 3], 1.0)
    raw = read_texture(tmp_path / "c.png", "raw")
    np.testing.assert_allclose(raw.texels[..., :3], TEXELS / 255.0, atol=1e-6)
    grey = np.array([[10, 200]], np.uint8)
    Image.fromarray(grey).save(tmp_path / "g.png")
    g = read_texture(tmp_path / "g.png")  # auto: a one-channel image is data
    assert not g.srgb
    np.testing.assert_allclose(g.texels[0, 1], [200 / 255] * 3 + [1.0], atol=1e-6)
    Image.fromarray(np.dstack([grey, 255 - grey]), "LA").save(tmp_path / "la.png")
    la = read_texture(tmp_path / "la.png")
    np.testing.assert_allclose(la.texels[0, 0], [10 / 255] * 3 + [245 / 255], atol=1e-6)
    Image.fromarray(np.full((8, 8, 3), 128, np.uint8)).save(tmp_path / "c.jpg", quality=100)
    jpeg = read_texture(tmp_path / "c.jpg", "raw")
    np.testing.assert_allclose(jpeg.texels[..., :3], 128 / 255, atol=2 / 255)


def test_exr_reads_linear_and_bad_files_name_themselves(tmp_path):
    values = np.random.default_rng(0).random((3, 4, 3)).astype(np.float32)
    write_exr(tmp_path / "t.exr", values)
    got = read_texture(tmp_path / "t.exr")
    np.testing.assert_array_equal(got.texels[..., :3], values)
    (tmp_path / "broken.png").write_bytes(b"not an image")
    for name in ("broken.png", "absent.png"):
        with pytest.raises(TextureFileError, match=name):
            read_texture(tmp_path / name)


def _node(mode, transform=((1.0, 0.0, 0.0), (0.0, 1.0, 0.0))):
    return TextureNode("n", 0, (mode, mode), np.ones(4, np.float32), np.zeros(4, np.float32),
                       np.zeros(4, np.float32), np.asarray(transform, np.float32), "st")


@pytest.mark.mitsuba
@pytest.mark.parametrize("mode", ["repeat", "mirror", "clamp"])
def test_lookup_equals_mitsuba_bitmap(mode):
    """Bilinear filtering, wrap modes and the uv transform equal Mitsuba's `bitmap` on the
    same texels, at uv far outside [0, 1]."""
    from brdf.mitsuba.runtime import mitsuba
    from renderer.reference.textured import _bitmap, mitsuba_uv

    mi = mitsuba()
    rng = np.random.default_rng(1)
    image = rng.random((3, 5, 4)).astype(np.float32)
    node = _node(mode, ((1.3, 0.2, 0.1), (-0.1, 0.8, 0.3)))
    uv = rng.uniform(-1.5, 2.5, (256, 2)).astype(np.float32)
    ours = lookup(TextureSet.build(SceneTextures((image,), (node,)), []),
                  jnp.zeros(len(uv), jnp.int32), jnp.asarray(uv))
    si = mi.SurfaceInteraction3f()
    m = mitsuba_uv(uv)
    si.uv = mi.Point2f(mi.Float(m[:, 0]), mi.Float(m[:, 1]))
    theirs = np.array(_bitmap(mi, node, image[..., :3], print).eval(si)).reshape(3, -1).T
    np.testing.assert_allclose(np.asarray(ours)[:, :3], theirs, atol=1e-5)


def test_black_wrap_is_zero_outside_and_fallback_without_image():
    image = np.full((2, 2, 4), 0.5, np.float32)
    node = dataclasses.replace(_node("black"), bias=np.full(4, 0.1, np.float32))
    lost = dataclasses.replace(node, image=-1, fallback=np.array([0.2, 0.4, 0.6, 1.0],
                                                                 np.float32))
    table = TextureSet.build(SceneTextures((image,), (node, lost)), [])
    uv = jnp.asarray([[0.5, 0.5], [1.6, 0.5], [0.5, -2.0], [1.0, 0.5]])
    got = np.asarray(lookup(table, jnp.zeros(4, jnp.int32), uv))
    np.testing.assert_allclose(got[:, 0], [0.6, 0.1, 0.1, 0.35], atol=1e-6)
    np.testing.assert_allclose(np.asarray(lookup(table, jnp.ones(4, jnp.int32), uv)),
                               np.tile(lost.fallback, (4, 1)))


# ---------------------------------------------------------------------------------------
# uv primvars
# ---------------------------------------------------------------------------------------

TRIANGLE_ST = {  # the quad's corners (0, 1, 2) and (0, 2, 3) in fan order
    "vertex": VERTEX_ST,
    "faceVarying": 'texCoord2f[] primvars:st = [(0, 0), (1, 0), (1, 1), (0, 1)] '
                   '(interpolation = "faceVarying")',
    "indexed faceVarying": 'texCoord2f[] primvars:st = [(1, 1), (0, 0), (0, 1), (1, 0)] '
                           '(interpolation = "faceVarying")\n'
                           '        int[] primvars:st:indices = [1, 3, 0, 2]',
    "indexed vertex": 'texCoord2f[] primvars:st = [(1, 0), (0, 1), (0, 0), (1, 1)] '
                      '(interpolation = "vertex")\n        int[] primvars:st:indices = [2, 0, 3, 1]',
}


@pytest.mark.parametrize("kind", list(TRIANGLE_ST))
def test_uv_primvars_are_read_at_the_corners(tmp_path, kind):
    path = write_stage(tmp_path, "uv", look("Tex", DIFFUSE.format(name="Tex"),
                                            texture_shader("Image", "none.png")),
                       quad("Quad", "Tex", st=TRIANGLE_ST[kind]) + sun() + CAMERA)
    geometry = load_stage(path).scene.geometry
    expected = [[[0, 0], [1, 0], [1, 1]], [[0, 0], [1, 1], [0, 1]]]
    np.testing.assert_allclose(np.asarray(geometry.uv), expected)


def test_uv_of_instances_and_missing_primvars(tmp_path):
    """A textured prototype keeps its uv when instanced and when copied out; a gprim
    without the primvar reads the reader's fallback, warned."""
    body = '''
    def PointInstancer "Many"
    {
        rel prototypes = </World/Many/Protos/Proto>
        int[] protoIndices = [0, 0]
        point3f[] positions = [(-2, 0, 0), (2, 0, 0)]
        def Scope "Protos"
        {''' + quad("Proto", "Tex").replace("\n    ", "\n            ") + '''
        }
    }''' + quad("Bare", "Tex", st="") + sun() + CAMERA
    path = write_stage(tmp_path, "many", look("Tex", DIFFUSE.format(name="Tex"),
                                              texture_shader("Image", "none.png")), body)
    instanced, warnings = load_stage(path)
    assert any("no texture coordinates 'st'" in w and "/World/Bare" in w for w in warnings)
    geometry = instanced.geometry
    rows = geometry.world_rows
    np.testing.assert_array_equal(np.asarray(geometry.uv)[:rows], 0.0)  # the reader's fallback
    copied = load_stage(path, instancing=False).scene.geometry
    flat = geometry.flattened()
    np.testing.assert_allclose(np.asarray(flat.uv), np.asarray(copied.uv))
    assert np.ptp(np.asarray(copied.uv)) == 1.0


# ---------------------------------------------------------------------------------------
# The textured quad in every mode
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("mode", ["opengl", "direct", "path"])
def test_textured_quad_shows_the_texels(scenes, mode):
    """Each image corner of the textured quad equals, paired (same seed), the render of the
    same quad as four quads of the texels' constant colours; opengl's albedo is the texel."""
    options = _options(mode, spp=4, **({"max_depth": 3} if mode == "path" else {}))
    textured = render(scenes["textured"].scene, options)
    constant = render(scenes["constant"].scene, options)
    for (row, col), where in CORNERS.items():
        got, want = textured.image[where], constant.image[where]
        assert want.mean() > 0.02
        np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-6, err_msg=f"{mode} {row}{col}")
        if mode == "opengl":
            np.testing.assert_allclose(textured.aovs["albedo"][where],
                                       np.broadcast_to(TEXELS[row, col] / 255.0, (4, 4, 3)),
                                       atol=1e-6)
    assert np.ptp(textured.image[..., 0]) > 0.1  # the texels differ across the image


def test_textures_inside_a_usdz_package(stages, tmp_path):
    from pxr import UsdUtils

    package = tmp_path / "quad.usdz"
    assert UsdUtils.CreateNewUsdzPackage(str(stages["textured"]), str(package))
    scene, warnings = load_stage(package)
    assert not any("texture" in w for w in warnings), warnings
    np.testing.assert_allclose(scene.textures.images[0][..., :3], TEXELS / 255.0, atol=1e-6)


def test_radiosity_warns_and_uses_the_texture_mean(scenes):
    from renderer.integrators.radiosity import diffuse_scene

    scene = scenes["textured"].scene
    diffuse, warnings = diffuse_scene(scene)
    assert any("textures are not evaluated per point" in w and "/World/Looks/Tex" in w
               for w in warnings)
    np.testing.assert_allclose(np.asarray(diffuse.materials[0].model.albedo),
                               (TEXELS / 255.0).reshape(-1, 3).mean(axis=0), atol=1e-6)


def test_textures_are_data(stages, scenes, tmp_path):
    """Without textures the material table is as before; replacing a textured material (of
    two texture nodes) by a fitted model drops its textures and keeps the arrays' shapes
    and the compiled structure."""
    two = DIFFUSE.format(name="Two").replace(
        "float inputs:roughness = 0.6",
        "float inputs:roughness.connect = </World/Looks/Two/Rough.outputs:r>")
    shaders = texture_shader("Image", str(stages["textured"].parent / "checker.png")) + (
        texture_shader("Rough", str(stages["textured"].parent / "mask.png")))
    path = write_stage(tmp_path, "two", look("Two", two, shaders), quad("Quad", "Two") + sun())
    scene = load_stage(path).scene
    assert len(scene.materials[0].textures.nodes) == 2
    fitted = Lambertian(jnp.full(3, 0.3, jnp.float32))
    layout = MaterialLayout.of([[r.model for r in scene.materials], [fitted]])
    truth = dataclasses.replace(scene, layout=layout)
    swapped = dataclasses.replace(truth, materials=(dataclasses.replace(
        truth.materials[0], model=fitted),))
    a, b = MaterialDispatch.from_scene(truth), MaterialDispatch.from_scene(swapped)
    leaves = [eqx.filter(t, eqx.is_array) for t in (a, b)]
    assert jax.tree.structure(leaves[0]) == jax.tree.structure(leaves[1])
    assert [x.shape for x in jax.tree.leaves(leaves[0])] == [
        x.shape for x in jax.tree.leaves(leaves[1])]
    assert bool(a.textures.textured[0]) and not bool(b.textures.textured[0])
    assert MaterialDispatch.from_scene(scenes["constant"].scene).textures is None


def test_unreadable_texture_falls_back_with_a_warning(scenes):
    scene, warnings = scenes["missing"]
    assert any("missing.png" in w and "fallback is used" in w for w in warnings)
    image = render(scene, _options("opengl", spp=1))
    np.testing.assert_allclose(image.aovs["albedo"], np.broadcast_to([0.2, 0.4, 0.6],
                                                                     (SIZE, SIZE, 3)), atol=1e-6)


@pytest.mark.parametrize("mode", ["opengl", "direct", "path"])
def test_cut_out_quad_equals_the_quad_it_leaves(scenes, mode):
    """A quad whose opacity texture is below `opacityThreshold` on its left half renders, in
    camera rays and shadow rays (the light comes from 30° off the axis, so the wall behind
    is partly in the right half's shadow), as the right half alone (paired, same seed)."""
    extra = {"path": {"max_depth": 3}, "direct": {"shadows": True}}.get(mode, {})
    options = _options(mode, spp=4, **extra)
    cut = render(scenes["cutout"].scene, options)
    half = render(scenes["half"].scene, options)
    np.testing.assert_allclose(cut.image, half.image, rtol=1e-4, atol=1e-6)
    wall = np.asarray([0.2, 0.6, 0.2])
    seen = cut.aovs["albedo"][:, : SIZE // 2 - 1] if mode == "opengl" else None
    if seen is not None:
        np.testing.assert_allclose(seen, np.broadcast_to(wall, seen.shape), atol=1e-6)
    if mode != "opengl":  # the wall seen through the hole is lit on the left, shadowed right
        lit = cut.image[:, : SIZE // 2 - 1, 1]
        assert lit[:, 0].min() > 4 * lit[:, -1].max()


# ---------------------------------------------------------------------------------------
# The normal-mapped quad
# ---------------------------------------------------------------------------------------


def test_normal_map_tilts_the_normal_along_the_tangent(scenes):
    """The map tilts the normal by 30° towards +s (the quad's +x), the light comes from 30°
    off the axis towards +x: opengl's diffuse term `kd E cos(0) / π` at every pixel, and
    the normal AOV of direct is the tilted normal (a wrong tangent gives cos 60°)."""
    scene, warnings = scenes["normal"]
    assert not any("normal" in w for w in warnings), warnings
    gl = render(scene, _options("opengl", spp=1))
    np.testing.assert_allclose(gl.image, 0.5 / np.pi, rtol=1e-4)
    direct = render(scene, _options("direct", spp=1))
    np.testing.assert_allclose(direct.aovs["normal"],
                               np.broadcast_to([np.sin(TILT), 0, np.cos(TILT)], (SIZE, SIZE, 3)),
                               atol=1e-5)


# ---------------------------------------------------------------------------------------
# Against Mitsuba
# ---------------------------------------------------------------------------------------


@pytest.mark.mitsuba
@pytest.mark.parametrize("name", ["textured", "normal"])
def test_textured_quads_agree_with_mitsuba(scenes, name):
    scene = scenes[name].scene
    assert load_scene(scene, SIZE, SIZE).warnings == ()
    assert_agrees(agreement(scene, 16, size=SIZE), name)


@pytest.mark.mitsuba
def test_cut_out_quad_agrees_with_mitsuba(scenes):
    """Mitsuba's `mask` (volpath) against our cut-outs, camera and shadow rays."""
    scene = scenes["cutout"].scene
    assert load_scene(scene, SIZE, SIZE).warnings == ()
    assert_agrees(agreement(scene, 16, size=SIZE), "cutout")


def test_a_cut_out_material_covers_only_the_pixels_it_keeps(scenes):
    """The comparison's regions (`renderer.compare.regions`) of the cut-out quad are those
    of the half quad it leaves: the cut-away half is the wall's."""
    from renderer import trace
    from renderer.compare.regions import pixel_regions

    cut, half = (pixel_regions(s.scene, trace.build(s.scene.geometry), SIZE, SIZE)
                 for s in (scenes["cutout"], scenes["half"]))
    np.testing.assert_array_equal(cut.materials["/World/Looks/Leaf"],
                                  half.materials["/World/Looks/Half"])
    np.testing.assert_array_equal(cut.materials["/World/Looks/Back"],
                                  half.materials["/World/Looks/Back"])
    assert cut.materials["/World/Looks/Back"].sum() > SIZE  # seen through the hole


# ---------------------------------------------------------------------------------------
# Memory: the header decides before the decoder runs
# ---------------------------------------------------------------------------------------


def header_only_png(path, width: int, height: int, padding: int = 0) -> None:
    """A PNG whose header says `width × height` RGB pixels and whose data hold one row, then
    `padding` zero bytes (OpenImageIO refuses a header that claims a thousand times its
    file's size; the file of the hostile report was 1.1 MB): a file that a decoder could
    only fail on, or run out of memory with."""
    import struct
    import zlib

    def chunk(kind: bytes, data: bytes) -> bytes:
        return (struct.pack(">I", len(data)) + kind + data
                + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF))

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    row = zlib.compress(b"\x00" + b"\x80" * (3 * width))
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", row)
                     + (chunk(b"IDAT", bytes(padding)) if padding else b"")
                     + chunk(b"IEND", b""))


def test_a_texture_past_the_memory_limit_is_refused_from_its_header(tmp_path):
    """A 20,000² PNG of 1.1 MB is refused, naming the file, its size and the
    limit, from its header alone: the same file of 64² pixels, under no limit, reaches the
    decoder, which fails on the missing rows (so the refusal came before decoding)."""
    from common import memory

    big, small = tmp_path / "big.png", tmp_path / "small.png"
    header_only_png(big, 20000, 20000, padding=1_100_000)
    header_only_png(small, 64, 64)
    with memory.limited(memory.parse_size("512M")), pytest.raises(
            memory.MemoryLimitError, match=r"the texture .*big.png \(20000×20000 pixels, 3 "
                                           r"channels\) needs about .*--max-memory"):
        read_texture(big)
    with pytest.raises(TextureFileError, match="small.png"):
        read_texture(small)
    with memory.limited(1024), pytest.raises(memory.MemoryLimitError, match="small.png"):
        read_texture(small)
    # the textures read before count: one that fits alone is refused beside them
    with memory.limited(64 << 20), pytest.raises(memory.MemoryLimitError,
                                                 match="beside 64 MiB of textures"):
        read_texture(small, held=64 << 20)


def test_render_refuses_a_huge_texture_under_max_memory(tmp_path):
    """`brdf-scene render --max-memory 512M` of a stage whose texture decodes to more: exit
    1, the file and the limit named, nothing written, the inputs unchanged."""
    from conftest import digests
    from typer.testing import CliRunner

    from renderer.cli import app

    header_only_png(tmp_path / "big.png", 20000, 20000, padding=1_100_000)
    stage = write_stage(tmp_path, "huge", look("Tex", DIFFUSE.format(name="Tex"),
                                               texture_shader("Image", "big.png")),
                        quad("Quad", "Tex") + sun() + CAMERA)
    inputs = [stage, tmp_path / "big.png"]
    before = digests(inputs)
    r = CliRunner().invoke(app, ["render", str(stage), "-o", str(tmp_path / "out.exr"),
                                 "--width", "8", "--height", "8", "--spp", "1",
                                 "--max-memory", "512M", "--no-progress"])
    text = " ".join(r.output.split())
    assert r.exit_code == 1, r.output
    assert "big.png" in text and "20000×20000" in text and "--max-memory" in text
    assert not (tmp_path / "out.exr").exists() and not (tmp_path / "out.png").exists()
    assert digests(inputs) == before


def test_materials_of_one_file_share_one_float32_image(tmp_path):
    """Two materials reading one file hold one decoded copy of it, in float32."""
    Image.fromarray(TEXELS).save(tmp_path / "checker.png")
    looks = (look("A", DIFFUSE.format(name="A"), texture_shader("Image", "checker.png"))
             + look("B", DIFFUSE.format(name="B"), texture_shader("Image", "checker.png")))
    right = "[(1, -1, 0), (3, -1, 0), (3, 1, 0), (1, 1, 0)]"
    stage = write_stage(tmp_path, "shared", looks,
                        quad("Left", "A") + quad("Right", "B", right) + sun() + CAMERA)
    textures = load_stage(stage).scene.textures
    assert len(textures.nodes) == 2 and len(textures.images) == 1
    assert textures.images[0].dtype == np.float32


def _veiled(tmp_path, veil, below: float):
    """`(the stage with the quad of look `veil(below)` before the wall, the wall alone)`,
    loaded, after checking the cut-out: at `below` the quad is cut out (warned, its
    triangles dropped); at opacity 0.6 it is kept, with no note about opacity."""
    front = "[(-1, -1, 1), (1, -1, 1), (1, 1, 1), (-1, 1, 1)]"
    wall = constant_look("Back", (0.2, 0.6, 0.2))
    gone, warnings = load_stage(write_stage(tmp_path, "gone", veil(below) + wall,
                                            quad("Front", "Veil", front) + quad("Wall", "Back")
                                            + sun(30.0) + CAMERA))
    alone = load_stage(write_stage(tmp_path, "alone", wall, quad("Wall", "Back") + sun(30.0)
                                   + CAMERA)).scene
    kept, kept_warnings = load_stage(write_stage(tmp_path, "kept", veil(0.6) + wall,
                                                 quad("Front", "Veil", front)
                                                 + quad("Wall", "Back") + sun(30.0) + CAMERA))
    assert any("cut out" in w and "/World/Looks/Veil" in w for w in warnings), warnings
    assert len(gone.geometry.vertices) == len(alone.geometry.vertices)
    assert not any("opacity" in w for w in kept_warnings), kept_warnings
    assert len(kept.geometry.vertices) > len(alone.geometry.vertices)
    return gone, alone


@pytest.mark.parametrize("mode", ["direct", "path"])
def test_a_constant_opacity_below_the_threshold_cuts_the_whole_surface_out(tmp_path, mode):
    """A quad of constant opacity 0.3 under opacityThreshold 0.5 is not there: the scene
    renders as the wall alone (paired, same seed) and its triangles are dropped; at opacity
    0.6 the quad is kept, opaque (above the threshold), with no note about opacity. The
    reference builds its meshes from the same triangles."""

    def veil(opacity):
        return look("Veil", f'''
                color3f inputs:diffuseColor = (0.8, 0.8, 0.8)
                float inputs:opacity = {opacity}
                float inputs:opacityThreshold = 0.5''')

    gone, alone = _veiled(tmp_path, veil, 0.3)
    options = _options(mode, spp=4, **({"max_depth": 3} if mode == "path" else {}))
    np.testing.assert_allclose(render(gone, options).image, render(alone, options).image,
                               rtol=1e-5, atol=1e-7)


def test_an_opacity_through_the_materials_interface_is_cut_away(tmp_path):
    """A UsdPreviewSurface whose `opacity` connects to its material's interface input of
    value 0.2, under `opacityThreshold` 0.5, is cut away like a constant 0.2: its triangles
    are dropped; at 0.6 through the same connection the quad is kept."""

    def veil(opacity):
        return f'''
        def Material "Veil"
        {{
            float inputs:opacity = {opacity}
            token outputs:surface.connect = </World/Looks/Veil/Surface.outputs:surface>
            def Shader "Surface"
            {{
                uniform token info:id = "UsdPreviewSurface"
                color3f inputs:diffuseColor = (0.8, 0.8, 0.8)
                float inputs:opacity.connect = </World/Looks/Veil.inputs:opacity>
                float inputs:opacityThreshold = 0.5
                token outputs:surface
            }}
        }}'''

    _veiled(tmp_path, veil, 0.2)
