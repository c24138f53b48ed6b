"""Mode `path`: white furnaces, agreement with Mitsuba's `path` integrator, 1/spp convergence.

Images are tiny and sample counts high: what is tested is the estimator's expectation, and
the noise of a few hundred pixels must stay well below each tolerance. Scenes are written as
USD text into a temporary folder and loaded like any stage.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest
from conftest import rel_mse, shared_file
from typer.testing import CliRunner

from brdf import Lambertian
from common.exr import read_exr
from renderer import rendering as render_module
from renderer.cli import app
from renderer.compare.units import with_models
from renderer.integrators.path import PathIntegrator, default_lanes
from renderer.integrators.radiosity import diffuse_scene
from renderer.reference.scene import render_reference
from renderer.rendering import RenderOptions, render
from renderer.usd import load_stage

HEADER = '''#usda 1.0
(
    defaultPrim = "World"
    metersPerUnit = 1
    upAxis = "Y"
)
'''


def camera(z: float, aperture: float, near: float = 0.01) -> str:
    """A camera on the +Z axis at `z` looking down -Z, focal length 50 mm."""
    return f'''
    def Camera "Camera"
    {{
        float focalLength = 50
        float horizontalAperture = {aperture}
        float verticalAperture = {aperture}
        float2 clippingRange = ({near}, 100)
        double3 xformOp:translate = (0, 0, {z})
        uniform token[] xformOpOrder = ["xformOp:translate"]
    }}'''


def material(name: str, surface: str, mitsuba: str = "") -> str:
    """A material whose universal surface is `surface` (a shader body), with an optional
    Mitsuba ground truth shader body."""
    out = f'''
        def Material "{name}"
        {{
            token outputs:surface.connect = </World/Looks/{name}/Surface.outputs:surface>'''
    if mitsuba:
        out += f'''
            token outputs:mitsuba:surface.connect = </World/Looks/{name}/Mitsuba.outputs:surface>
            def Shader "Mitsuba"
            {{{mitsuba}
                token outputs:surface
            }}'''
    return out + f'''
            def Shader "Surface"
            {{{surface}
                token outputs:surface
            }}
        }}'''


def sphere(name: str, look: str, center=(0, 0, 0), radius=1.0, extra: str = "") -> str:
    return f'''
    def Sphere "{name}" (
        prepend apiSchemas = ["MaterialBindingAPI"]
    )
    {{
        double radius = {radius}
        rel material:binding = </World/Looks/{look}>
        double3 xformOp:translate = {tuple(center)}
        uniform token[] xformOpOrder = ["xformOp:translate"]{extra}
    }}'''


def stage(tmp, name: str, looks: str, body: str):
    path = tmp / f"{name}.usda"
    path.write_text(HEADER + f'''
def Xform "World"
{{
    def Scope "Looks"
    {{{looks}
    }}{body}
}}
''')
    return load_stage(path, sphere_level=3).scene


def lambert(albedo: float) -> str:
    return f'''
                uniform token info:id = "brdf:lambert"
                color3f inputs:albedo = ({albedo}, {albedo}, {albedo})'''


SKY = '''
    def DomeLight "Sky"
    {
        float inputs:intensity = 1
    }'''


# The camera at z = 4 sees a sphere of radius 1 within 14.5° of its axis; an aperture of
# 17.5 mm at 50 mm puts the image corners at 13.9°, so every pixel sees the sphere.
FILLED = camera(4.0, 17.5)


def render_path(scene, size, spp, *, max_depth, seed=0, chunk_samples=None):
    options = RenderOptions(mode="path", width=size, height=size, spp=spp, seed=seed,
                            max_depth=max_depth,
                            chunk_samples=chunk_samples or RenderOptions.chunk_samples)
    result = render(scene, options)
    assert result.nonfinite == 0
    return result.image.astype(np.float64)


# ---------------------------------------------------------------------------------------
# White furnaces
# ---------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("path")
    out = {}
    for albedo in (1.0, 0.5):
        out[f"dome-{albedo}"] = stage(tmp, f"dome-{albedo}", material("Ball", lambert(albedo)),
                                      sphere("Ball", "Ball") + SKY + FILLED)
    ggx = '''
                uniform token info:id = "brdf:ggx"
                float inputs:alpha = 0.5
                color3f inputs:f0 = (1, 1, 1)'''
    mitsuba = '''
                uniform token info:id = "mitsuba:roughconductor"
                string inputs:distribution = "ggx"
                float inputs:alpha = 0.5
                string inputs:material = "none"'''
    out["dome-ggx"] = stage(tmp, "dome-ggx", material("Ball", ggx, mitsuba),
                            sphere("Ball", "Ball") + SKY + FILLED)
    for albedo in (1.0, 0.5):
        glow = f'''
                uniform token info:id = "UsdPreviewSurface"
                color3f inputs:diffuseColor = ({albedo}, {albedo}, {albedo})
                color3f inputs:emissiveColor = (1, 1, 1)
                float inputs:ior = 1'''
        inside = sphere("Shell", "Shell", radius=2.0, extra="\n        uniform bool doubleSided = 1")
        shell = stage(tmp, f"inside-{albedo}", material("Shell", glow), inside + camera(0.0, 36.0))
        # The UsdPreviewSurface carries the emission; its specular lobe (F90 = 1, as the
        # specification says, even for ior 1) reflects at grazing angles, so the furnace's
        # reflectance is made exactly Lambertian.
        out[f"inside-{albedo}"] = with_models(
            shell, {r.name: Lambertian(jnp.full(3, albedo)) for r in shell.materials})
    return out


@pytest.mark.parametrize("albedo", [1.0, 0.5])
def test_furnace_diffuse_sphere_in_a_dome(scenes, albedo):
    """A Lambertian sphere under a constant dome of radiance 1 reflects `albedo` everywhere:
    a convex object never sees itself, so one bounce is all there is at any depth."""
    scene = scenes[f"dome-{albedo}"]
    assert [m.model.__class__.__name__ for m in scene.materials] == ["Lambertian"]
    image = render_path(scene, 4, 16384, max_depth=-1)
    np.testing.assert_allclose(image, albedo, rtol=0.01)


def test_path_aovs_are_those_of_the_first_hit(scenes):
    """Depth, normal and albedo AOVs of `path` equal those of `direct`: both come from the
    first hits of the same camera rays (a Lambertian's sampled albedo is exact), also when
    lanes are refilled (16384 camera rays, more than the lanes in flight)."""
    scene = scenes["dome-0.5"]
    common = {"width": 8, "height": 8, "spp": 256, "seed": 3}
    path = render(scene, RenderOptions(mode="path", max_depth=-1, **common))
    direct = render(scene, RenderOptions(mode="direct", **common))
    assert 8 * 8 * 256 > default_lanes()
    for name in ("depth", "normal", "albedo"):
        np.testing.assert_allclose(path.aovs[name], direct.aovs[name], atol=1e-5, err_msg=name)
    np.testing.assert_allclose(path.aovs["albedo"], 0.5, rtol=1e-5)
    assert np.all(path.aovs["depth"] > 2.0)


def test_command_renders_mode_path(scenes, tmp_path):
    """`brdf-scene render --mode path` (the same kernel as the furnace above)."""
    scene = scenes["dome-0.5"]
    out = tmp_path / "furnace.exr"
    r = CliRunner().invoke(app, ["render", scene.info.path, "--mode", "path", "--spp", "16384",
                                 "--width", "4", "--height", "4", "--max-depth", "-1",
                                 "-o", str(out), "--no-progress", "--no-preview"])
    assert r.exit_code == 0, r.output
    assert "path 4x4 16384 spp" in r.output.splitlines()[0]
    np.testing.assert_allclose(read_exr(out)[0], 0.5, rtol=0.01)


def test_an_interrupted_render_is_the_mean_of_the_passes_done(scenes, monkeypatch):
    """Stopping early (Ctrl-C) during pass 3 returns the mean of passes 1 and 2."""
    calls = []

    def compiled(integrator, camera, base, chunk, width, rows, spp, kind):
        def kernel(dyn, cam, b, c):
            calls.append(c)
            if len(calls) == 3:
                raise KeyboardInterrupt
            value = np.full((rows, width, 3), len(calls) * spp, np.float32)
            zeros = np.zeros((rows, width), np.float32)
            return value, zeros, value, value, 0
        return kernel, 0.0

    monkeypatch.setattr(render_module, "_compiled", compiled)
    options = RenderOptions(mode="path", width=4, height=4, spp=64, chunk_samples=4 * 4 * 16)
    result = render(scenes["dome-0.5"], options)
    assert result.spp == 32
    np.testing.assert_array_equal(result.image, 1.5)
    assert "interrupted after 32 of 64 spp" in result.summary(scenes["dome-0.5"])


@pytest.mark.parametrize("albedo", [1.0, 0.5])
def test_furnace_inside_a_glowing_sphere(scenes, albedo):
    """Inside a closed sphere that emits 1 and reflects `albedo`, every point receives the
    same irradiance, so the radiance is the geometric series `Σ_{k < D} albedo^k` of the
    path depth `D` (here 3: emission, one and two bounces)."""
    image = render_path(scenes[f"inside-{albedo}"], 4, 4096, max_depth=3)
    expected = sum(albedo**k for k in range(3))
    np.testing.assert_allclose(image, expected, rtol=0.01)


def test_furnace_ggx_conductor_loses_single_scattering_energy(scenes):
    """A GGX conductor with Fresnel 1 (α = 0.5, separable masking) in the white furnace
    reflects its directional albedo, below 1 by the energy single scattering loses (31 % at
    normal incidence), as Mitsuba's `roughconductor` with `material = "none"` renders the
    same scene."""
    scene = scenes["dome-ggx"]
    ours = render_path(scene, 8, 2048, max_depth=-1)
    reference = render_reference(scene, 8, 8, 32768, integrator="path", max_depth=-1).image
    assert rel_mse(ours, reference) < 5e-4
    assert abs(ours.mean() / reference.mean() - 1.0) < 0.005
    model = scene.materials[0].model
    normal_albedo = float(model.directional_albedo(jnp.array([0.0, 0.0, 1.0]), 256)[0])
    assert normal_albedo < 0.7
    # The central pixels look at the (tessellated) sphere within 2° of its normal.
    assert abs(ours[3:5, 3:5].mean() / normal_albedo - 1.0) < 0.02
    assert np.all(ours < 1.0)


# ---------------------------------------------------------------------------------------
# Against Mitsuba's path integrator
# ---------------------------------------------------------------------------------------

CORNELL_SIZE = 16
LEVELS = (64, 128, 256, 512, 1024)
CHUNK = CORNELL_SIZE * CORNELL_SIZE * LEVELS[0]


@pytest.fixture(scope="module")
def cornell():
    """The diffuse Cornell box (Mitsuba has no plugin for the file's `UsdPreviewSurface`
    lobe sum), our renders at `LEVELS` spp (independent seeds, one compiled kernel) and
    Mitsuba's at 65536 spp, `max_depth = 8`."""
    scene = diffuse_scene(load_stage(shared_file("usd/cornell-box.usda")).scene)[0]
    ours = {spp: render_path(scene, CORNELL_SIZE, spp, max_depth=8, seed=spp,
                             chunk_samples=CHUNK) for spp in LEVELS}
    reference = render_reference(scene, CORNELL_SIZE, CORNELL_SIZE, 65536, integrator="path",
                                 max_depth=8).image
    return ours, reference


def test_cornell_box_agrees_with_mitsuba(cornell):
    ours, reference = cornell
    assert rel_mse(ours[LEVELS[-1]], reference) < 1e-3


def test_error_falls_as_one_over_spp(cornell):
    ours, reference = cornell
    errors = [rel_mse(ours[spp], reference) for spp in LEVELS]
    slope = np.polyfit(np.log(LEVELS), np.log(errors), 1)[0]
    assert abs(slope + 1.0) < 0.1, (slope, errors)


GLOSSY_LOOKS = (
    material("Floor", lambert(0.5))
    + material("Wall", lambert(0.7))
    + material("Metal", '''
                uniform token info:id = "brdf:ggx-conductor"
                float inputs:alpha = 0.15
                color3f inputs:reflectivity = (0.9, 0.7, 0.4)
                color3f inputs:edge_tint = (0.9, 0.8, 0.6)''')
    + material("Plastic", '''
                uniform token info:id = "brdf:blinn-phong"
                color3f inputs:ks = (0.3, 0.5, 0.8)
                float inputs:exponent = 40''')
)


def quad(name: str, look: str, points) -> str:
    return f'''
    def Mesh "{name}" (
        prepend apiSchemas = ["MaterialBindingAPI"]
    )
    {{
        int[] faceVertexCounts = [4]
        int[] faceVertexIndices = [0, 1, 2, 3]
        point3f[] points = {list(points)}
        rel material:binding = </World/Looks/{look}>
    }}'''


GLOSSY_BODY = (
    quad("Floor", "Floor", [(-4, 0, 4), (4, 0, 4), (4, 0, -2), (-4, 0, -2)])
    + quad("Wall", "Wall", [(-4, 0, -2), (4, 0, -2), (4, 4, -2), (-4, 4, -2)])
    + sphere("Metal", "Metal", center=(-0.8, 0.6, 0.0), radius=0.6)
    + sphere("Plastic", "Plastic", center=(0.8, 0.6, 0.0), radius=0.6)
    + '''
    def RectLight "Key"
    {
        float inputs:intensity = 6
        float inputs:width = 1.5
        float inputs:height = 1.5
        double3 xformOp:translate = (0, 3, 0.5)
        float xformOp:rotateX = -90
        uniform token[] xformOpOrder = ["xformOp:translate", "xformOp:rotateX"]
    }
    def SphereLight "Fill"
    {
        float inputs:intensity = 40
        float inputs:radius = 0.15
        double3 xformOp:translate = (2, 1.5, 1.5)
        uniform token[] xformOpOrder = ["xformOp:translate"]
    }'''
    + camera(6.0, 30.0).replace("(0, 0, 6.0)", "(0, 1, 6.0)")
)


def test_glossy_scene_agrees_with_mitsuba(tmp_path):
    """The project's own small scene: a GGX conductor and a Blinn-Phong sphere (Mitsuba runs
    our Blinn-Phong through its Python BSDF wrapper) on a diffuse floor before
    a wall, lit by a rect light and a sphere light."""
    scene = stage(tmp_path, "glossy", GLOSSY_LOOKS, GLOSSY_BODY)
    assert set(scene.light_types) == {"rect", "sphere"}
    ours = render_path(scene, 16, 1024, max_depth=8)
    reference = render_reference(scene, 16, 16, 16384, integrator="path", max_depth=8).image
    assert rel_mse(ours, reference) < 1e-3


def test_invalid_depths_are_rejected():
    scene = load_stage(shared_file("usd/cornell-box.usda")).scene
    for depth in (0, -2):
        with pytest.raises(ValueError, match="max_depth"):
            PathIntegrator.from_scene(scene, None, max_depth=depth)


def test_common_random_numbers_pair_two_materials(tmp_path):
    """Two renders with one seed use the same random numbers at every path vertex. With
    direct light only (`max_depth = 2`), scaling the albedo of every Lambertian material by
    `k` scales what those surfaces reflect by `k` and leaves the rest alone, sample by
    sample: `b - e = k (a - e)` holds exactly between the renders with albedos `ρ` (a),
    `k ρ` (b) and 0 (e) of one seed, and fails for another seed. The swaps reuse the
    compiled kernel."""
    import dataclasses

    from renderer.scene import MaterialLayout

    scene = stage(tmp_path, "glossy", GLOSSY_LOOKS, GLOSSY_BODY)
    lambertian = {r.name: r.model for r in scene.materials if isinstance(r.model, Lambertian)}
    assert len(lambertian) == 2

    def scaled(k):
        return with_models(scene, {n: Lambertian(k * m.albedo) for n, m in lambertian.items()})

    variants = [scaled(1.0), scaled(0.9), scaled(0.0)]
    layout = MaterialLayout.of([[r.model for r in v.materials] for v in variants])
    options = RenderOptions(mode="path", width=12, height=12, spp=4, seed=3, max_depth=2)
    results = [render(dataclasses.replace(v, layout=layout), options) for v in variants]
    a, b, e = (r.image.astype(np.float64) for r in results)
    assert [r.compiles for r in results[1:]] == [0, 0]
    assert np.abs(a - e).max() > 0.05  # the Lambertian surfaces reflect something
    np.testing.assert_allclose(b - e, 0.9 * (a - e), rtol=1e-4, atol=1e-6)
    other = render(dataclasses.replace(variants[1], layout=layout),
                   dataclasses.replace(options, seed=4)).image
    assert not np.allclose(other - e, 0.9 * (a - e), rtol=1e-2, atol=1e-3)
