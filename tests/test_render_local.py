"""Local illumination without Mitsuba: the OpenGL lighting model against hand-computed pixels
for each shading mode (attenuation and spot terms included), what distinguishes the shading
modes, the OpenGL mapping against the physically based mode, light sampling (pdfs,
emission, irradiance against analytic values), chunking, determinism, non-finite samples and
the image files.

Every render here is small (16 x 16 or 32 x 32); renders of one shape share one compiled
kernel through `renderer.rendering`'s per-process cache."""

from __future__ import annotations

import dataclasses
import math
import textwrap

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import ROOT, shared_file

from common.exr import NonFiniteError, read_exr, write_exr
from common.image import preview, write_png
from renderer import lights as L
from renderer import rendering as R
from renderer.integrators.base import AbstractIntegrator, PixelSamples
from renderer.integrators.opengl_mapping import gl_lights, gl_materials
from renderer.rendering import RenderOptions, band_camera, chunking, render
from renderer.trace.camera import generate_rays
from renderer.usd import load_stage

SIZE = 16

# A quad with bulging vertex normals under a point light whose OpenGL parameters are set by
# custom attributes, a coarse sphere beside it, a pinhole camera whose whole 16 x 16 image
# covers 0.2 mm of the quad around (0.1, -0.05, 0), off its axis (a film offset) so that the
# local and the infinite viewer differ there, and a wide camera on the sphere.
TINY = """\
#usda 1.0
(
    metersPerUnit = 1
    upAxis = "Y"
)

def Camera "pin"
{
    float focalLength = 50
    float horizontalAperture = 0.002
    float verticalAperture = 0.002
    float horizontalApertureOffset = 5
    float2 clippingRange = (0.1, 100)
    double3 xformOp:translate = (-0.4, -0.05, 5)
    uniform token[] xformOpOrder = ["xformOp:translate"]
}

def Camera "wide"
{
    float focalLength = 50
    float horizontalAperture = 20
    float verticalAperture = 20
    float2 clippingRange = (0.1, 100)
    double3 xformOp:translate = (2.5, 0, 6)
    uniform token[] xformOpOrder = ["xformOp:translate"]
}

def Material "Gl"
{
    token outputs:surface.connect = </Gl/Surface.outputs:surface>
    custom color3f opengl:ka = (0.1, 0.2, 0.3)
    custom color3f opengl:kd = (0.5, 0.4, 0.3)
    custom color3f opengl:ks = (0.3, 0.35, 0.4)
    custom float opengl:shininess = 20
    custom color3f opengl:emission = (0.01, 0.02, 0.03)

    def Shader "Surface"
    {
        uniform token info:id = "UsdPreviewSurface"
        token outputs:surface
    }
}

def Mesh "Quad" (
    prepend apiSchemas = ["MaterialBindingAPI"]
)
{
    int[] faceVertexCounts = [4]
    int[] faceVertexIndices = [0, 1, 2, 3]
    point3f[] points = [(-1, -1, 0), (1, -1, 0), (1, 1, 0), (-1, 1, 0)]
    normal3f[] normals = [(-0.3, -0.3, 1), (0.3, -0.3, 1), (0.3, 0.3, 1), (-0.3, 0.3, 1)] (
        interpolation = "vertex"
    )
    uniform token subdivisionScheme = "none"
    rel material:binding = </Gl>
}

def Sphere "Ball" (
    prepend apiSchemas = ["MaterialBindingAPI"]
)
{
    double radius = 1
    double3 xformOp:translate = (2.5, 0, -1)
    uniform token[] xformOpOrder = ["xformOp:translate"]
    rel material:binding = </Gl>
}

def SphereLight "Lamp"
{
    float inputs:intensity = 10
    bool treatAsPoint = 1
    custom color3f opengl:ambient = (0.05, 0.04, 0.03)
    custom color3f opengl:diffuse = (0.8, 0.7, 0.6)
    custom color3f opengl:specular = (0.5, 0.6, 0.7)
    custom float3 opengl:attenuation = (0.5, 0.2, 0.1)
    custom float opengl:spotExponent = 3
    custom float opengl:spotCutoff = 60
    double3 xformOp:translate = (0.3, 0.4, 2)
    uniform token[] xformOpOrder = ["xformOp:translate"]
}
"""

# A Lambertian quad under a point and a distant light, mapped without custom attributes.
PHYSICAL = """\
#usda 1.0
(
    metersPerUnit = 1
    upAxis = "Y"
)

def Camera "cam"
{
    float focalLength = 50
    float horizontalAperture = 30
    float verticalAperture = 30
    float2 clippingRange = (0.1, 100)
    double3 xformOp:translate = (0, 0, 4)
    uniform token[] xformOpOrder = ["xformOp:translate"]
}

def Material "Matte"
{
    token outputs:surface.connect = </Matte/Surface.outputs:surface>

    def Shader "Surface"
    {
        uniform token info:id = "UsdPreviewSurface"
        color3f inputs:diffuseColor = (0.6, 0.5, 0.4)
        float inputs:ior = 1
        token outputs:surface
    }
}

def Mesh "Quad" (
    prepend apiSchemas = ["MaterialBindingAPI"]
)
{
    int[] faceVertexCounts = [4]
    int[] faceVertexIndices = [0, 1, 2, 3]
    point3f[] points = [(-1, -1, 0), (1, -1, 0), (1, 1, 0), (-1, 1, 0)]
    uniform token subdivisionScheme = "none"
    rel material:binding = </Matte>
}

def SphereLight "Bulb"
{
    float inputs:intensity = 12
    bool treatAsPoint = 1
    double3 xformOp:translate = (0.4, -0.3, 1.5)
    uniform token[] xformOpOrder = ["xformOp:translate"]
}

def DistantLight "Sun"
{
    float inputs:intensity = 0.7
    float inputs:angle = 0
    double3 xformOp:rotateXYZ = (30, 20, 0)
    uniform token[] xformOpOrder = ["xformOp:rotateXYZ"]
}
"""


def _write(tmp_path_factory, name, text):
    path = tmp_path_factory.mktemp("scenes") / name
    path.write_text(textwrap.dedent(text))
    return path


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return _write(tmp_path_factory, "tiny.usda", TINY)


@pytest.fixture(scope="module")
def physical(tmp_path_factory):
    return load_stage(_write(tmp_path_factory, "physical.usda", PHYSICAL)).scene


def _gl(**kw):
    return RenderOptions(mode="opengl", width=SIZE, height=SIZE, spp=1, **kw)


# ---------------------------------------------------------------------------------------
# The OpenGL model against a hand computation
# ---------------------------------------------------------------------------------------

KA, KD, KS = np.array([0.1, 0.2, 0.3]), np.array([0.5, 0.4, 0.3]), np.array([0.3, 0.35, 0.4])
EMISSION, SHININESS = np.array([0.01, 0.02, 0.03]), 20.0
LA, LD, LS = np.array([0.05, 0.04, 0.03]), np.array([0.8, 0.7, 0.6]), np.array([0.5, 0.6, 0.7])
LAMP, EYE = np.array([0.3, 0.4, 2.0]), np.array([-0.4, -0.05, 5.0])


def gl_by_hand(p, n, v, *, half_vector=False):
    """The seed lecture's formula, written out for the lamp of `TINY` (spot axis -Z,
    cutoff 60°, exponent 3, attenuation (0.5, 0.2, 0.1)), no global ambient."""
    n = n / np.linalg.norm(n)
    to_light = LAMP - p
    d = np.linalg.norm(to_light)
    l = to_light / d
    attenuation = 1.0 / (0.5 + 0.2 * d + 0.1 * d * d)
    cos_spot = float(-l @ np.array([0.0, 0.0, -1.0]))
    assert cos_spot >= math.cos(math.radians(60))
    spot = cos_spot**3
    n_dot_l = float(n @ l)
    if half_vector:
        h = (l + v) / np.linalg.norm(l + v)
        s = max(float(n @ h), 0.0)
    else:
        r = 2 * n_dot_l * n - l
        s = max(float(r @ v), 0.0)
    spec = s**SHININESS if n_dot_l > 0 else 0.0
    return EMISSION + attenuation * spot * (KA * LA + KD * LD * max(n_dot_l, 0.0) + KS * LS * spec)


def _pin_hit(scene):
    """The quad point seen by the pinhole camera, its triangle's corners, corner normals and
    barycentric weights."""
    x = np.array([0.1, -0.05, 0.0])
    v = np.asarray(scene.geometry.vertices, np.float64)
    normals = np.asarray(scene.geometry.normals, np.float64)
    quad = scene.prim_names.index("/Quad")
    for t in np.flatnonzero(np.asarray(scene.geometry.prim) == quad):
        a, b, c = v[t]
        m = np.stack([b - a, c - a], axis=1)[:2]
        u, w = np.linalg.solve(m, (x - a)[:2])
        if u >= 0 and w >= 0 and u + w <= 1:
            return x, v[t], normals[t], np.array([1 - u - w, u, w])
    raise AssertionError("the pinhole ray misses the quad")


def _unit(v):
    return v / np.linalg.norm(v)


@pytest.fixture(scope="module")
def tiny_scene(tiny):
    return load_stage(tiny, camera="/pin", sphere_level=1).scene


@pytest.mark.parametrize("shading", ["flat", "gouraud", "phong"])
def test_opengl_pixel_matches_the_hand_computation(tiny_scene, shading):
    x, corners, normals, bary = _pin_hit(tiny_scene)
    if shading == "phong":
        expected = gl_by_hand(x, bary @ normals, _unit(EYE - x))
    elif shading == "flat":
        centroid = corners.mean(axis=0)
        face = np.cross(corners[1] - corners[0], corners[2] - corners[0])
        expected = gl_by_hand(centroid, face, _unit(EYE - centroid))
    else:
        expected = sum(b * gl_by_hand(c, n, _unit(EYE - c))
                       for b, c, n in zip(bary, corners, normals, strict=True))
    image = render(tiny_scene, _gl(shading=shading)).image
    # The image spans 0.2 mm of the quad: nearly constant, and its mean is the centre's value.
    np.testing.assert_allclose(image.reshape(-1, 3), np.broadcast_to(expected, (SIZE**2, 3)),
                               rtol=1e-3)
    np.testing.assert_allclose(image.mean(axis=(0, 1)), expected, rtol=2e-5)


def test_opengl_infinite_viewer_and_half_vector(tiny_scene):
    x, _, normals, bary = _pin_hit(tiny_scene)
    n = bary @ normals
    backward = np.array([0.0, 0.0, 1.0])  # the camera's local +Z in the world
    cases = {
        _gl(viewer="infinite"): gl_by_hand(x, n, backward),
        _gl(half_vector=True): gl_by_hand(x, n, _unit(EYE - x), half_vector=True),
    }
    local = gl_by_hand(x, n, _unit(EYE - x))
    for options, expected in cases.items():
        assert np.abs(expected - local).max() > 1e-3  # each option changes this pixel
        image = render(tiny_scene, options).image
        np.testing.assert_allclose(image.mean(axis=(0, 1)), expected, rtol=2e-5)


def test_opengl_attenuation_and_spot_come_from_the_light_attributes(tiny_scene):
    gl = gl_lights(tiny_scene)
    np.testing.assert_allclose(np.asarray(gl.attenuation), [[0.5, 0.2, 0.1]], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(gl.spot_cutoff), [math.radians(60)], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(gl.spot_exponent), [3.0])
    np.testing.assert_allclose(np.asarray(gl.spot_direction), [[0, 0, -1]], atol=1e-6)
    np.testing.assert_allclose(np.asarray(gl.diffuse), [LD], rtol=1e-6)
    mat = gl_materials(tiny_scene, half_vector=False)
    np.testing.assert_allclose(np.asarray(mat.ks)[0], KS, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(mat.shininess)[0], SHININESS)


def test_shading_modes_differ_where_they_should(tiny):
    """On the coarse sphere: flat shading is one colour per triangle (at one sample per pixel
    an image has at most as many colours as the sphere has triangles), Gouraud and Phong
    vary across triangles; Phong keeps the highlight that Gouraud smears between vertices."""
    scene = load_stage(tiny, camera="/wide", sphere_level=1).scene
    images = {s: render(scene, _gl(shading=s)).image for s in ("flat", "gouraud", "phong")}
    lit = images["phong"].sum(-1) > 0.05
    assert lit.sum() > 40
    colours = {s: len(np.unique(np.round(img[lit], 5), axis=0)) for s, img in images.items()}
    triangles = int(np.sum(np.asarray(scene.geometry.prim) == scene.prim_names.index("/Ball")))
    assert colours["flat"] <= triangles < lit.sum()
    assert colours["gouraud"] > 0.9 * lit.sum() and colours["phong"] > 0.9 * lit.sum()
    for a, b in (("flat", "gouraud"), ("flat", "phong"), ("gouraud", "phong")):
        assert np.abs(images[a] - images[b])[lit].mean() > 1e-3, (a, b)
    assert images["phong"].max() > 1.05 * images["gouraud"].max()


def test_opengl_mapping_equals_direct_lighting_on_lambertian_surfaces(physical):
    """The documented mapping (`Ld = I / π`, inverse-square attenuation, `Ld = E / π` for a
    distant light, `kd = ρ`) makes the OpenGL mode the physically based one for Lambertian
    surfaces; same seed, same camera rays, so the images agree to rounding."""
    gl = render(physical, _gl(shading="phong")).image
    direct = render(physical, RenderOptions(mode="direct", width=SIZE, height=SIZE, spp=1)).image
    assert gl.mean() > 0.01
    np.testing.assert_allclose(gl, direct, rtol=2e-4, atol=1e-6)


# ---------------------------------------------------------------------------------------
# Lights
# ---------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def every_light():
    """The project's scene with every UsdLux light type."""
    scene = load_stage(ROOT / "scenes" / "light-types.usda").scene
    return scene, L.LightSet.from_scene(scene)


@eqx.filter_jit
def _sample_and_hit(lights, kind, p, u):
    """A light sample, the emitter hit along it, what that hit emits and its `hit_pdf`."""
    s = L.sample(lights, kind, p, u)
    hit = L.intersect(lights, p, s.wi, 1e-4, s.distance * (1 + 1e-3))
    return s, hit, L.emitted(lights, hit, s.wi), L.hit_pdf(lights, hit, p)


@pytest.mark.parametrize("kind", ["sphere", "rect", "disk", "cylinder"])
def test_emitter_hits_reproduce_the_light_samples(every_light, kind):
    """A ray along a light sample hits that emitter at the sample's distance, sees the
    sample's radiance, and `hit_pdf` is the sample's pdf (what MIS will need)."""
    scene, lights = every_light
    n = 4096
    p = jnp.broadcast_to(jnp.asarray([0.1, 0.05, 0.2]), (n, 3))
    u = jax.random.uniform(jax.random.PRNGKey(3), (n, 3))
    s, hit, emitted, pdf = _sample_and_hit(lights, kind, p, u)
    lit = np.asarray(s.pdf > 0)
    assert lit.mean() > 0.3
    code = L.SHAPE_KINDS.index(kind)
    first = np.asarray(hit.kind) == code
    assert first[lit].mean() > 0.95  # another emitter in front only rarely
    # not near edge-on, where the pdf's 1/cos amplifies the intersection's rounding
    facing = np.abs(np.asarray(jnp.sum(hit.normal * s.wi, -1))) > 0.1
    keep = lit & first & facing & (np.abs(np.asarray(hit.t - s.distance)) < 1e-3)
    assert keep.mean() > 0.25
    np.testing.assert_allclose(np.asarray(emitted)[keep], np.asarray(s.radiance)[keep],
                               rtol=1e-4)
    np.testing.assert_allclose(np.asarray(pdf)[keep], np.asarray(s.pdf)[keep], rtol=2e-3)


def test_environment_and_mesh_pdfs_reproduce_the_samples(every_light):
    scene, lights = every_light
    n = 2048
    p = jnp.zeros((n, 3))
    u = jax.random.uniform(jax.random.PRNGKey(4), (n, 3))
    dome = L.sample(lights, "dome", p, u)
    np.testing.assert_allclose(np.asarray(L.environment_pdf(lights, "dome", dome.wi)),
                               np.asarray(dome.pdf), rtol=1e-6)
    normal = jnp.broadcast_to(jnp.asarray([0.6, 0.8, 0.0]), (n, 3))
    cosine = L.sample(lights, "dome", p, u, normal)
    assert float(jnp.min(jnp.sum(cosine.wi * normal, -1))) >= 0
    np.testing.assert_allclose(np.asarray(L.environment_pdf(lights, "dome", cosine.wi, normal)),
                               np.asarray(cosine.pdf), rtol=1e-5)
    sky = np.asarray(L.environment(lights, dome.wi))
    sun = np.asarray(L.environment(lights, L.sample(lights, "distant", p, u).wi))
    assert np.all(sun > sky)  # the sun's cone adds to the sky inside it
    np.testing.assert_allclose(np.asarray(L.environment_pdf(lights, "distant", dome.wi)), 0.0)


def test_mesh_light_pdf():
    """`mesh_pdf` of a point sampled on the Cornell box's light is the sample's pdf (the two
    light triangles are coplanar with equal areas, so either one's pdf is the point's), and 0
    on a triangle that does not emit."""
    cornell = load_stage(shared_file("usd/cornell-box.usda")).scene
    lights = L.LightSet.from_scene(cornell)
    n = 1024
    p = jnp.broadcast_to(jnp.asarray([2.7, 1.0, 2.8]), (n, 3))
    s = L.sample(lights, "mesh", p, jax.random.uniform(jax.random.PRNGKey(5), (n, 3)))
    point = p + s.distance[:, None] * s.wi
    for t in np.asarray(cornell.lights.mesh.triangle):
        np.testing.assert_allclose(np.asarray(L.mesh_pdf(lights, jnp.asarray(t), p, point)),
                                   np.asarray(s.pdf), rtol=1e-4)
    assert float(L.mesh_pdf(lights, jnp.asarray(0), p[:1], point[:1])[0]) == 0.0


def _clip_above_horizon(vertices):
    """The part `y >= 0` of a convex polygon (Sutherland-Hodgman against one plane)."""
    out = []
    for a, b in zip(vertices, np.roll(vertices, -1, axis=0), strict=True):
        if a[1] >= 0:
            out.append(a)
        if (a[1] >= 0) != (b[1] >= 0):
            out.append(a + (b - a) * (a[1] / (a[1] - b[1])))
    return np.array(out)


def _polygon_irradiance(vertices, radiance):
    """Lambert's formula: irradiance at the origin (normal +Y) from a polygon of constant
    radiance, `E = L/2 Σ Θ_i (n · (v_i × v_{i+1}) / |…|)`, over its part above the horizon."""
    v = _clip_above_horizon(vertices)
    v = v / np.linalg.norm(v, axis=1, keepdims=True)
    w = np.roll(v, -1, axis=0)
    c = np.cross(v, w)
    theta = np.arccos(np.clip(np.sum(v * w, axis=1), -1, 1))
    return abs(radiance * 0.5 * np.sum(theta * c[:, 1] / np.linalg.norm(c, axis=1)))


def analytic_irradiance(scene) -> float:
    """Irradiance at the floor centre (origin, normal +Y) of a luxtest scene's single light
    (first channel), with no occluder in between (true of these stages)."""
    lights = scene.lights
    kind = scene.light_types[0]
    t = getattr(lights, kind)
    if kind == "sphere":
        c = np.asarray(t.center[0], np.float64)
        d = np.linalg.norm(c)
        return math.pi * float(t.radiance[0, 0]) * (float(t.radius[0]) / d) ** 2 * c[1] / d
    if kind == "distant":
        return float(t.irradiance[0, 0]) * float(t.direction[0, 1])
    c, hu, hv = (np.asarray(x[0], np.float64) for x in (t.center, t.half_u, t.half_v))
    if kind == "rect":
        corners = np.array([c + hu + hv, c - hu + hv, c - hu - hv, c + hu - hv])
    else:  # the disk as the limit of a 4096-gon (relative error ~1e-6)
        phi = np.linspace(0, 2 * np.pi, 4096, endpoint=False)
        corners = c + np.cos(phi)[:, None] * hu + np.sin(phi)[:, None] * hv
    return _polygon_irradiance(corners, float(t.radiance[0, 0]))


IRRADIANCE_CASES = [("sphere", 1), ("sphere", 8), ("rect", 1), ("rect", 4), ("rect", 10),
                    ("disk", 1), ("disk", 3), ("distant", 1), ("distant", 15)]  # rect 4 dips
# below the floor's horizon
LUXTEST_SIZE, LUXTEST_SPP = 32, 64


def look_at(camera, eye, target, *, zoom: float = 1.0):
    """`camera` moved to `eye`, looking at `target` (world +Y up), its film window scaled by
    `1 / zoom`."""
    eye, target = np.asarray(eye, np.float64), np.asarray(target, np.float64)
    back = (eye - target) / np.linalg.norm(eye - target)
    right = np.cross([0.0, 1.0, 0.0], back)
    right /= np.linalg.norm(right)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = right, np.cross(back, right), back, eye
    return eqx.tree_at(lambda c: (c.to_world, c.aperture), camera,
                       (jnp.asarray(m, jnp.float32), camera.aperture / zoom))


def floor_camera(camera):
    """A pinhole camera at (2, 0.3, 2), below and beside the luxtest lights, looking at the
    floor centre with a window of about 1 mm there."""
    return look_at(camera, [2.0, 0.3, 2.0], [0.0, 0.0, 0.0], zoom=1e4)


@pytest.mark.parametrize("name,frame", IRRADIANCE_CASES)
def test_floor_centre_irradiance_matches_the_analytic_value(name, frame):
    """`direct` mode with shadows, through a pinhole camera whose whole image is 1 mm of the
    Lambertian floor at its centre: the radiance there is `ρ E / π` (`ρ` from the albedo
    AOV, exact for a Lambertian). The issue asks for 1 %; 0.3 % is asserted (the estimate's
    noise is below 0.1 %), which also catches shadow rays that clip their own emitter."""
    scene = load_stage(shared_file(f"usd/luxtest-{name}.usda"), time=frame).scene
    scene = dataclasses.replace(scene, camera=floor_camera(scene.camera))
    options = RenderOptions(mode="direct", shadows=True, width=LUXTEST_SIZE,
                            height=LUXTEST_SIZE, spp=4 * LUXTEST_SPP,
                            chunk_samples=LUXTEST_SIZE**2 * LUXTEST_SPP)
    result = render(scene, options)
    albedo = float(result.aovs["albedo"][..., 0].mean())
    assert albedo > 0.1
    measured = math.pi * float(result.image[..., 0].mean()) / albedo
    expected = analytic_irradiance(scene)
    assert measured == pytest.approx(expected, rel=3e-3), (name, frame, measured, expected)


# ---------------------------------------------------------------------------------------
# Chunks, determinism, non-finite samples
# ---------------------------------------------------------------------------------------


def test_band_cameras_give_the_rows_of_the_full_image(physical):
    w, h = 12, 10
    full = generate_rays(physical.camera, w, h, jitter=False)[1]
    for first, rows in ((0, 4), (4, 4), (8, 4)):
        band = generate_rays(band_camera(physical.camera, w, h, first, rows), w, rows,
                             jitter=False)[1]
        valid = min(rows, h - first)
        np.testing.assert_allclose(band[:valid], full[first : first + valid], atol=2e-6)


def test_chunking_bounds_the_samples():
    assert chunking(16, 16, 64, 1 << 18) == (16, 64)
    assert chunking(16, 16, 100, 16 * 16 * 30) == (16, 25)
    assert chunking(512, 512, 4, 1 << 16) == (128, 1)


def test_renders_are_deterministic_for_a_seed(physical):
    options = RenderOptions(mode="direct", width=SIZE, height=SIZE, spp=1)
    a, b = render(physical, options).image, render(physical, options).image
    c = render(physical, dataclasses.replace(options, seed=1)).image
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 0


class _SometimesNaN(AbstractIntegrator):
    def li(self, rays, key):
        bad = jnp.arange(rays.origins.shape[0]) % 7 == 0
        radiance = jnp.where(bad[:, None], jnp.nan, 1.0) * jnp.ones_like(rays.origins)
        zeros = jnp.zeros_like(rays.origins)
        return PixelSamples(radiance, jnp.zeros(bad.shape), zeros, zeros)


def test_non_finite_samples_are_dropped_and_counted(physical, monkeypatch):
    monkeypatch.setitem(R.MODES, "nan", lambda *a: _SometimesNaN())
    result = render(physical, RenderOptions(mode="nan", width=7, height=3, spp=2))
    assert result.nonfinite == 6
    assert np.isfinite(result.image).all()
    assert "6 non-finite samples dropped" in result.summary(physical)


# ---------------------------------------------------------------------------------------
# Image files
# ---------------------------------------------------------------------------------------


def test_exr_round_trip_with_aovs(tmp_path):
    rng = np.random.default_rng(0)
    image = rng.uniform(0, 5, (6, 8, 3)).astype(np.float32)
    aovs = {"depth": rng.uniform(0, 9, (6, 8)).astype(np.float32),
            "normal": rng.normal(size=(6, 8, 3)).astype(np.float32),
            "albedo": rng.uniform(0, 1, (6, 8, 3)).astype(np.float32)}
    write_exr(tmp_path / "a.exr", image, aovs, {"mode": "direct"})
    back, back_aovs, _ = read_exr(tmp_path / "a.exr")
    np.testing.assert_array_equal(back, image)
    for name, value in aovs.items():
        np.testing.assert_array_equal(back_aovs[name], value)


def test_writers_refuse_non_finite_values_and_leave_nothing(tmp_path):
    image = np.ones((4, 4, 3), np.float32)
    image[2, 3, 1] = np.nan
    for writer, name in ((write_exr, "a.exr"), (write_png, "a.png")):
        with pytest.raises(NonFiniteError, match=r"1 non-finite values .*\(2, 3\)"):
            writer(tmp_path / name, image)
    with pytest.raises(NonFiniteError, match="depth"):
        write_exr(tmp_path / "b.exr", np.ones((4, 4, 3)), {"depth": np.full((4, 4), np.inf)})
    assert list(tmp_path.iterdir()) == []


def test_png_preview_is_srgb_with_exposure(tmp_path):
    image = np.array([[[0.0, 0.0031308, 0.18], [0.5, 1.0, 4.0]]], np.float32)
    pixels = preview(image)
    assert pixels[0, 0].tolist() == [0, 10, 118]  # 12.92 · 0.0031308 · 255, sRGB(0.18)
    assert pixels[0, 1].tolist() == [188, 255, 255]
    assert preview(image, exposure=1.0)[0, 0, 2] == preview(image * 2)[0, 0, 2]
    write_png(tmp_path / "p.png", image)
    assert (tmp_path / "p.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
