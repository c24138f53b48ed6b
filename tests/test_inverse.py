"""Inverse rendering (`renderer.inverse`): derivatives of renders in the material parameters
against central differences under common random numbers, parameter recovery from a target
rendered by the project and from Mitsuba's render (through the command), targets and masks,
and clear errors on bad input.

Everything runs on `scenes/sphere-trio.usda` (a diffuse floor, a diffuse sphere and two
rough-conductor spheres under a rect light and a dome) at tiny sizes, few samples per pixel
and fixed seeds; the compiled objectives and solves are shared through module fixtures and
the solve module's own cache, so each configuration compiles once.
"""

from __future__ import annotations

import json

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import ROOT, digests, plain_output, says
from PIL import Image
from typer.testing import CliRunner

from brdf import get_model
from common.image import srgb_decode
from fitting.result import load_results
from renderer import trace
from renderer.cli import app
from renderer.inverse import ImageFitOptions, Target, fit_image, read_target
from renderer.inverse.problem import ImageObjective, Unknowns, image_losses, with_unknowns
from renderer.inverse.targets import check_target, material_mask, read_mask
from renderer.rendering import render, sample_sums
from renderer.usd import load_stage

SCENE = ROOT / "scenes" / "sphere-trio.usda"
FLOOR, CLAY = "/World/Looks/Floor", "/World/Looks/Clay"
GOLD, ALUMINIUM = "/World/Looks/Gold", "/World/Looks/Aluminium"
SIZE = 16


@pytest.fixture(scope="module")
def scene():
    return load_stage(SCENE).scene


@pytest.fixture(scope="module")
def tree(scene):
    return jax.block_until_ready(trace.build(scene.geometry))


def _target(scene, tree, unknowns, params, options, *, spp, seed):
    """A target rendered by the project with `params` (natural values per material)."""
    y = jnp.asarray(unknowns.initial(params))
    truth = with_unknowns(scene, unknowns, unknowns.models(y))
    image = render(truth, options.render(SIZE, SIZE, spp=spp, seed=seed,
                                         chunk_samples=1 << 18), tree=tree).image
    return Target(image, np.ones((SIZE, SIZE), bool), f"project render, seed {seed}")


# -------------------------------------------------------------------------------------------
# derivatives
# -------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def path_objective(scene, tree):
    """Mode `path` to depth 4 (below the roulette's depth, as the fits render by default:
    with roulette, the fixed-seed estimate divides by a survival probability that moves with
    the parameters, whose derivative the detached estimator leaves out, unbiased only in
    expectation); the objective's functions compiled once."""
    unknowns = Unknowns.of(scene, [CLAY, GOLD], ["lambert", "ggx-conductor"])
    options = ImageFitOptions(mode="path", spp=4, max_depth=4)
    ro = options.render(SIZE, SIZE, spp=4, seed=3, chunk_samples=1 << 20)
    assert ro.rr_depth > 4
    y0 = unknowns.initial({GOLD: {"alpha": 0.15}})
    problem = ImageObjective.build(scene, unknowns, np.zeros((SIZE, SIZE, 3)),
                                   np.ones((SIZE, SIZE)), options=ro, loss="l2", y0=y0, tree=tree)
    band = jax.tree.map(lambda a: a[0], problem.bands)
    assert len(problem.bands.index) == 1
    both = jax.jit(lambda y, p, t: jax.jvp(
        lambda z: problem.band_image(problem.dyn, z, p, band), (y,), (t,)))  # one compile

    def image(y, p):
        return both(y, p, jnp.zeros_like(y))[0]

    def tangent(y, p, t):
        return both(y, p, t)[1]

    return unknowns, problem, y0, image, tangent


@pytest.mark.parametrize("parameter", ["albedo[0]", "alpha"])
def test_derivative_matches_central_differences(path_objective, parameter):
    """With the proposal held (common random numbers, no ray moves), the forward-mode
    derivative is that of the rendered image: central differences agree pixel by pixel (up
    to float32 round-off in the differences)."""
    unknowns, _, y0, image, tangent = path_objective
    index = (unknowns.blocks()[0].start + 0 if parameter == "albedo[0]"
             else unknowns.blocks()[1].start)
    e = np.zeros_like(y0)
    e[index] = 1.0
    h = 2e-3
    y, t = jnp.asarray(y0), jnp.asarray(e)
    derivative = np.asarray(tangent(y, y, t))
    central = (np.asarray(image(y + h * t, y)) - np.asarray(image(y - h * t, y))) / (2 * h)
    scale = np.abs(derivative).max()
    assert scale > 0
    close = np.abs(derivative - central) <= 2e-3 * scale + 1e-3 * np.abs(derivative)
    assert close.mean() >= 0.99, (parameter, close.mean())
    np.testing.assert_allclose(central.sum(), derivative.sum(), rtol=1e-3)


def test_detached_sampling_equals_the_held_proposal(path_objective):
    """The plain integrators' derivative (sampling from the current parameters, detached:
    directions, densities, MIS weights and the roulette's probability carry none) is the
    held-proposal derivative at the proposal itself: every tangent pixel equal."""
    unknowns, problem, y0, _, tangent = path_objective
    band = jax.tree.map(lambda a: a[0], problem.bands)

    def without_proposal(y):
        integrator = problem.integrator_at(problem.dyn, y, y)
        integrator = eqx.tree_at(lambda i: i.materials.proposal, integrator, None)
        total = 0.0
        for key in band.keys:
            total = total + sample_sums(integrator, band.camera, key, problem.width,
                                        problem.rows, problem.samples)[0]
        return (total / problem.spp).reshape(-1, 3)

    detached_tangent = jax.jit(lambda y, t: jax.jvp(without_proposal, (y,), (t,))[1])
    y = jnp.asarray(y0)
    for index in (unknowns.blocks()[0].start, unknowns.blocks()[1].start):
        t = jnp.zeros_like(y).at[index].set(1.0)
        held = np.asarray(tangent(y, y, t))
        detached = np.asarray(detached_tangent(y, t))
        assert np.abs(held).max() > 0
        np.testing.assert_allclose(detached, held, rtol=1e-5, atol=1e-6 * np.abs(held).max())


# -------------------------------------------------------------------------------------------
# recovery
# -------------------------------------------------------------------------------------------

TRUTH = {CLAY: {"albedo": [0.55, 0.35, 0.2]}, ALUMINIUM: {"alpha": 0.25}}


@pytest.fixture(scope="module")
def recovered(scene, tree):
    """Clay (lambert) and Aluminium (ggx-conductor) fitted in mode direct+shadows, 8 spp, to
    the project's own render of known parameters at 64 spp and another seed, from the models'
    defaults."""
    options = ImageFitOptions(mode="direct+shadows", spp=8, seed=1, rounds=2, check_spp=16,
                              check_batches=3)
    unknowns = Unknowns.of(scene, [CLAY, ALUMINIUM], ["lambert", "ggx-conductor"])
    aluminium = get_model("ggx-conductor")
    truth = {CLAY: TRUTH[CLAY], ALUMINIUM: {**aluminium.defaults(), **TRUTH[ALUMINIUM],
                                            "reflectivity": [0.91, 0.92, 0.92]}}
    target = _target(scene, tree, unknowns, truth, options, spp=64, seed=99)
    fit = fit_image(scene, target, [CLAY, ALUMINIUM], ["lambert", "ggx-conductor"],
                    options=options, tree=tree)
    return fit, truth, target


def test_fit_recovers_the_parameters_of_a_project_render(recovered):
    """The parameters the image determines come back within a few of their standard
    deviations (and an absolute floor for the target's own noise, which the standard
    deviation from the residuals does not see: the target is one noisy render)."""
    fit, truth, _ = recovered
    clay = fit.results[CLAY]
    assert clay.converged and clay.status == "successful"
    for got, want, sigma in zip(clay.params["albedo"], truth[CLAY]["albedo"],
                                clay.uncertainty["albedo"], strict=True):
        assert abs(got - want) <= max(4 * sigma, 0.02), clay.summary()
    metal = fit.results[ALUMINIUM]
    alpha, sigma = metal.params["alpha"], metal.uncertainty["alpha"]
    assert abs(alpha - truth[ALUMINIUM]["alpha"]) <= max(4 * sigma, 0.03), metal.summary()
    assert metal.time_compile == clay.time_compile and metal.batch_size == 2


def test_fit_check_at_fresh_seeds_bounds_the_error(recovered):
    """The fitted scene rendered at fresh seeds is close to the target: the upper bound of
    the relative RMS error is small, the lower bound below the point estimate."""
    fit, _, target = recovered
    error = fit.check.error
    assert error.lower <= error.value <= error.upper < 0.15, error
    assert fit.check.image.shape == target.image.shape
    assert fit.image.shape == target.image.shape and np.all(np.isfinite(fit.image))


def test_start_far_from_truth_is_worse_than_the_fit(scene, tree, recovered):
    """The objective the solve minimised: the start (the models' defaults) has a larger
    loss against the target than the fit."""
    fit, _, target = recovered
    options = ImageFitOptions(mode="direct+shadows", spp=8, seed=1)
    unknowns = fit.unknowns
    start = with_unknowns(scene, unknowns, unknowns.models(jnp.asarray(unknowns.initial())))
    image = render(start, options.render(SIZE, SIZE, spp=8, seed=1, chunk_samples=1 << 18),
                   tree=tree).image
    start_rel = image_losses(image, target.image, np.ones((SIZE, SIZE)))["rel"]
    assert fit.losses["rel"] < 0.5 * start_rel


def test_fit_whose_optimum_lies_outside_the_domain_ends_on_the_bound_and_is_written(
        scene, tree, tmp_path):
    """A target 30 % brighter than the project's render of Clay at albedo (0.9, 0.3, 0.2)
    and Aluminium at reflectivity 0.95 and edge tint 0: Clay's red albedo would be 1.17 and
    the conductor's reflectivity above 1. `fit_image_file` (the library function of
    `brdf-scene fit-image`) ends with both on their bound, flags them in `on_bound`, and
    writes the results and the USD layer (a conductor at that edge of its box has `eta`
    far above 50, which the model once refused after the solve, losing the whole fit)."""
    from common.exr import write_exr
    from renderer.inverse.workflow import fit_image_file

    options = ImageFitOptions(mode="direct+shadows", spp=8, seed=1, rounds=2, check_spp=16,
                              check_batches=3)
    unknowns = Unknowns.of(scene, [CLAY, ALUMINIUM], ["lambert", "ggx-conductor"])
    truth = {CLAY: {"albedo": [0.9, 0.3, 0.2]},
             ALUMINIUM: {"alpha": 0.25, "reflectivity": [0.95] * 3, "edge_tint": [0.0] * 3}}
    target = _target(scene, tree, unknowns, truth, options, spp=64, seed=99)
    write_exr(tmp_path / "bright.exr", 1.3 * target.image)
    out = tmp_path / "fits.json"
    fit_image_file(SCENE, tmp_path / "bright.exr", [CLAY, ALUMINIUM],
                   ["lambert", "ggx-conductor"], out, options=options,
                   usd=tmp_path / "fitted.usda", gonio=False)
    clay, metal = load_results(out)
    assert "albedo[0]" in clay.on_bound and clay.params["albedo"][0] <= 1.0, clay.summary()
    assert abs(clay.params["albedo"][0] - 1.0) < 1e-3, clay.summary()
    high = [i for i, r in enumerate(metal.params["reflectivity"]) if r > 0.999]
    assert high and {f"reflectivity[{i}]" for i in high} <= set(metal.on_bound), metal.summary()
    metal.brdf()  # the model accepts what the fit reports
    fitted = load_stage(tmp_path / "fitted.usda").scene
    (aluminium,) = [m for m in fitted.materials if m.name == ALUMINIUM]
    assert np.all(np.isfinite(np.asarray(aluminium.model.fresnel.eta)))


# -------------------------------------------------------------------------------------------
# targets and masks
# -------------------------------------------------------------------------------------------


def test_png_targets_are_decoded_from_srgb_with_the_exposure(tmp_path):
    """8-bit targets are sRGB: decoded to linear, divided by 2^exposure; saturated pixels
    (255 in any channel) measure nothing and are invalid."""
    pixels = np.array([[[0, 64, 128], [255, 10, 20]]], np.uint8)
    path = tmp_path / "t.png"
    Image.fromarray(pixels).save(path)
    target = read_target(path, exposure=1.0)
    np.testing.assert_allclose(target.image, srgb_decode(pixels / 255.0) / 2.0, rtol=1e-6)
    assert target.valid.tolist() == [[True, False]]


def test_bad_targets_are_named(tmp_path, scene):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        read_target(tmp_path / "missing.exr")
    (tmp_path / "t.tif").write_bytes(b"x")
    with pytest.raises(ValueError, match="t.tif: target images are .exr"):
        read_target(tmp_path / "t.tif")
    (tmp_path / "broken.png").write_bytes(b"not a png")
    with pytest.raises(ValueError, match="broken.png: cannot read the target image"):
        read_target(tmp_path / "broken.png")
    square = Target(np.zeros((8, 8, 3), np.float32), np.ones((8, 8), bool), "square.exr")
    check_target(square, scene.camera)  # the scene's camera is square
    wide = Target(np.zeros((8, 16, 3), np.float32), np.ones((8, 16), bool), "wide.exr")
    with pytest.raises(ValueError, match=r"wide.exr: the target's aspect 16×8 .* camera's 1"):
        check_target(wide, scene.camera)
    with pytest.raises(ValueError, match="the target is 8×8 pixels, not the 10×8"):
        check_target(square, scene.camera, width=10)


def test_material_masks_cover_their_material(scene, tree, tmp_path):
    """A material's mask covers the pixels whose camera rays hit it: masks of different
    materials are disjoint and non-empty; a mask image of another size is refused."""
    clay = material_mask(scene, [CLAY], SIZE, SIZE, spp=4, tree=tree)
    gold = material_mask(scene, [GOLD], SIZE, SIZE, spp=4, tree=tree)
    both = material_mask(scene, [CLAY, GOLD], SIZE, SIZE, spp=4, tree=tree)
    assert clay.sum() > 0 and gold.sum() > 0 and not np.any((clay > 0) & (gold > 0))
    np.testing.assert_array_equal(both, np.maximum(clay, gold))
    with pytest.raises(ValueError, match="no material '/World/Looks/Nope'"):
        material_mask(scene, ["/World/Looks/Nope"], SIZE, SIZE, tree=tree)
    Image.fromarray((clay * 255).astype(np.uint8)).save(tmp_path / "mask.png")
    target = Target(np.zeros((SIZE, SIZE, 3), np.float32), np.ones((SIZE, SIZE), bool), "t")
    np.testing.assert_array_equal(read_mask(tmp_path / "mask.png", target), clay)
    small = Target(np.zeros((4, 4, 3), np.float32), np.ones((4, 4), bool), "t")
    with pytest.raises(ValueError, match=f"the mask is {SIZE}×{SIZE} pixels, the target 4×4"):
        read_mask(tmp_path / "mask.png", small)


def test_unknowns_are_checked(scene):
    with pytest.raises(ValueError, match="no material '/World/Looks/Nope'; the scene's"):
        Unknowns.of(scene, ["/World/Looks/Nope"], ["lambert"])
    with pytest.raises(ValueError, match="2 models for 3 materials"):
        Unknowns.of(scene, [CLAY, GOLD, FLOOR], ["lambert", "ggx"])
    with pytest.raises(ValueError, match="named more than once"):
        Unknowns.of(scene, [CLAY, CLAY], ["lambert"])
    with pytest.raises(ValueError, match="no light '/World/Nope' to scale"):
        Unknowns.of(scene, [CLAY], ["lambert"], lights=["/World/Nope"])
    # a model must hold every kind of lobe of the material's ground truth
    with pytest.raises(ValueError, match=f"model 'lambert' does not fit material {GOLD}: the "
                                         r"material has a specular lobe \(GGX\).* ggx\+lambert"):
        Unknowns.of(scene, [GOLD], ["lambert"])
    with pytest.raises(ValueError, match=f"'ggx-conductor' does not fit material {CLAY}: the "
                                         "material has a diffuse lobe"):
        Unknowns.of(scene, [CLAY], ["ggx-conductor"])
    Unknowns.of(scene, [CLAY, GOLD], ["ggx+lambert"])  # a model may add lobes


# -------------------------------------------------------------------------------------------
# the command, against Mitsuba
# -------------------------------------------------------------------------------------------

runner = CliRunner()


def test_command_fits_mitsubas_render_and_writes_what_it_says(tmp_path):
    """`brdf-scene fit-image --target mitsuba`: a different renderer's image with its own
    noise. The diffuse Clay's albedo comes back near its ground truth (0.7, 0.3, 0.2); the
    fits, the fitted render, the difference, the USD layer and the report are written, and
    the layer renders in the workbench with the fitted model."""
    out = tmp_path / "fits.json"
    r = runner.invoke(app, [
        "fit-image", str(SCENE), "--target", "mitsuba", "--material", CLAY, "--model", "lambert",
        "--mask-material", CLAY, "--width", str(SIZE), "--height", str(SIZE), "--spp", "4",
        "--target-spp", "64", "--mode", "direct+shadows", "--rounds", "1", "--no-gonio",
        "-o", str(out), "--usd", str(tmp_path / "fitted.usda"), "--report",
        str(tmp_path / "report"), "--no-progress"])
    assert r.exit_code == 0, r.output
    (result,) = load_results(out)
    np.testing.assert_allclose(result.params["albedo"], [0.7, 0.3, 0.2], atol=0.05)
    for name in ("fits.fitted.exr", "fits.difference.exr", "report/report.md",
                 "report/report.json", "report/fitted.png"):
        assert (tmp_path / name).is_file(), name
    data = json.loads((tmp_path / "report" / "report.json").read_text())
    assert data["fits"][CLAY]["params"]["albedo"] == result.params["albedo"]
    fitted = load_stage(tmp_path / "fitted.usda").scene
    (clay,) = [m for m in fitted.materials if m.name == CLAY]
    assert type(clay.model).__name__ == "Lambertian"
    np.testing.assert_allclose(np.asarray(clay.model.albedo), result.params["albedo"],
                               rtol=1e-5)


def test_command_refuses_bad_input_before_any_work(tmp_path):
    base = ["fit-image", str(SCENE), "--material", CLAY, "--model", "lambert", "--no-progress"]
    r = runner.invoke(app, [*base, "--target", "mitsuba", "--mode", "opengl", "-o",
                            str(tmp_path / "f.json")])
    assert r.exit_code == 2 and "opengl" in plain_output(r)
    r = runner.invoke(app, [*base, "--target", "mitsuba", "--loss", "huber", "-o",
                            str(tmp_path / "f.json")])
    assert r.exit_code == 2 and "huber" in plain_output(r)
    r = runner.invoke(app, [*base, "--target", str(SCENE), "-o", str(SCENE)])
    assert r.exit_code == 2 and "refusing to overwrite an input" in plain_output(r)
    r = runner.invoke(app, [*base, "--target", str(tmp_path / "missing.exr"), "-o",
                            str(tmp_path / "f.json")])
    assert r.exit_code == 1 and "missing.exr does not exist" in plain_output(r)
    assert not (tmp_path / "f.json").exists()


# -------------------------------------------------------------------------------------------
# hostile input: refused before the solve, with the option or the file named
# -------------------------------------------------------------------------------------------

BASE = ["fit-image", str(SCENE), "--material", CLAY, "--model", "lambert", "--no-progress"]


def _exr(path, value=1.0, size=SIZE):
    from common.exr import write_exr

    write_exr(path, np.full((size, size, 3), value, np.float32))
    return path


def test_derived_outputs_never_overwrite_the_target_or_the_mask(tmp_path):
    """The fitted render `<stem>.fitted.exr` beside `-o`, and the report's `fitted.exr`, are
    outputs too: a target or a mask at their names is refused (exit 2, the derived output
    and the input named), and no input changes."""
    (tmp_path / "d").mkdir()
    target = _exr(tmp_path / "d" / "fits.fitted.exr")
    r = runner.invoke(app, [*BASE, "--target", str(target), "-o", str(tmp_path / "d" / "fits.json")])
    assert r.exit_code == 2
    assert says(r, f"--output (fitted render) {target} is the input {target}")
    (tmp_path / "r").mkdir()
    target = _exr(tmp_path / "r" / "fitted.exr")
    Image.fromarray(np.full((SIZE, SIZE), 255, np.uint8)).save(tmp_path / "r" / "mask.png")
    before = digests([tmp_path])
    r = runner.invoke(app, [*BASE, "--target", str(target), "--mask", str(tmp_path / "r" / "mask.png"),
                            "--report", str(tmp_path / "r"), "-o", str(tmp_path / "f.json")])
    assert r.exit_code == 2 and says(r, "--report (fitted.exr)")
    r = runner.invoke(app, [*BASE, "--target", str(_exr(tmp_path / "t.exr")), "--mask",
                            str(tmp_path / "r" / "mask.png"), "--report", str(tmp_path / "r"),
                            "-o", str(tmp_path / "f.json")])
    assert r.exit_code == 2 and says(r, "--report (mask.png)")
    assert digests([tmp_path / "d", tmp_path / "r"]) == {
        k: v for k, v in before.items() if "/d/" in k or "/r/" in k}
    assert not (tmp_path / "f.json").exists()


@pytest.mark.parametrize("args, option", [
    (["--target-spp", "0"], "--target-spp"),
    (["--check-spp", "-4"], "--check-spp"),
    (["--width", "0"], "--width"),
    (["--height", "-1"], "--height"),
    (["--spp", "0"], "--spp"),
    (["--rounds", "0"], "--rounds"),
    (["--max-steps", "0"], "--max-steps"),
    (["--time", "nan"], "--time"),
    (["--exposure", "inf"], "--exposure"),
    (["--max-memory", "lots"], "--max-memory"),
    (["--cluster", "not a url"], "--cluster"),
    (["--cluster-timeout", "0"], "--cluster-timeout"),
])
def test_options_out_of_range_are_usage_errors(tmp_path, args, option):
    """Each option is checked as the command line is parsed (exit 2, the option named),
    before the stage is read, where before some were refused after the solve, crashed
    (`--target-spp 0`: a floating point exception) or were taken (`--time nan`)."""
    r = runner.invoke(app, [*BASE, "--target", "mitsuba", *args, "-o", str(tmp_path / "f.json")])
    assert r.exit_code == 2, r.output
    assert says(r, option)
    assert list(tmp_path.iterdir()) == []


def test_an_unknown_model_is_a_usage_error(tmp_path):
    r = runner.invoke(app, ["fit-image", str(SCENE), "--material", CLAY, "--model", "nope",
                            "--target", "mitsuba", "-o", str(tmp_path / "f.json")])
    assert r.exit_code == 2 and says(r, "--model") and says(r, "'nope'")


def test_huge_images_are_refused_by_their_memory_estimate(tmp_path):
    """`--width 100000 --height 100000`: refused by the fit's memory estimate before
    Mitsuba renders (exit 1, the size and the limit named); under `--max-memory` a small
    fit is refused the same way."""
    r = runner.invoke(app, [*BASE, "--target", "mitsuba", "--width", "100000", "--height",
                            "100000", "-o", str(tmp_path / "f.json")])
    assert r.exit_code == 1
    assert says(r, "the image fit of 100000×100000 pixels needs about")
    r = runner.invoke(app, [*BASE, "--target", "mitsuba", "--width", "64", "--height", "64",
                            "--max-memory", "1M", "-o", str(tmp_path / "f.json")])
    assert r.exit_code == 1 and says(r, "--max-memory")
    assert not (tmp_path / "f.json").exists()


def test_mitsuba_refuses_zero_samples_and_images_past_one_pass(scene):
    from renderer.reference.scene import PASS_SAMPLES, render_reference

    with pytest.raises(ValueError, match="spp must be at least 1, got 0"):
        render_reference(scene, 4, 4, 0)
    with pytest.raises(ValueError, match="more than one pass takes"):
        render_reference(scene, PASS_SAMPLES + 1, 1, 1)


def test_targets_without_signal_fail_with_the_reason(tmp_path):
    """An all-negative EXR, a PNG shown at `--exposure 2000`, and a black target inside the
    mask are refused (exit 1, the file and the reason named), never "fitted" to albedo 0."""
    negative = _exr(tmp_path / "negative.exr", -1.0)
    Image.fromarray(np.full((SIZE, SIZE, 3), 100, np.uint8)).save(tmp_path / "t.png")
    black = _exr(tmp_path / "black.exr", 0.0)
    before = digests([tmp_path])
    out = tmp_path / "out" / "f.json"
    out.parent.mkdir()
    cases = [([negative], f"{negative}: the target carries no usable signal: of the "
                          f"{SIZE * SIZE} pixels inside the mask, {SIZE * SIZE} are not valid"),
             ([tmp_path / "t.png", "--exposure", "2000"],
              "t.png: exposure 2000 stops takes every value of the target below float32"),
             ([tmp_path / "t.png", "--exposure", "-2000"],
              "t.png: exposure -2000 stops takes the target's values past float32's range"),
             ([black], f"{SIZE * SIZE} are black")]
    for args, message in cases:
        r = runner.invoke(app, [*BASE, "--target", *map(str, args), "-o", str(out)])
        assert r.exit_code == 1, r.output
        assert says(r, message) and "Traceback" not in r.output
    assert digests([tmp_path]) == before and list(out.parent.iterdir()) == []


def test_sixteen_bit_png_targets_are_read_at_sixteen_bits(tmp_path):
    """A 16-bit greyscale PNG is its 16-bit values (not clipped 8-bit ones): sRGB-decoded,
    the same in every channel, valid below full scale."""
    grey = np.array([[1000, 30000], [65535, 12]], np.uint16)
    Image.fromarray(grey).save(tmp_path / "grey16.png")
    target = read_target(tmp_path / "grey16.png", exposure=1.0)
    expected = srgb_decode(grey / 65535.0) / 2.0
    np.testing.assert_allclose(target.image, np.repeat(expected[..., None], 3, -1), rtol=1e-5)
    assert target.valid.tolist() == [[True, True], [False, True]]


def test_unreadable_masks_and_stages_without_a_camera_are_named(tmp_path):
    Image.fromarray(np.full((SIZE, SIZE, 3), 100, np.uint8)).save(tmp_path / "t.png")
    (tmp_path / "mask.png").write_bytes(b"not a png")
    r = runner.invoke(app, [*BASE, "--target", str(tmp_path / "t.png"), "--mask",
                            str(tmp_path / "mask.png"), "-o", str(tmp_path / "f.json")])
    assert r.exit_code == 1 and says(r, f"{tmp_path / 'mask.png'}: cannot read the mask image")
    stage = tmp_path / "nocam.usda"
    stage.write_text(f'#usda 1.0\n(\n    subLayers = [@{SCENE}@]\n)\n\nover "World"\n{{\n'
                     '    over "Camera" (\n        active = false\n    )\n    {\n    }\n}\n')
    r = runner.invoke(app, ["fit-image", str(stage), "--material", CLAY, "--model", "lambert",
                            "--target", str(tmp_path / "t.png"), "-o", str(tmp_path / "f.json"),
                            "--no-progress"])
    assert r.exit_code == 1
    assert says(r, f"{stage}: no camera could be used")
    assert not (tmp_path / "f.json").exists()


def test_image_files_past_the_memory_limit_are_refused_from_their_headers(tmp_path):
    """An EXR target or mask (and a PNG one, through `read_texture`) is refused before it is
    decoded when its decoded size exceeds the limit, naming the file and its size."""
    from common import memory

    exr = _exr(tmp_path / "t.exr")
    Image.fromarray(np.zeros((SIZE, SIZE, 3), np.uint8)).save(tmp_path / "t.png")
    target = read_target(exr)
    with memory.limited(1024):
        with pytest.raises(memory.MemoryLimitError,
                           match=rf"the target image .*t.exr \({SIZE}×{SIZE} pixels, 3 channels\)"):
            read_target(exr)
        with pytest.raises(memory.MemoryLimitError, match="the mask image .*t.exr"):
            read_mask(exr, target)
        with pytest.raises(memory.MemoryLimitError, match="the target image .*t.png"):
            read_target(tmp_path / "t.png")
