"""Measured materials: `brdf.Tabulated` (MERL's half/difference grid) and `brdf.NeuralBRDF`
(Sztrajman et al. 2021), as models, as MERL files, as Mitsuba sources and as fitting targets.

The claims that the thresholds below encode (each assertion names its claim; the figures
in brackets are this commit's, float32, on the tests' fixed samples):

- **Interpolation error** of `Tabulated.from_model` against the analytic model, over 20 000
  uniform pairs with both `cos θ > 0.1` (`INTERPOLATION_CLAIMS`): the relative error is
  below 1 % for every pair and below 0.5 % for 99 % of them; its median is below 1e-4 for
  `ggx+lambert` (α 0.2) and at float32 round-off, below 1e-6, for the flat-topped
  `blinn-phong+lambert` (n 100) [ggx+lambert: median 5.7e-5, 99th percentile 3.6e-3,
  max 7.3e-3; blinn-phong+lambert: 1.2e-7, 4.9e-3, 5.5e-3]. Closer to the horizon the cells
  whose centre lies below it are masked and the value is extrapolated from the cells above
  (errors up to 100 % within ~1° of the horizon), which the claim leaves out.
- **Reciprocity** of the 51 neural BRDFs over pairs with both `cos θ > 0.2`, as the median
  relative difference `|f(wi, wo) - f(wo, wi)| / max` per material: below 5 % for the median
  material and below 35 % for each (`RECIPROCITY_CLAIM`) [4.7 %; worst 33 %,
  `ilm_l3_37_dark_green_rgb`]. The network's loss weighted `log(1 + f cos θi)`, so `f` was
  never fitted where `wi` grazes, and the two orders of a pair are separate inputs.
- **Mirror symmetry** (`φd -> -φd`, which keeps `cos θi`), a check of the input encoding:
  below 1 % for the median material and 12 % for each (`MIRROR_CLAIM`), and at least five
  times closer than reciprocity [0.51 %; worst 11 %, `ilm_l3_37_metallic_rgb`; 9.2 times].
- **Albedo** (largest directional albedo over `θo` of 0, 30, 60, 75 and 85°, quadrature of
  `directional_albedo` at resolution 128): 46 of the 51 neural BRDFs stay at or below 1; five
  exceed it, by the amounts of `ALBEDO_ABOVE_ONE` (stated to two decimals, so within 0.005),
  a property of the weights file, not of the estimator; every material reflects at least 5 %
  [the darkest, `ilm_solo_m_68_rgb`, 8.2 %].
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import eval_pdf, random_hemisphere, sample, shared_file

import brdf
from brdf import halfdiff as hd
from brdf.mitsuba.runtime import mitsuba
from fitting import gonio, merl, plans
from fitting import halfdiff as fhd
from fitting.fitter import fit_batch

WEIGHTS = "nbrdf_rgl.npz"
ALBEDO_ANGLES = (0.0, 30.0, 60.0, 75.0, 85.0)
# material: its largest directional albedo over ALBEDO_ANGLES (max channel), two decimals
ALBEDO_ABOVE_ONE = {
    "chm_orange_rgb": 1.06,
    "cm_white_rgb": 1.04,
    "colodur_kalahari_2a_rgb": 1.02,
    "satin_rosaline_rgb": 1.12,
    "satin_white_rgb": 1.05,
}
ALBEDO_DECIMALS = 0.005  # the rounding of the stated figures
LEAST_ALBEDO = 0.05
# model: (median, 99th percentile, maximum) of the relative interpolation error
INTERPOLATION_CLAIMS = {"ggx+lambert": (1e-4, 5e-3, 1e-2),
                        "blinn-phong+lambert": (1e-6, 5e-3, 1e-2)}
RECIPROCITY_CLAIM = (0.05, 0.35)  # (median material, every material)
MIRROR_CLAIM = (0.01, 0.12)
MIRROR_OVER_RECIPROCITY = 5.0  # mirror symmetry at least this many times closer
CHI2_SAMPLES = 1_000_000


def f32(a):
    return jnp.asarray(a, jnp.float32)


@eqx.filter_jit
def _eval(model, wi, wo):
    return model.eval(wi, wo)


@eqx.filter_jit
def _grad(model, wi, wo):
    """The gradient of `Σ f(wi, wo)` with respect to `wi`."""
    return jax.grad(lambda a: jnp.sum(model.eval(a, wo)))(wi)


@eqx.filter_jit
def _albedo(model, wo):
    return jax.lax.map(lambda w: model.directional_albedo(w, resolution=128), wo)


@pytest.fixture(scope="module")
def materials():
    return brdf.NeuralBRDF.load_all(shared_file(WEIGHTS))


def ggx_lambert():
    return brdf.Sum(
        brdf.Lambertian([0.5, 0.3, 0.2]), brdf.GGX(0.2, fresnel=brdf.Schlick([0.04] * 3))
    )


def blinn_phong_lambert():
    return brdf.Sum(brdf.Lambertian([0.5, 0.3, 0.2]), brdf.BlinnPhong([0.3] * 3, 100.0))


@pytest.fixture(scope="module")
def ggx_table():
    return brdf.Tabulated.from_model(ggx_lambert())


# -- half/difference coordinates in JAX ------------------------------------------------------


def test_jax_halfdiff_matches_numpy_and_has_finite_gradients(rng):
    wi, wo = random_hemisphere(rng, 2000), random_hemisphere(rng, 2000)
    ours = hd.to_halfdiff(f32(wi), f32(wo))
    ref = fhd.to_halfdiff(wi, wo)
    for a, b, name in zip(ours, ref, ("θh", "φh", "θd", "φd"), strict=True):
        diff = np.abs(np.asarray(a, np.float64) - b)
        diff = np.minimum(diff, 2 * np.pi - diff) if name.startswith("φ") else diff
        assert diff.max() < 5e-5, name
    wi2, wo2 = hd.from_halfdiff(*(f32(a) for a in (ref[0], ref[2], ref[3], ref[1])))
    np.testing.assert_allclose(np.asarray(wi2), wi, atol=2e-6)
    np.testing.assert_allclose(np.asarray(wo2), wo, atol=2e-6)
    # the singular configurations: h = n (φh undefined) and wi = wo (φd undefined)
    w = f32([0.6, 0.0, 0.8])
    pairs = [(w, w * f32([-1, -1, 1])), (w, w), (f32([0, 0, 1]), f32([0, 0, 1]))]
    for a, b in pairs:
        grads = jax.jit(jax.jacrev(lambda x, y: jnp.stack(hd.to_halfdiff(x, y))))(a, b)
        assert np.all(np.isfinite(np.asarray(grads)))


# -- Tabulated ---------------------------------------------------------------------------------


@pytest.mark.parametrize("name, make", [("ggx+lambert", ggx_lambert),
                                        ("blinn-phong+lambert", blinn_phong_lambert)])
def test_tabulated_reproduces_the_model_within_interpolation_error(name, make):
    median, p99, worst = INTERPOLATION_CLAIMS[name]
    model = make()
    table = brdf.Tabulated.from_model(model)
    rng = np.random.default_rng(3)
    wi, wo = random_hemisphere(rng, 40000, 0.0), random_hemisphere(rng, 40000, 0.0)
    keep = (wi[:, 2] > 0.1) & (wo[:, 2] > 0.1)
    wi, wo = f32(wi[keep][:20000]), f32(wo[keep][:20000])
    exact, approx = np.asarray(_eval(model, wi, wo)), np.asarray(_eval(table, wi, wo))
    rel = (np.abs(approx - exact) / exact).max(axis=-1)
    assert np.median(rel) < median, np.median(rel)
    assert np.percentile(rel, 99) < p99, np.percentile(rel, 99)
    assert rel.max() < worst, rel.max()
    # at the cell centres the table holds the model's values exactly
    theta_h, theta_d, phi_d = (
        a[[5, 40, 70], [10, 30, 50], [20, 100, 170]] for a in fhd.cell_centre_grid()
    )
    c_wi, c_wo = (f32(a) for a in fhd.from_halfdiff(theta_h, theta_d, phi_d))
    np.testing.assert_allclose(_eval(table, c_wi, c_wo), _eval(model, c_wi, c_wo), rtol=2e-5)


def test_tabulated_is_reciprocal_and_zero_below_the_horizon(ggx_table, rng):
    wi, wo = f32(random_hemisphere(rng, 5000)), f32(random_hemisphere(rng, 5000))
    np.testing.assert_allclose(
        _eval(ggx_table, wi, wo), _eval(ggx_table, wo, wi), rtol=2e-4, atol=1e-6
    )
    below = wi * f32([1, 1, -1])
    assert np.all(np.asarray(_eval(ggx_table, below, wo)) == 0)
    grad = _grad(ggx_table, wi[:64], wo[:64])
    assert np.all(np.isfinite(np.asarray(grad)))


def test_tabulated_masks_invalid_cells():
    rng = np.random.default_rng(5)
    cells = (8, 6, 10)
    table = np.full((3, *cells), 0.25)
    holes = rng.random(cells) < 0.3
    table[:, holes] = -1.0
    table[1, 0, 0, 0] = -0.5  # one negative channel invalidates the whole cell
    model = brdf.Tabulated(table)
    assert not bool(model.valid[0, 0, 0]) and int(model.valid.sum()) == (~holes).sum() - (
        not holes[0, 0, 0]
    )
    wi, wo = f32(random_hemisphere(rng, 3000, 0.0)), f32(random_hemisphere(rng, 3000, 0.0))
    f = np.asarray(_eval(model, wi, wo))
    # the weights renormalise over the valid corners: a constant stays constant, or is 0 where
    # no corner is valid; invalid values never leak in
    assert np.all((np.abs(f - 0.25) < 1e-6) | (f == 0))
    assert (f == 0).mean() < 0.1
    everything_invalid = np.full((3, *cells), -1.0)
    with pytest.raises(ValueError, match="every cell is invalid"):
        brdf.Tabulated(everything_invalid)
    with pytest.raises(ValueError, match=r"entry \(channel, θh, θd, φd\) = \(0, 1, 2, 3\)"):
        bad = table.copy()
        bad[0, 1, 2, 3] = np.nan
        brdf.Tabulated(bad)
    with pytest.raises(ValueError, match="expected shape"):
        brdf.Tabulated(np.zeros((90, 90, 180)))


def test_merl_binary_round_trip_of_a_tabulated_is_exact(ggx_table, tmp_path, rng):
    path = merl.save_tabulated(ggx_table, tmp_path / "ggx.binary")
    again = merl.load_tabulated(path)
    assert np.array_equal(np.asarray(again.values), np.asarray(ggx_table.values))
    assert np.array_equal(np.asarray(again.valid), np.asarray(ggx_table.valid))
    np.testing.assert_allclose(merl.read_table(path), ggx_table.merl_table(), rtol=1e-15)
    wi, wo = f32(random_hemisphere(rng, 1000)), f32(random_hemisphere(rng, 1000))
    assert np.array_equal(np.asarray(_eval(again, wi, wo)), np.asarray(_eval(ggx_table, wi, wo)))
    assert not np.asarray(ggx_table.valid).all()  # cells below the horizon are stored as -1


# -- NeuralBRDF ------------------------------------------------------------------------------


def test_neural_brdf_evaluates_the_documented_network(materials):
    model = materials["spectralon_rgb"]
    wi, wo = (
        random_hemisphere(np.random.default_rng(0), 64),
        random_hemisphere(np.random.default_rng(1), 64),
    )
    # the README's recipe in NumPy: x = (sin θh, 0, cos θh, d), relu, relu, exp - 1
    theta_h, _, theta_d, phi_d = fhd.to_halfdiff(wi, wo)
    x = np.stack(
        [
            np.sin(theta_h),
            0 * theta_h,
            np.cos(theta_h),
            np.sin(theta_d) * np.cos(phi_d),
            np.sin(theta_d) * np.sin(phi_d),
            np.cos(theta_d),
        ],
        axis=-1,
    )
    w = {k: np.asarray(v, np.float64) for k, v in model.weights.items()}
    a1 = np.maximum(x @ w["w1"] + w["b1"], 0)
    a2 = np.maximum(a1 @ w["w2"] + w["b2"], 0)
    ref = np.maximum(np.exp(a2 @ w["w3"] + w["b3"]) - 1, 0)
    np.testing.assert_allclose(_eval(model, f32(wi), f32(wo)), ref, rtol=2e-4, atol=1e-6)
    # spectralon is nearly Lambertian with albedo ~0.95
    assert np.median(ref) == pytest.approx(0.95 / np.pi, rel=0.05)


def test_neural_values_finite_non_negative_and_gradients_finite(materials, rng):
    wi, wo = f32(random_hemisphere(rng, 4000)), f32(random_hemisphere(rng, 4000))
    wi = wi.at[:3].set(f32([[0, 0, 1], [0.6, 0, 0.8], [1, 0, 1e-6]]))
    wo = wo.at[:3].set(f32([[0, 0, 1], [0.6, 0, 0.8], [-1, 0, 1e-6]]))
    for name, model in materials.items():
        f = np.asarray(_eval(model, wi, wo))
        assert np.all(np.isfinite(f)) and np.all(f >= 0), name
        assert np.all(np.asarray(_eval(model, wi * f32([1, 1, -1]), wo)) == 0), name
    grad = _grad(model, wi[:64], wo[:64])
    assert np.all(np.isfinite(np.asarray(grad)))


def test_neural_is_approximately_reciprocal_and_mirror_symmetric(materials):
    rng = np.random.default_rng(2)
    wi, wo = random_hemisphere(rng, 12000, 0.0), random_hemisphere(rng, 12000, 0.0)
    keep = (wi[:, 2] > 0.2) & (wo[:, 2] > 0.2)
    wi, wo = f32(wi[keep]), f32(wo[keep])
    mirror = f32([1, -1, 1])
    recip, mirrored = {}, {}
    for name, model in materials.items():
        f = np.asarray(_eval(model, wi, wo))
        for out, g in (
            (recip, _eval(model, wo, wi)),
            (mirrored, _eval(model, wi * mirror, wo * mirror)),
        ):
            g = np.asarray(g)
            out[name] = np.median(np.abs(f - g) / np.maximum(np.maximum(f, g), 1e-6))
    r, m = np.array(list(recip.values())), np.array(list(mirrored.values()))
    assert np.median(r) < RECIPROCITY_CLAIM[0], np.median(r)
    assert r.max() < RECIPROCITY_CLAIM[1], (max(recip, key=recip.get), r.max())
    assert np.median(m) < MIRROR_CLAIM[0], np.median(m)
    assert m.max() < MIRROR_CLAIM[1], (max(mirrored, key=mirrored.get), m.max())
    assert np.median(m) * MIRROR_OVER_RECIPROCITY <= np.median(r)


def test_neural_albedo_at_most_one_except_five_materials(materials):
    theta = np.radians(ALBEDO_ANGLES)
    wo = f32(np.stack([np.sin(theta), 0 * theta, np.cos(theta)], axis=-1))
    worst = {name: float(np.asarray(_albedo(m, wo)).max()) for name, m in materials.items()}
    above = {name: a for name, a in worst.items() if a > 1.0}
    assert set(above) == set(ALBEDO_ABOVE_ONE), above
    for name, a in above.items():
        assert a == pytest.approx(ALBEDO_ABOVE_ONE[name], abs=ALBEDO_DECIMALS), name
    assert min(worst.values()) >= LEAST_ALBEDO, min(worst, key=worst.get)


def test_neural_loading_errors(tmp_path):
    path = shared_file(WEIGHTS)
    assert len(brdf.NeuralBRDF.names(path)) == 51
    with pytest.raises(ValueError, match="no material 'velvet'"):
        brdf.NeuralBRDF.load(path, "velvet")
    with pytest.raises(FileNotFoundError, match="no such neural BRDF weights file"):
        brdf.NeuralBRDF.load(tmp_path / "none.npz", "x")
    bad = tmp_path / "bad.npz"
    np.savez(
        bad,
        names=np.array(["m"]),
        **{
            f"m/{k}": np.zeros(s)
            for k, s in [
                ("W1", (6, 21)),
                ("b1", (21,)),
                ("W2", (21, 20)),
                ("b2", (21,)),
                ("W3", (21, 3)),
                ("b3", (3,)),
            ]
        },
    )
    with pytest.raises(ValueError, match=r"material 'm': NeuralBRDF.w2: expected shape \(21, 21\)"):
        brdf.NeuralBRDF.load(bad, "m")


# -- sampling: Mitsuba's chi-square test -------------------------------------------------------


@eqx.filter_jit
def _sample_with_pdf(model, wo, u):
    wi, pdf, _ = model.sample(jnp.broadcast_to(wo, u.shape[:-1] + (3,)), u)
    return wi, jnp.where(pdf > 0, 1.0, 0.0)


@pytest.mark.mitsuba
@pytest.mark.parametrize("angle", [0.0, 70.0])
@pytest.mark.parametrize("which", ["tabulated", "neural"])
def test_sampler_passes_chi2(which, angle, ggx_table, materials):
    """As `test_brdf_chi2`, but a sample counts as failed only where its pdf is 0: a measured
    BRDF can be 0 where its sampler goes (the network clamps at 0), which is no failure."""
    from test_brdf_chi2 import IRES, RES, TO_DOMAIN, chi2_functions

    mi = mitsuba()
    model = ggx_table if which == "tabulated" else materials["ilm_l3_37_metallic_rgb"]
    theta = np.radians(angle)
    wo = [np.sin(theta), 0.0, np.cos(theta)]
    _, pdf_func = chi2_functions(model, wo)

    def sample_func(sample):
        u = f32(np.array(sample, dtype=np.float32).T)
        wi, weight = _sample_with_pdf(model, f32(wo), u)
        d = np.asarray(wi)[:, TO_DOMAIN]
        directions = mi.Vector3f(*[mi.Float(np.ascontiguousarray(d[:, i])) for i in range(3)])
        return directions, mi.Float(np.asarray(weight))

    test = mi.chi2.ChiSquareTest(
        domain=mi.chi2.SphericalDomain(),
        sample_func=sample_func,
        pdf_func=pdf_func,
        sample_dim=2,
        sample_count=CHI2_SAMPLES,
        res=RES,
        ires=IRES,
    )
    assert test.run(significance_level=0.01, test_count=4, quiet=True), test.messages


def test_sampling_weight_matches_eval_over_pdf(materials, ggx_table, rng):
    wo = f32(random_hemisphere(rng, 2000, 0.0))
    u = f32(rng.random((2000, 2)))
    for model in (ggx_table, materials["cc_blue_agat_rgb"]):
        wi, pdf, weight = sample(model, wo, u)
        ok = np.asarray(pdf) > 0
        assert ok.mean() > 0.7
        f, pdf_again = eval_pdf(model, wi, wo)
        expected = f * (wi[:, 2] / jnp.where(pdf > 0, pdf, 1.0))[:, None]
        np.testing.assert_allclose(
            np.asarray(weight)[ok], np.asarray(expected)[ok], rtol=1e-4, atol=1e-6
        )
        np.testing.assert_allclose(pdf_again, pdf, rtol=1e-5)


# -- through Mitsuba and into the fits --------------------------------------------------------


@pytest.mark.mitsuba
def test_measured_models_are_mitsuba_sources(ggx_table, materials):
    plan = plans.uniform(1500, seed=1)
    wi, wo = f32(plan.wi), f32(plan.wo)
    for model in (ggx_table, materials["satin_gold_rgb"]):
        s = gonio.measure_eval(model, plan)
        np.testing.assert_allclose(s.value, _eval(model, wi, wo), rtol=1e-5, atol=1e-7)
        assert s.meta["source"]["kind"] == "model"
    model = materials["paper_white_rgb"]
    s = gonio.measure_image(model, lights=2, resolution=16, spp=16, progress=False).samples
    exact = np.asarray(_eval(model, f32(s.wi), f32(s.wo)))
    assert np.median(np.abs(s.value / exact - 1)) < 0.05
    assert s.value.sum() / exact.sum() == pytest.approx(1.0, abs=0.03)


@pytest.mark.mitsuba
def test_fit_all_51_materials_in_one_batch(materials):
    plan = plans.uniform(2000, seed=0)
    sets = [gonio.measure_eval(m, plan) for m in materials.values()]
    for name in ("ggx+lambert", "blinn-phong+lambert"):
        results = fit_batch(name, sets, loss="log", starts=2, max_steps=64)
        assert len(results) == 51
        for r, material in zip(results, materials, strict=True):
            values = np.concatenate([np.ravel(v) for v in r.params.values()])
            assert np.all(np.isfinite(values)), (name, material)
            assert np.isfinite(r.losses["log"]) and r.status != "failed", (name, material)
            assert not any(f.startswith("nonfinite") for f in r.flags), (name, material)
        assert results[0].batch_size == 51


def test_dispatch_evaluates_tabulated_materials_without_a_table_per_point(ggx_table, rng):
    """Two `Tabulated` materials (one group) and a Lambertian in the renderer's material
    table: every point gets its own material's value and sample, and no intermediate of
    the traced evaluation holds a table per point (lanes × 4.4 million values: the 268 GB
    a path batch of the material-lineup truth asked for)."""
    from renderer.integrators.materials import MaterialDispatch
    from renderer.scene import MaterialLayout

    other = brdf.Tabulated.from_model(blinn_phong_lambert())
    models = [ggx_table, brdf.Lambertian([0.2, 0.4, 0.6]), other]
    stacked, group_of, slot_of = MaterialLayout.of([models]).stack(models)
    table = MaterialDispatch(models=stacked, group_of=jnp.asarray(group_of),
                             slot_of=jnp.asarray(slot_of), emission=jnp.zeros((3, 3)))
    n = 512
    material = jnp.asarray(rng.integers(0, 3, n), jnp.int32)
    wi, wo = f32(random_hemisphere(rng, n)), f32(random_hemisphere(rng, n))
    got = np.asarray(table.eval(material, wi, wo))
    for m, model in enumerate(models):
        rows = np.asarray(material) == m
        np.testing.assert_allclose(got[rows], np.asarray(model.eval(wi, wo))[rows], rtol=1e-6)
    cells = ggx_table.values.size
    for fn, args in ((table.eval, (material, wi, wo)),
                     (table.sample, (material, wo, f32(rng.random((n, 2)))))):
        jaxpr = jax.make_jaxpr(fn)(*args)
        largest = max(np.prod(v.aval.shape) for e in jaxpr.eqns for v in e.outvars
                      if hasattr(v.aval, "shape"))
        assert largest < 2 * cells, (fn.__name__, largest)
