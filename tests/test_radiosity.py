"""Mode `radiosity`: the grid numbering, closed-form form factors against catalogue values,
the shooting solve against the linear solve, the form factors' cache, the image lookup, and
the image against mode `path`."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import shared_file
from scipy import ndimage

from brdf import Lambertian
from renderer import trace
from renderer.integrators.base import Rays
from renderer.integrators.radiosity import (
    FINE_FORM_FACTOR,
    FormFactorColumns,
    RadiosityIntegrator,
    default_max_edge,
    diffuse_albedo,
    diffuse_scene,
    direct_radiance,
    form_factor_matrix,
    kernels,
    light_polygons,
    make_patches,
    patch_count,
    shoot,
)
from renderer.integrators.radiosity.patches import _grid_template, cell_corners, sub_triangle
from renderer.lights import LightSet
from renderer.rendering import RenderOptions, render
from renderer.trace.camera import generate_rays
from renderer.usd import load_stage

HEADER = '''#usda 1.0
(
    defaultPrim = "World"
    metersPerUnit = 1
    upAxis = "Y"
)
'''


def load(tmp_path, body: str):
    path = tmp_path / "stage.usda"
    path.write_text(HEADER + f'def Xform "World"\n{{{body}\n}}\n')
    return load_stage(path).scene


def quad(name, points):
    return f'''
    def Mesh "{name}"
    {{
        int[] faceVertexCounts = [4]
        int[] faceVertexIndices = [0, 1, 2, 3]
        point3f[] points = {points}
    }}'''


@pytest.mark.parametrize("n", [1, 2, 5])
def test_grid_numbering_covers_each_sub_triangle_once(n):
    grid, tris = _grid_template(n)
    assert sorted(map(tuple, np.sort(tris, axis=1))) == sorted(set(map(tuple, np.sort(tris, axis=1))))
    assert tris.min() == 0 and tris.max() == len(grid) - 1 and len(tris) == n * n
    numbers = [sub_triangle(a, b, u, n) for a in range(n) for u in (0, 1)
               for b in range(n - a - u)]
    assert sorted(numbers) == list(range(n * n))
    # Every sub-triangle has the area 1 / n² of its side (no corner out of place).
    w = grid / n
    e1, e2 = w[tris[:, 1]] - w[tris[:, 0]], w[tris[:, 2]] - w[tris[:, 0]]
    np.testing.assert_allclose(np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]), 1 / n**2)
    lower = cell_corners(0, 0, 0)
    assert lower == ((0, 0), (1, 0), (0, 1))


def corner_rectangle_form_factor(a: float, b: float, c: float) -> float:
    """From a point to a parallel `a × b` rectangle at height `c` above one of its corners
    (Howell's catalogue, B-3)."""
    x, y = a / c, b / c
    return (x / np.sqrt(1 + x * x) * np.arctan(y / np.sqrt(1 + x * x))
            + y / np.sqrt(1 + y * y) * np.arctan(x / np.sqrt(1 + y * y))) / (2 * np.pi)


def rectangle_triangles(a, b, c):
    """The rectangle `[0, a] × [0, b]` at height `c`, facing down, as two triangles."""
    p = np.array([[0, 0, c], [a, 0, c], [a, b, c], [0, b, c]], float)
    return np.stack([p[[0, 2, 1]], p[[0, 3, 2]]])


def test_closed_form_from_a_point_to_a_rectangle():
    tri = rectangle_triangles(1.0, 2.0, 0.5)
    down = np.array([[0.0, 0.0, -1.0]] * 2)
    x, n = np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]])
    f = kernels.closed_forms(x, n, tri, down, 1e-9).sum()
    assert f == pytest.approx(corner_rectangle_form_factor(1.0, 2.0, 0.5), rel=1e-9)
    # Seen from above (behind the rectangle's front), or facing away: nothing.
    assert kernels.closed_forms(x + [0, 0, 1.0], n, tri, down, 1e-9).sum() == 0.0
    assert kernels.closed_forms(x, -n, tri, down, 1e-9).sum() == 0.0


def test_closed_form_clips_what_is_behind_the_point():
    """A rectangle standing on the tangent plane and reaching below it: only its upper part
    counts, so the factor is that of the upper rectangle alone."""
    def wall(z0, z1):  # the plane y = 1, x in [-1, 1], facing -y (towards the point)
        p = np.array([[-1, 1, z0], [1, 1, z0], [1, 1, z1], [-1, 1, z1]], float)
        return np.stack([p[[0, 1, 2]], p[[0, 2, 3]]])

    normal = np.array([[0.0, -1.0, 0.0]] * 2)
    x, n = np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]])
    full = kernels.closed_forms(x, n, wall(-0.7, 0.9), normal, 1e-9).sum()
    upper = kernels.closed_forms(x, n, wall(0.0, 0.9), normal, 1e-9).sum()
    assert upper > 0.05
    assert full == pytest.approx(upper, rel=1e-9)


def parallel_squares_form_factor(a: float, c: float) -> float:
    """Two coaxial parallel squares of side `a` at distance `c` (Howell's catalogue, C-11)."""
    x = y = a / c
    xx, yy = 1 + x * x, 1 + y * y
    return 2 / (np.pi * x * y) * (
        np.log(np.sqrt(xx * yy / (1 + x * x + y * y)))
        + x * np.sqrt(yy) * np.arctan(x / np.sqrt(yy))
        + y * np.sqrt(xx) * np.arctan(y / np.sqrt(xx))
        - x * np.arctan(x) - y * np.arctan(y)
    )


def test_form_factor_of_parallel_squares(tmp_path):
    """Nothing is in the way, so the only error is the midpoint rule over the receivers."""
    scene = load(tmp_path, quad("Bottom", "[(0, 0, 0), (0, 0, 1), (1, 0, 1), (1, 0, 0)]")
                 + quad("Top", "[(0, 1, 0), (1, 1, 0), (1, 1, 1), (0, 1, 1)]"))
    patches = make_patches(scene, 0.125)
    f = form_factor_matrix(FormFactorColumns(trace.build(scene.geometry), patches))
    bottom = patches.normal[:, 1] > 0
    area = patches.area.astype(np.float64)
    total = (area[bottom, None] * f[np.ix_(bottom, ~bottom)]).sum() / area[bottom].sum()
    assert total == pytest.approx(parallel_squares_form_factor(1.0, 1.0), rel=2e-3)
    # Reciprocity holds to the same order.
    swapped = (area[~bottom, None] * f[np.ix_(~bottom, bottom)]).sum() / area[~bottom].sum()
    assert swapped == pytest.approx(total, rel=2e-3)


@pytest.fixture(scope="module")
def closed_box(tmp_path_factory):
    scene = load(tmp_path_factory.mktemp("box"), '''
    def Cube "Box"
    {
        double size = 2
        uniform bool doubleSided = 1
    }''')
    return scene, trace.build(scene.geometry)


def test_form_factors_inside_a_closed_box_sum_to_one(closed_box):
    """The inner sides of a double-sided cube see nothing but each other (exactly: nothing
    is in the way, so the closed forms cover each hemisphere); the outer sides see nothing."""
    scene, tree = closed_box
    patches = make_patches(scene, 0.5)
    columns = FormFactorColumns(tree, patches, batch=40, fine=0.0)
    f = form_factor_matrix(columns)
    centre = patches.corners.mean(axis=1)
    inner = np.einsum("pk,pk->p", patches.normal, centre) < 0
    np.testing.assert_allclose(f[inner].sum(axis=1), 1.0, atol=2e-5)
    np.testing.assert_array_equal(f[~inner], 0.0)
    # One query per batch of new columns, each ray traced once: with `fine = 0`, the
    # `rays` rays of every pair with a nonzero closed form.
    assert columns.queries == -(-patches.count // 40)
    assert columns.rays_traced == np.count_nonzero(f) * columns.rays
    traced = columns.rays_traced
    columns(np.arange(10))  # kept: no query, no ray
    assert (columns.queries, columns.rays_traced) == (-(-patches.count // 40), traced)
    # The default rule: `rays` rays where the closed form is at least FINE_FORM_FACTOR / P,
    # one elsewhere; nothing is in the way, so the factors are the same.
    adaptive = FormFactorColumns(tree, patches, batch=40)
    np.testing.assert_array_equal(form_factor_matrix(adaptive), f)
    threshold, live = FINE_FORM_FACTOR / patches.count, np.count_nonzero(f)
    clearly = np.count_nonzero(f >= threshold * (1 + 1e-5))  # float32 f beside float64 rule
    maybe = np.count_nonzero(f >= threshold * (1 - 1e-5))
    assert 0 < clearly <= adaptive.fine_pairs <= maybe < live
    assert adaptive.rays_traced == (adaptive.fine_pairs * adaptive.rays
                                    + live - adaptive.fine_pairs)
    with pytest.raises(ValueError, match="must be a square .* got 3"):
        FormFactorColumns(tree, patches, rays=3)


@pytest.fixture(scope="module")
def cornell():
    scene = diffuse_scene(load_stage(shared_file("usd/cornell-box.usda")).scene)[0]
    return scene, trace.build(scene.geometry)


def test_shooting_converges_to_the_linear_solve(cornell):
    """Progressive refinement stops at its residual, and the solution is that of
    `(I - ρ F) L = Le` up to the light left unshot; `bounces = k` is `k` Jacobi steps."""
    scene, tree = cornell
    patches = make_patches(scene, 1.5)
    columns = FormFactorColumns(tree, patches, batch=16)
    f = form_factor_matrix(columns).astype(np.float64)
    rho, le = patches.reflectance.astype(np.float64), patches.emission.astype(np.float64)
    exact = np.stack([np.linalg.solve(np.eye(patches.count) - rho[:, c, None] * f, le[:, c])
                      for c in range(3)], axis=1)
    for tol in (1e-2, 1e-4):
        result = shoot(columns, tol=tol)
        assert result.residual <= tol < result.history[0]
        history = np.array(result.history)
        assert np.all(np.diff(history) <= 1e-12)
        area = patches.area.astype(np.float64)
        power_error = (area @ np.abs(result.radiance - exact).sum(axis=1)) / (area @ le.sum(axis=1))
        # What the unshot light would still add: at most ρ / (1 - ρ) ≤ 0.73 / 0.27 of it.
        assert power_error <= 2.7 * tol
        assert np.all(result.radiance <= exact + 1e-5)  # shooting only adds light
    zero = shoot(columns, bounces=0)
    np.testing.assert_array_equal(zero.radiance, patches.emission)
    two = shoot(columns, bounces=2)
    one_step = le + rho * (f @ le)
    np.testing.assert_allclose(two.radiance, le + rho * (f @ one_step), rtol=1e-5, atol=1e-7)


RECT_LIGHT = '''
    def RectLight "Light"
    {
        float inputs:height = 0.5
        float inputs:intensity = 12
        float inputs:width = 0.8
        float3 xformOp:rotateXYZ = (-90, 0, 0)
        double3 xformOp:translate = (0.2, 1, 0)
        uniform token[] xformOpOrder = ["xformOp:translate", "xformOp:rotateXYZ"]
    }'''


def test_rect_lights_shoot_as_light_polygons(tmp_path):
    """An unshaped rect light becomes light polygons of its radiance and area; what a floor
    receives of them (closed forms, nothing in the way) is what the first shot's light
    samples estimate, patch by patch within their noise, and in all within the midpoint
    rule's error (the receiving point is each patch's centroid)."""
    scene = load(tmp_path, quad("Floor", "[(-1, 0, 1), (1, 0, 1), (1, 0, -1), (-1, 0, -1)]")
                 + RECT_LIGHT)
    tree, lights = trace.build(scene.geometry), LightSet.from_scene(scene)
    patches = make_patches(scene, 0.25)
    polygons = light_polygons(scene, 0.3)
    assert polygons.kinds == ("rect",) and len(polygons.area) == 2 * 3 * 2
    assert polygons.area.sum() == pytest.approx(0.4, rel=1e-6)
    np.testing.assert_allclose(polygons.emission, 12.0)
    np.testing.assert_allclose(polygons.normal, [[0, -1, 0]] * len(polygons.area), atol=1e-6)
    columns = FormFactorColumns(tree, patches, lights=lights, polygons=polygons)
    shot = shoot(columns, bounces=1).radiance
    sampled = direct_radiance(tree, lights, patches, samples=1024)
    assert not np.any(direct_radiance(tree, lights, patches, shot=("rect",)))
    np.testing.assert_allclose(shot, sampled, rtol=0.03)
    area = patches.area
    assert area @ shot.sum(axis=1) == pytest.approx(area @ sampled.sum(axis=1), rel=5e-3)


def test_default_subdivision_keeps_to_the_patch_budget(cornell):
    scene, _ = cornell
    for budget in (200, 2048):
        edge = default_max_edge(scene, budget)
        assert patch_count(scene, edge) <= budget < patch_count(scene, edge / 1.02)
        assert patch_count(scene, edge) == make_patches(scene, edge).count


def test_sides_that_neither_reflect_nor_emit_have_no_patches(cornell):
    """A black material (a metal's Lambertian part) only blocks light: no patches."""
    scene, _ = cornell
    records = list(scene.materials)
    assert not np.any(records[0].emission)
    records[0] = dataclasses.replace(records[0], model=Lambertian(np.zeros(3, np.float32)))
    black = dataclasses.replace(scene, materials=tuple(records))
    g = scene.geometry
    sides = (1 + np.asarray(g.double_sided, int))[np.asarray(g.material) == 0].sum()
    assert sides > 0
    assert make_patches(black, 100.0).count == make_patches(scene, 100.0).count - sides
    assert patch_count(black, 100.0) == make_patches(black, 100.0).count


def test_diffuse_albedo_keeps_only_lambertian_lobes():
    scene = load_stage(shared_file("usd/cornell-box.usda")).scene
    albedo, dropped = diffuse_albedo(scene.materials[0].model)
    assert dropped
    np.testing.assert_allclose(albedo, (0.725, 0.71, 0.68), rtol=1e-6)


@pytest.mark.parametrize("shading", ["flat", "gouraud"])
def test_lookup_finds_the_surface_under_each_hit(cornell, shading):
    """Patch radiance = the patch's centroid, vertex radiance = the vertex position: flat
    shading returns the centroid of a patch that contains the hit point, Gouraud shading
    reproduces the (linear) position field exactly."""
    scene, tree = cornell
    patches = make_patches(scene, 0.7)
    centroid = patches.corners.mean(axis=1)
    integrator = RadiosityIntegrator.from_solution(scene, tree, patches, centroid,
                                                   shading=shading)
    if shading == "gouraud":
        integrator = dataclasses.replace(integrator,
                                         vertex_radiance=jnp.asarray(patches.vertex_position))
    o, d, tmin, tmax = generate_rays(scene.camera, 24, 24, jax.random.key(0))
    rays = Rays(o.reshape(-1, 3), d.reshape(-1, 3), tmin.reshape(-1), tmax.reshape(-1))
    out = integrator.li(rays, jax.random.key(1))
    hit = np.asarray(out.distance) > 0
    assert hit.mean() > 0.8
    point = np.asarray(rays.origins + out.distance[:, None] * rays.directions)[hit]
    value = np.asarray(out.radiance)[hit]
    if shading == "gouraud":
        np.testing.assert_allclose(value, point, atol=1e-4)
    else:
        radius = np.linalg.norm(patches.corners - centroid[:, None], axis=-1).max()
        assert np.linalg.norm(value - point, axis=-1).max() <= radius * (1 + 1e-4)


SIZE, BATCHES, SPP = 12, 4, 1024
MEAN_ERROR, PIXEL_ERROR, PIXEL_SHARE = 0.05, 0.12, 0.9


@pytest.fixture(scope="module")
def path_batches(cornell):
    """`BATCHES` independent path-traced images of the diffuse Cornell box (seeds apart)."""
    scene, tree = cornell
    return np.stack([render(scene, RenderOptions(mode="path", spp=SPP, seed=100 + b,
                                                 width=SIZE, height=SIZE), tree=tree).image
                     for b in range(BATCHES)])


@pytest.mark.parametrize("shading", ["gouraud", "flat"])
def test_radiosity_agrees_with_path_on_the_diffuse_cornell_box(cornell, path_batches, shading):
    """The stated agreement (docs/benchmarks.md) at the default patch budget: outside the
    light and the pixels next to it, the mean relative error of the luminance below
    `MEAN_ERROR`, and on `PIXEL_SHARE` of the pixels a relative error below `PIXEL_ERROR`
    plus three standard errors of the path tracer's pixel (from its independent batches).
    The radiosity image has no noise but its camera rays' sub-pixel coverage, so it takes
    the path tracer's samples in all."""
    scene, tree = cornell
    ours = render(scene, RenderOptions(mode="radiosity", spp=SPP * BATCHES, seed=3,
                                       width=SIZE, height=SIZE, shading=shading),
                  tree=tree).image
    luma = np.array([0.2126, 0.7152, 0.0722])
    lum, batches = ours @ luma, path_batches @ luma
    ref = batches.mean(axis=0)
    se = batches.std(axis=0, ddof=1) / np.sqrt(BATCHES)
    light = ndimage.binary_dilation(path_batches.mean(axis=0).max(axis=-1) > 1.0)
    mask = ~light & (ref > 0.01)
    assert mask.sum() > SIZE * SIZE // 2
    error = np.abs(lum - ref)[mask] / ref[mask]
    assert error.mean() < MEAN_ERROR, error.mean()
    within = np.abs(lum - ref)[mask] <= PIXEL_ERROR * ref[mask] + 3 * se[mask]
    assert within.mean() >= PIXEL_SHARE, within.mean()


def test_radiosity_reports_what_it_drops_and_is_compared_on_the_diffuse_scene(tmp_path,
                                                                              monkeypatch):
    """The Cornell box's materials have GGX lobes that radiosity drops: the render's
    `warnings` name them, the command prints them, and `--reference` renders the diffuse scene
    that radiosity solves (Mitsuba itself is replaced by a stand-in here)."""
    from renderer import workflow
    from renderer.reference.scene import ReferenceResult

    path = shared_file("usd/cornell-box.usda")
    scene = load_stage(path).scene
    options = RenderOptions(mode="radiosity", width=4, height=4, spp=1, patch_size=2.0,
                            form_factor_samples=1)
    result = render(scene, options)
    dropped = [w for w in result.warnings if "only the Lambertian lobes" in w]
    assert len(dropped) == 1, result.warnings
    for record in scene.materials:  # each UsdPreviewSurface has a GGX lobe
        assert record.name in dropped[0]
    assert render(scene, RenderOptions(mode="direct", width=4, height=4, spp=1)).warnings == ()

    seen = []

    def reference(ref_scene, width, height, spp, **kwargs):
        seen.append(ref_scene)
        return ReferenceResult(np.zeros((height, width, 3), np.float32), 0.0, ())

    import renderer.reference.scene as reference_scene  # the workflow imports it when asked

    monkeypatch.setattr(reference_scene, "render_reference", reference)
    report = workflow.render_file(path, options, tmp_path / "r.exr", preview=False,
                                  reference=True)
    assert f"warning: {dropped[0]}" in report.lines
    (ref_scene,) = seen
    assert all(type(m.model).__name__ == "Lambertian" and m.mitsuba is None
               for m in ref_scene.materials)
    np.testing.assert_allclose(np.asarray(ref_scene.materials[0].model.albedo),
                               diffuse_albedo(scene.materials[0].model)[0])


def test_shadow_rays_go_through_embree_where_it_runs(cornell, monkeypatch):
    """The Cornell box's 32 triangles get the all-triangles kernel for camera rays; the form
    factors' shadow rays take Embree instead, unless the engine is named."""
    from renderer.integrators.radiosity import visibility_engine
    from renderer.trace import embree

    scene, tree = cornell
    assert tree.backend == "all"
    expected = "embree" if embree.available() and jax.default_backend() == "cpu" else "all"
    assert visibility_engine(scene, tree).backend == expected
    monkeypatch.setenv("BRDF_TRACE_BACKEND", "all")
    assert visibility_engine(scene, tree) is tree
