"""The virtual gonioreflectometer: plans integrate known integrals, mode `eval` matches our
models, mode `image` agrees with mode `eval` within the render's noise, files are written all
or nothing."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest
from conftest import random_hemisphere

import brdf
from brdf.mitsuba.interop import eval_bsdf
from brdf.mitsuba.presets import conductor_preset
from common.exr import read_exr
from fitting import gonio, load, load_source, plans, sphere

pytestmark = pytest.mark.mitsuba

FOUR_PI2 = (2 * np.pi) ** 2
AU = {"type": "roughconductor", "distribution": "ggx", "alpha": 0.3, "material": "Au"}
WHITE = {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.2, 0.5, 0.8]}}


def lambert_integral(plan: plans.Plan) -> float:
    """`(1/π²) Σ w cos θi cos θo`: 1 for exact weights (`∫∫ cos cos = π²`)."""
    return float(np.sum(plan.weight * plan.wi[:, 2] * plan.wo[:, 2]) / np.pi**2)


# -- plans -------------------------------------------------------------------------------


def test_uniform_plan_is_stratified_with_exact_weights():
    p = plans.uniform(4000, seed=3)
    assert len(p) == 4000 and p.weight.sum() == pytest.approx(FOUR_PI2, rel=1e-12)
    assert np.allclose(np.linalg.norm(p.wi, axis=1), 1) and p.wi[:, 2].min() > 0
    # N-rooks: each of the 4000 strata of cos θo and of φi holds exactly one sample
    assert np.array_equal(np.sort(np.floor((1 - p.wo[:, 2]) * 4000)), np.arange(4000))
    phi = np.mod(np.arctan2(p.wi[:, 1], p.wi[:, 0]), 2 * np.pi)
    assert np.array_equal(np.sort(np.floor(phi / (2 * np.pi) * 4000)), np.arange(4000))
    # stratified error, well below the 1/sqrt(N) ~ 1.6% of plain Monte Carlo
    assert lambert_integral(p) == pytest.approx(1.0, abs=5e-3)
    assert np.array_equal(plans.uniform(100, seed=1).wi, plans.uniform(100, seed=1).wi)


def test_gonio_plan_grid_and_weights():
    p = plans.gonio(10, 90, 15, 60)
    assert len(p) == (9 * 4) * (6 * 6)
    assert p.weight.sum() == pytest.approx(FOUR_PI2, rel=1e-12)
    theta_i = np.degrees(np.arccos(p.wi[:, 2]))
    assert np.allclose(np.unique(theta_i.round(9)), np.arange(5, 90, 10))
    phi_o = np.degrees(np.arctan2(p.wo[:, 1], p.wo[:, 0])) % 360
    assert np.allclose(np.unique(phi_o.round(6)), np.arange(0, 360, 60))
    # midpoint rule in θ: error O(step²), 0.2% at 5° steps
    assert lambert_integral(plans.gonio(5, 30, 5, 30)) == pytest.approx(1.0, abs=3e-3)
    with pytest.raises(ValueError, match="step_theta_i: step 7 degrees must divide 90"):
        plans.gonio(7, 30, 5, 30)
    with pytest.raises(ValueError, match="step_phi_o: step 0 degrees must divide 360"):
        plans.gonio(5, 30, 5, 0)


def test_halfdiff_plan_weights_integrate():
    p = plans.halfdiff_grid((45, 45, 90))
    assert p.dropped["below_horizon"] + len(p) == 45 * 45 * 90
    # the cells cut by the horizon are kept or dropped whole: 0.1% in the sum, less with cosines
    assert p.weight.sum() == pytest.approx(FOUR_PI2, rel=2e-3)
    assert lambert_integral(p) == pytest.approx(1.0, abs=1e-3)
    theta_h = np.arccos(
        np.clip(((p.wi + p.wo) / np.linalg.norm(p.wi + p.wo, axis=1)[:, None])[:, 2], -1, 1)
    )
    assert theta_h.min() == pytest.approx((0.5 / 45) ** 2 * np.pi / 2, rel=1e-6)  # warped θh


def _albedo_integral(model, nodes=48, grid=96) -> np.ndarray:
    """`∫∫ f cos θi cos θo = 2π ∫ A(μ) μ dμ`: Gauss-Legendre in `μ = cos θo`, and the albedo
    `A` by our model's own importance sampling on a stratified `grid x grid`."""
    x, w = np.polynomial.legendre.leggauss(nodes)
    mu, w = 0.5 * (x + 1), 0.5 * w
    wo = np.stack([np.sqrt(1 - mu**2), 0 * mu, mu], axis=1)
    u = brdf.frame.stratified_grid(grid)
    wo_b = jnp.broadcast_to(jnp.asarray(wo, jnp.float32)[:, None, :], (nodes, len(u), 3))
    _, _, weight = model.sample(wo_b, jnp.broadcast_to(u, (nodes, len(u), 2)))
    albedo = np.asarray(weight, dtype=np.float64).mean(axis=1)
    return 2 * np.pi * (w * mu) @ albedo


def test_specular_plan_is_unbiased_on_a_sharp_lobe():
    source = load_source({"type": "roughconductor", "alpha": 0.01, "material": "Au"})
    reference = _albedo_integral(brdf.GGX(0.01, fresnel=conductor_preset("Au")))
    for seed in (0, 1):
        p = plans.specular(source.bsdf, 20000, seed=seed)
        f, _ = eval_bsdf(source.bsdf, p.wi, p.wo)
        estimate = (p.weight * p.wi[:, 2] * p.wo[:, 2]) @ f
        # importance sampled: ~0.5% noise at 20000 pairs (uniform pairs miss the peak: ±50%)
        assert estimate == pytest.approx(reference, rel=0.02)
        # weights are unbiased for any integrand, bounded by the uniform part: a few % noise
        assert p.weight.sum() == pytest.approx(FOUR_PI2, rel=0.05)
        assert len(p) + p.dropped["below_horizon"] == 20000
    cos_h = ((p.wi + p.wo) / np.linalg.norm(p.wi + p.wo, axis=1)[:, None])[:, 2]
    assert np.mean(cos_h > np.cos(0.05)) > 0.7  # most pairs near the mirror direction
    with pytest.raises(ValueError, match="bsdf: the specular plan needs a BSDF without delta"):
        plans.specular(load_source({"type": "conductor"}).bsdf, 10)
    with pytest.raises(ValueError, match="unknown plan 'grid'; known plans: uniform, gonio"):
        plans.make("grid")


# -- sources and mode eval ---------------------------------------------------------------


def test_eval_matches_our_models(rng):
    plan = plans.uniform(3000, seed=0)
    cases = [
        (WHITE, brdf.Lambertian(jnp.array([0.2, 0.5, 0.8]))),
        (AU, brdf.GGX(0.3, fresnel=conductor_preset("Au"))),
        (
            {
                "type": "roughconductor",
                "distribution": "ggx",
                "alpha_u": 0.1,
                "alpha_v": 0.4,
                "material": "Cu",
            },
            brdf.GGX(0.1, 0.4, fresnel=conductor_preset("Cu")),
        ),
    ]
    for plugin, model in cases:
        s = gonio.measure_eval(plugin, plan)
        ours = np.asarray(
            model.eval(jnp.asarray(plan.wi, jnp.float32), jnp.asarray(plan.wo, jnp.float32))
        )
        np.testing.assert_allclose(s.value, ours, rtol=2e-4, atol=1e-6, err_msg=plugin["type"])
        assert s.meta["mode"] == "eval" and s.meta["source"]["plugin"] == plugin
        assert s.meta["plan"]["name"] == "uniform" and s.meta["spp"] is None
        np.testing.assert_array_equal(s.weight, plan.weight)
    # one of our models as the source, through the Python BSDF wrapper
    model = brdf.Sum(brdf.Lambertian(jnp.array([0.1, 0.2, 0.3])), brdf.GGX(0.2))
    s = gonio.measure_eval(model, plan)
    ours = np.asarray(
        model.eval(jnp.asarray(plan.wi, jnp.float32), jnp.asarray(plan.wo, jnp.float32))
    )
    np.testing.assert_allclose(s.value, ours, rtol=1e-5, atol=1e-7)
    assert s.meta["source"]["kind"] == "model" and "GGX" in s.meta["source"]["model"]


def test_sources_xml_file_and_errors(tmp_path):
    xml = (
        '<bsdf version="3.0.0" type="roughconductor"><string name="distribution" value="ggx"/>'
        '<float name="alpha" value="0.3"/><string name="material" value="Au"/></bsdf>'
    )
    path = tmp_path / "gold.xml"
    path.write_text(xml)
    wi, wo = (
        random_hemisphere(np.random.default_rng(0), 64),
        random_hemisphere(np.random.default_rng(1), 64),
    )
    reference, _ = eval_bsdf(load_source(AU).bsdf, wi, wo)
    for source, kind in ((xml, "xml"), (path, "file"), (str(path), "file")):
        loaded = load_source(source)
        assert loaded.description["kind"] == kind
        np.testing.assert_array_equal(eval_bsdf(loaded.bsdf, wi, wo)[0], reference)
    assert not load_source(AU).is_python and load_source(brdf.GGX(0.2)).is_python
    with pytest.raises(ValueError, match="bsdf: Mitsuba cannot load the plugin source: .*nope"):
        load_source({"type": "nope"})
    with pytest.raises(FileNotFoundError, match="bsdf: no such Mitsuba XML file .*missing.xml"):
        load_source(tmp_path / "missing.xml")
    scene = tmp_path / "scene.xml"
    scene.write_text('<scene version="3.0.0"/>')
    with pytest.raises(ValueError, match="bsdf: the file source is a Scene, not a BSDF"):
        load_source(scene)
    with pytest.raises(ValueError, match="mode: unknown mode 'photo'"):
        gonio.measure(AU, mode="photo")


# -- mode image --------------------------------------------------------------------------

SIGMA_1 = 0.1  # relative std of one radiance sample of a pixel at 32 x 32 (measured ~0.07-0.09)


def _per_light(samples):
    bounds = np.cumsum([0, *samples.meta["plan"]["pairs_per_light"]])
    return [slice(a, b) for a, b in zip(bounds[:-1], bounds[1:], strict=True)]


@pytest.mark.parametrize(
    "plugin, bias",
    [(WHITE, 2e-3), (AU, 6e-3)],
    ids=["diffuse", "roughconductor"],
)
def test_image_agrees_with_eval_within_noise(plugin, bias):
    """Per light, the mean of the image values over its P pixels matches the exact values to
    `4 σ1 / sqrt(spp · P) + bias`: the Monte Carlo error of the mean, plus the footprint bias
    (f averaged over a pixel instead of taken at its centre; 0 for a Lambertian but for the
    quadrature of ⟨cos θi⟩, 0.2-0.4% for the GGX lobe at 32 x 32)."""
    source = load_source(plugin)
    rms = {}
    for spp in (4, 64):
        m = gonio.measure_image(source, lights=4, resolution=32, spp=spp, progress=False)
        s = m.samples
        exact, _ = eval_bsdf(source.bsdf, s.wi, s.wo)
        for part in _per_light(s):
            pixels = part.stop - part.start
            if pixels < 50:
                continue
            error = s.value[part].sum() / exact[part].sum() - 1.0
            assert abs(error) <= 4 * SIGMA_1 / np.sqrt(spp * pixels) + bias, (spp, pixels, error)
        rel = s.value / np.maximum(exact, 1e-9) - 1.0
        rms[spp] = np.sqrt(np.mean(rel**2))
        assert rms[spp] <= 1.5 * SIGMA_1 / np.sqrt(spp) + 3 * bias
    assert rms[4] > 2.5 * rms[64]  # the samples carry the render's 1/sqrt(spp) noise
    assert s.meta["mode"] == "image" and s.meta["spp"] == 64
    assert m.images.shape == (4, 32, 32, 3) and m.images.dtype == np.float32


def test_image_uses_mitsubas_tangent_frame():
    aniso = {
        "type": "roughconductor",
        "distribution": "ggx",
        "alpha_u": 0.05,
        "alpha_v": 0.4,
        "material": "Au",
    }
    swapped = {**aniso, "alpha_u": 0.4, "alpha_v": 0.05}
    s = gonio.measure_image(aniso, lights=3, resolution=32, spp=64, progress=False).samples
    right, _ = eval_bsdf(load_source(aniso).bsdf, s.wi, s.wo)
    wrong, _ = eval_bsdf(load_source(swapped).bsdf, s.wi, s.wo)
    assert np.median(np.abs(s.value / right - 1)) < 0.02
    assert np.median(np.abs(s.value / wrong - 1)) > 0.2  # a frame turned by 90° would fail


def test_image_with_our_model_as_python_bsdf():
    model = brdf.GGX(0.3, fresnel=conductor_preset("Au"))
    s = gonio.measure_image(model, lights=2, resolution=16, spp=16, progress=False).samples
    exact = np.asarray(model.eval(jnp.asarray(s.wi, jnp.float32), jnp.asarray(s.wo, jnp.float32)))
    assert np.median(np.abs(s.value / exact - 1)) < 0.05
    assert s.value.sum() / exact.sum() == pytest.approx(1.0, abs=0.02)


def test_image_weights_converge_to_the_lambert_integral():
    """Geometry only: `(1/π²) Σ w cos θi cos θo → 1` as pixels shrink (the dropped rim and
    terminator pixels cost O(pixel size))."""
    source = load_source(WHITE)
    lights, d_cos = sphere.light_directions(8)
    assert d_cos.sum() == pytest.approx(2.0)
    errors = {}
    for resolution in (32, 128):
        geometry = sphere.build_rig(source, resolution, 1).geometry
        total = 0.0
        for light, share in zip(lights, d_cos, strict=True):
            px = sphere.lit_pixels(geometry, light)
            w = 2 * np.pi * share * geometry.solid_angle[px.index]
            total += np.sum(w * px.wi[:, 2] * px.wo[:, 2]) / np.pi**2
        errors[resolution] = abs(total - 1)
    assert errors[128] < 0.03 and errors[128] < 0.5 * errors[32]


# -- writing -----------------------------------------------------------------------------


def test_save_measurement_writes_samples_and_images(tmp_path, capsys):
    """(With its progress on: the standard error is captured, not a terminal, so one line
    with the stage's time and no bar.)"""
    m = gonio.measure(WHITE, mode="image", lights=2, resolution=16, spp=4, progress=True)
    err = capsys.readouterr().err
    assert "\r" not in err and "light directions: 2/2 lights in " in err
    written = gonio.save_measurement(m, tmp_path / "white.npz")
    assert [p.name for p in written] == ["white.npz", "white_light00.exr", "white_light01.exr"]
    s = load(written[0])
    assert s.meta["images"] == ["white_light00.exr", "white_light01.exr"]
    np.testing.assert_array_equal(s.value, m.samples.value)
    rgb, _, header = read_exr(written[2])
    np.testing.assert_array_equal(rgb, m.images[1])
    assert "brdf_light_direction" in header


def test_failed_save_writes_nothing(tmp_path, monkeypatch):
    m = gonio.measure(WHITE, mode="image", lights=2, resolution=16, spp=4, progress=False)

    def failing_save(samples, path):
        raise OSError("disk full")

    monkeypatch.setattr(gonio.formats, "write", failing_save)
    with pytest.raises(OSError, match="disk full"):
        gonio.save_measurement(m, tmp_path / "white.npz")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("count", [2.5, "10", True, 0, -4])
def test_plan_counts_must_be_positive_integers(count):
    with pytest.raises(ValueError, match="count: must be"):
        plans.uniform(count)


@pytest.mark.parametrize("arrays, message", [
    ((np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0)), "plan: no direction pairs"),
    (([], [], []), r"plan wi: expected shape \(N, 3\)"),
    ((np.ones((2, 3)), np.ones((3, 3)), np.ones(2)), "plan wo: has 3 entries, but wi has 2"),
    ((np.ones((2, 3)), np.ones((2, 3)), np.array([1.0, np.nan])), r"plan weight\[1\]: not finite"),
    ((np.ones((2, 3)), np.ones((2, 3)), np.ones((2, 1))), r"plan weight: expected shape \(N,\)"),
])
def test_plans_are_validated_when_built(arrays, message):
    with pytest.raises(ValueError, match=message):
        plans.Plan(*arrays, meta={})


def test_pair_count_matches_the_plans_without_building_them():
    assert plans.pair_count("gonio", steps=(15, 90, 15, 90)) == len(plans.gonio(15, 90, 15, 90))
    assert plans.pair_count("uniform", count=123) == 123
    assert plans.pair_count("halfdiff", cells=(4, 5, 6)) == 120
    assert plans.pair_count("gonio", steps=(0.01, 0.01, 0.01, 0.01)) == (9000 * 36000) ** 2
    with pytest.raises(ValueError, match="cells: expected three positive integer counts"):
        plans.pair_count("halfdiff", cells=(4, 5))
