"""Physics and consistency of every model: sampling, pdf normalisation, reciprocity,
positivity, energy; parameter validation and the registry.

Conventions (DESIGN.md): normal `+z`, `wi` towards the light, `wo` towards the viewer,
`f` without the cosine, `weight = f · cos θi / pdf`; the albedo is `∫ f(wi, wo) cos θi dωi`.

Hemisphere integrals are computed by the midpoint rule on a `(θ, φ)` grid of `QUAD_THETA` ×
`QUAD_PHI` cells (`∫ g sin θ dθ dφ`); for every case here it agrees with a grid 4 times finer
in each direction to 1e-4 (the hardest: exponent 1000 at the pole, alpha 0.05 at 85°, whose
reflected lobe is squeezed against the horizon). Monte Carlo estimates from our sampler are
compared with it within `MC_SIGMAS` standard errors plus `QUAD_RTOL`.
"""

from __future__ import annotations

import re

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import brdf_cases, cast_model, random_hemisphere
from jax.test_util import check_grads

import brdf
from brdf import frame

CASES = brdf_cases()
ANGLES = (0.0, 45.0, 85.0)
# The classic lobes share the normalised lobes' samplers and pdfs, so the sampling tests
# leave them out (their energy and reciprocity are tested below).
SAMPLED = [name for name in CASES if "classic" not in name]
MODEL_ANGLE = [
    pytest.param(name, angle, id=f"{name}-{angle:g}deg") for name in SAMPLED for angle in ANGLES
]
N_SAMPLES = 1 << 18
QUAD_THETA = 1024
QUAD_PHI = 2048
QUAD_RTOL = 3e-4
MC_SIGMAS = 5.0
# Beckmann's pdf uses Walter et al.'s rational Smith Λ, as Mitsuba's does, while its sampler
# draws the exact visible normals; the two differ by the ratio of the approximate to the exact
# G1(wo), within ±0.32 % (maximum over all angles, computed against the erf form of Λ).
BECKMANN_G1_RTOL = 3.2e-3


def viewer(angle_deg: float):
    theta = np.radians(angle_deg)
    return jnp.asarray([np.sin(theta), 0.0, np.cos(theta)], dtype=jnp.float32)


@eqx.filter_jit
def hemisphere_integrals(model, wo, n_theta=QUAD_THETA, n_phi=QUAD_PHI):
    """`(∫ pdf dωi, ∫ f cos θi dωi)` over the upper hemisphere by the midpoint rule."""
    d_theta, d_phi = (jnp.pi / 2) / n_theta, (2 * jnp.pi) / n_phi
    theta, phi = jnp.meshgrid(
        (jnp.arange(n_theta, dtype=wo.dtype) + 0.5) * d_theta,
        (jnp.arange(n_phi, dtype=wo.dtype) + 0.5) * d_phi,
        indexing="ij",
    )
    wi = frame.from_angles(theta.ravel(), phi.ravel())
    wo = jnp.broadcast_to(wo, wi.shape)
    f, pdf = model.eval(wi, wo), model.pdf(wi, wo)
    area = jnp.sin(theta.ravel()) * (d_theta * d_phi)
    return jnp.sum(pdf * area), jnp.sum(f * (frame.cos_theta(wi) * area)[:, None], axis=0)


@eqx.filter_jit
def sample_and_evaluate(model, wo, u):
    """`model.sample(wo, u)` and, independently, `eval` and `pdf` at the sampled directions."""
    wi, pdf, weight = model.sample(wo, u)
    return wi, pdf, weight, model.eval(wi, wo), model.pdf(wi, wo)


def sampled(model, angle):
    """`sample_and_evaluate` for `N_SAMPLES` uniform samples at viewer angle `angle`, as NumPy
    arrays `(wi, pdf, weight, f, pdf_again)`."""
    u = jnp.asarray(np.random.default_rng(0).random((N_SAMPLES, 2), dtype=np.float32))
    wo = jnp.broadcast_to(viewer(angle), (N_SAMPLES, 3))
    return tuple(map(np.asarray, sample_and_evaluate(model, wo, u)))


def eval_pdf_eager(model, wi, wo):
    """`eval` and `pdf` op by op, without `jit`, for the tests on a few thousand pairs: each
    primitive then compiles once for all models, instead of one compile per model structure
    (the tests' run time would be mostly compilation)."""
    wi, wo = jnp.asarray(wi, jnp.float32), jnp.asarray(wo, jnp.float32)
    return model.eval(wi, wo), model.pdf(wi, wo)


def is_beckmann(model) -> bool:
    lobes = model.lobes if isinstance(model, brdf.Sum) else (model,)
    return any(isinstance(lobe, brdf.Beckmann) for lobe in lobes)


# --------------------------------------------------------------------------------------
# Importance sampling
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("name, angle", MODEL_ANGLE)
def test_sample_is_consistent_with_eval_and_pdf(name, angle):
    """Sampled directions are unit and above the horizon where `pdf > 0`; the returned pdf is
    `pdf(wi, wo)`, and `weight == f(wi, wo) · cos θi / pdf`; failed samples weigh 0."""
    wi, pdf, weight, f, pdf_again = sampled(CASES[name](), angle)
    ok = pdf > 0
    assert ok.mean() > 0.5
    np.testing.assert_allclose(np.linalg.norm(wi[ok], axis=-1), 1.0, atol=1e-5)
    assert np.all(wi[ok][:, 2] > 0)
    np.testing.assert_allclose(pdf, pdf_again, rtol=1e-5)
    expected = f[ok] * (wi[ok, 2] / pdf[ok])[:, None]
    np.testing.assert_allclose(weight[ok], expected, rtol=1e-5, atol=1e-7)
    assert np.all(weight[~ok] == 0)


@pytest.mark.parametrize("name, angle", MODEL_ANGLE)
def test_pdf_integrates_to_the_sampled_mass(name, angle):
    """`∫ pdf dω <= 1` over the hemisphere, and it equals the fraction of samples that land
    above the horizon (1 where nothing is lost), so that the pdf is the sampler's density.
    And the sampler is unbiased: the mean weight equals the quadrature albedo."""
    model = CASES[name]()
    pdf_mass, albedo = map(np.asarray, hemisphere_integrals(model, viewer(angle)))
    _, pdf, weight, _, _ = sampled(model, angle)
    success = float(np.mean(pdf > 0))
    stderr = np.sqrt(max(success * (1 - success), 1.0 / N_SAMPLES) / N_SAMPLES)
    rtol = QUAD_RTOL + (BECKMANN_G1_RTOL if is_beckmann(model) else 0.0)
    assert pdf_mass <= 1.0 + QUAD_RTOL
    assert abs(pdf_mass - success) <= MC_SIGMAS * stderr + rtol, (
        f"∫pdf = {pdf_mass:.5f}, sampled mass {success:.5f}"
    )
    weight = np.asarray(weight, np.float64)
    mc, mc_err = weight.mean(axis=0), weight.std(axis=0) / np.sqrt(N_SAMPLES)
    np.testing.assert_array_less(np.abs(mc - albedo), MC_SIGMAS * mc_err + rtol * albedo)


def test_pdf_mass_is_one_where_nothing_is_lost():
    """Guard on the test above: it covers cases that lose nothing, and cases that lose a lot."""
    lambert, ggx = CASES["lambert"](), CASES["ggx-a0.5-schlick"]()
    assert float(hemisphere_integrals(lambert, viewer(45.0))[0]) == pytest.approx(1.0, abs=1e-4)
    assert float(hemisphere_integrals(ggx, viewer(85.0))[0]) < 0.97


# --------------------------------------------------------------------------------------
# Reciprocity and positivity
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", CASES)
def test_reciprocity(name, rng):
    """`f(wi, wo) == f(wo, wi)` for every model (all of ours are reciprocal, the classic
    Phong and Blinn-Phong lobes included), in float64 so that only the formulas are tested."""
    wi = random_hemisphere(rng, 4096, grazing_fraction=0.2)
    wo = random_hemisphere(rng, 4096, grazing_fraction=0.2)
    with jax.enable_x64(True):
        model = cast_model(CASES[name](), jnp.float64)
        f_ab = model.eval(jnp.asarray(wi), jnp.asarray(wo))
        f_ba = model.eval(jnp.asarray(wo), jnp.asarray(wi))
        assert f_ab.dtype == jnp.float64
        f_ab, f_ba = np.asarray(f_ab), np.asarray(f_ba)
    assert np.max(f_ab) > 0
    np.testing.assert_allclose(f_ab, f_ba, rtol=1e-9, atol=1e-300)


@pytest.mark.parametrize("name", CASES)
def test_positive_above_and_zero_below_the_horizon(name, rng):
    model = CASES[name]()
    wi = random_hemisphere(rng, 4096)
    wo = random_hemisphere(rng, 4096)
    below = wi * np.array([1.0, 1.0, -1.0])
    f, pdf = map(np.asarray, eval_pdf_eager(model, wi, wo))
    assert np.all(f >= 0) and np.all(pdf >= 0) and np.all(np.isfinite(f))
    assert np.mean(np.all(f > 0, axis=-1)) > 0.05
    for a, b in ((below, wo), (wo, below), (below, below)):
        f, pdf = map(np.asarray, eval_pdf_eager(model, a, b))
        assert np.all(f == 0) and np.all(pdf == 0)


# --------------------------------------------------------------------------------------
# Energy
# --------------------------------------------------------------------------------------

ALBEDO_ANGLES = (0.0, 30.0, 60.0, 80.0, 89.0)
WHITE = [1.0, 1.0, 1.0]
EXPONENTS = (1e-3, 1.0, 10.0, 100.0, 1e4)
ALPHAS = ((1e-3, 1e-3), (0.05, 0.05), (0.3, 0.3), (1.0, 1.0), (4.0, 4.0), (0.05, 1.0))
ENERGY_GRID = {
    "lambert": [lambda: brdf.Lambertian(WHITE)],
    "phong": [lambda n=n: brdf.Phong(WHITE, n) for n in EXPONENTS],
    "blinn-phong": [lambda n=n: brdf.BlinnPhong(WHITE, n) for n in EXPONENTS],
    **{
        f"{cls.__name__.lower()}-{masking}": [
            lambda cls=cls, a=a, masking=masking: cls(*a, masking=masking) for a in ALPHAS
        ]
        for cls in (brdf.GGX, brdf.Beckmann)
        for masking in ("separable", "height-correlated")
    },
    # A sum conserves energy only if its lobes' albedos add up to at most 1 (see `brdf.sum`):
    # true here for every exponent, but not e.g. for a diffuse base under a Fresnel-weighted
    # specular lobe, whose albedo tends to 1 at grazing incidence.
    "lambert+phong": [
        lambda n=n: brdf.Sum(brdf.Lambertian([0.5] * 3), brdf.Phong([0.5] * 3, n))
        for n in EXPONENTS
    ],
}
ALBEDO_RESOLUTION = 128


@eqx.filter_jit
def albedo_grid(model, wo):
    """Our public `directional_albedo` at each `wo` `(A, 3)`, and the standard error of its
    estimate, computed from the same stratified sample points."""
    u = frame.stratified_grid(ALBEDO_RESOLUTION)
    wo_b = jnp.broadcast_to(wo[:, None, :], (wo.shape[0], u.shape[0], 3))
    _, _, weight = model.sample(wo_b, u)
    stderr = jnp.std(weight, axis=1) / np.sqrt(u.shape[0])
    return model.directional_albedo(wo, resolution=ALBEDO_RESOLUTION), stderr


def albedo_at_angles(model):
    wo = jnp.stack([viewer(a) for a in ALBEDO_ANGLES])
    return map(np.asarray, albedo_grid(model, wo))


@pytest.mark.parametrize("family", ENERGY_GRID)
def test_albedo_at_most_one_for_energy_conserving_models(family):
    """Directional albedo `<= 1` (plus `MC_SIGMAS` standard errors) for every parameter set of
    the grid, at viewer angles `ALBEDO_ANGLES`, with white reflectances and `F = 1` (the
    largest albedo each lobe allows)."""
    for build in ENERGY_GRID[family]:
        model = build()
        assert model.physical
        albedo, stderr = albedo_at_angles(model)
        assert np.all(albedo <= 1.0 + MC_SIGMAS * stderr + 1e-6), (model, albedo)
        assert np.all(albedo > 0.0)


def test_lambertian_albedo_is_exact():
    rho = np.array([0.8, 0.5, 0.2], np.float32)
    albedo, stderr = albedo_at_angles(brdf.Lambertian(rho))
    np.testing.assert_allclose(albedo, np.broadcast_to(rho, albedo.shape), rtol=1e-6)
    assert np.all(stderr < 1e-7)


@pytest.mark.parametrize("cls", [brdf.Phong, brdf.BlinnPhong])
@pytest.mark.parametrize("n", [1.0, 10.0, 1000.0])
def test_normalised_lobes_have_albedo_ks_at_normal_incidence(cls, n):
    """The documented normalisations: albedo exactly `ks` at normal incidence."""
    ks = np.array([0.9, 0.6, 0.3], np.float32)
    albedo, stderr = albedo_at_angles(cls(ks, n))
    np.testing.assert_array_less(np.abs(albedo[0] - ks), MC_SIGMAS * stderr[0] + 1e-5)
    assert np.all(albedo[1:] <= albedo[0] + MC_SIGMAS * stderr[1:])


@pytest.mark.parametrize("cls", [brdf.Phong, brdf.BlinnPhong])
def test_classic_lobes_are_the_documented_exception(cls):
    """The classic (unnormalised) lobes are flagged non-physical, and their albedo exceeds 1
    for small exponents: `2π ks / (n + 2)` at normal incidence for Phong."""
    model = cls(WHITE, 1.0, normalized=False)
    assert not model.physical
    assert not brdf.Sum(brdf.Lambertian(WHITE), model).physical
    albedo, stderr = albedo_at_angles(model)
    assert np.all(albedo[0] > 1.5)
    if cls is brdf.Phong:
        np.testing.assert_allclose(albedo[0], 2 * np.pi / 3, rtol=1e-3)
    assert cls(WHITE, 1.0).physical


# --------------------------------------------------------------------------------------
# Parameter validation and the registry
# --------------------------------------------------------------------------------------

NAN = float("nan")
INVALID = {
    "albedo-negative": (lambda: brdf.Lambertian([-0.1, 0.5, 0.5]), "Lambertian.albedo"),
    "albedo-nan": (lambda: brdf.Lambertian([0.5, NAN, 0.5]), "Lambertian.albedo"),
    "ks-above-one": (lambda: brdf.Phong([1.5, 0.5, 0.5], 10.0), "Phong.ks"),
    "exponent-negative": (lambda: brdf.Phong(WHITE, -1.0), "Phong.exponent"),
    "exponent-too-large": (lambda: brdf.BlinnPhong(WHITE, 1e7), "BlinnPhong.exponent"),
    "alpha-negative": (lambda: brdf.GGX(-0.1), "GGX.alpha_u"),
    "alpha-nan": (lambda: brdf.Beckmann(0.1, NAN), "Beckmann.alpha_v"),
    "alpha-inf": (lambda: brdf.GGX(float("inf")), "GGX.alpha_u"),
    "f0-out-of-range": (lambda: brdf.Schlick([0.5, 2.0, 0.5]), "Schlick.f0"),
    "eta-zero": (lambda: brdf.Dielectric(0.0), "Dielectric.eta"),
    "k-negative": (lambda: brdf.Conductor(WHITE, [1.0, -1.0, 1.0]), "Conductor.k"),
    "masking-unknown": (lambda: brdf.GGX(0.1, masking="exact"), "masking"),
    "registry-value": (
        lambda: brdf.get_model("ggx+lambert")(
            **{"ggx.alpha": 0.1, "ggx.f0": WHITE, "lambert.albedo": [0.5, 1.5, 0.5]}
        ),
        "Lambertian.albedo",
    ),
}


@pytest.mark.parametrize("case", INVALID)
def test_invalid_parameter_raises_naming_it(case):
    build, name = INVALID[case]
    with pytest.raises(ValueError, match=name.replace(".", r"\.")):
        build()


# (parameter, model with that parameter at `value`, the bound's value as given, which side)
BOUNDS = {
    "alpha-low": ("GGX.alpha_u", lambda v: brdf.GGX(v, np.float32(4.0)), np.float32(1e-4), -1),
    "alpha-high": ("GGX.alpha_v", lambda v: brdf.GGX(np.float32(1e-4), v), np.float32(4.0), 1),
    "alpha-float64-input": ("Beckmann.alpha_u", lambda v: brdf.Beckmann(v), 1e-4, -1),
    "exponent-low": ("Phong.exponent", lambda v: brdf.Phong(WHITE, v), np.float32(1e-3), -1),
    "exponent-high": ("BlinnPhong.exponent",
                      lambda v: brdf.BlinnPhong(np.zeros(3, np.float32), v), 1e6, 1),
    "ior-low": ("Conductor.eta",
                lambda v: brdf.GGX(0.3, fresnel=brdf.Conductor(np.full(3, v, np.float32),
                                                               np.full(3, 50.0, np.float32))),
                np.float32(1e-7), -1),
    "ior-high": ("Conductor.eta",
                 lambda v: brdf.GGX(0.3, fresnel=brdf.Conductor(np.full(3, v, np.float32),
                                                                np.full(3, 50.0, np.float32))),
                 np.float32(1e7), 1),
    "k-high": ("Conductor.k",
               lambda v: brdf.GGX(0.3, fresnel=brdf.Conductor(np.full(3, 1.0, np.float32),
                                                              np.full(3, v, np.float32))),
               np.float32(1e7), 1),
}


@pytest.mark.parametrize("case", BOUNDS)
def test_documented_bounds_are_valid_in_float32(case, rng):
    """A value at a documented bound, rounded to float32, is accepted (float32(1e-4) is just
    below 1e-4), kept as given, and evaluates to finite values; the next float32 beyond it
    is refused, naming the parameter."""
    name, build, bound, side = BOUNDS[case]
    model = build(bound)
    field = name.split(".")[1]
    holder = model.fresnel if name.startswith("Conductor") else model
    np.testing.assert_array_equal(np.asarray(getattr(holder, field)), np.float32(bound))
    f, pdf = eval_pdf_eager(model, random_hemisphere(rng, 256), random_hemisphere(rng, 256))
    assert np.all(np.isfinite(np.asarray(f))) and np.all(np.asarray(f) >= 0)
    assert np.all(np.isfinite(np.asarray(pdf)))
    beyond = np.nextafter(np.float32(bound), np.float32(side * np.inf))
    with pytest.raises(ValueError, match=re.escape(f"'{name}'")):
        build(beyond)


@pytest.mark.parametrize("name", ["ggx-conductor", "beckmann-conductor"])
def test_conductor_models_build_on_every_edge_of_their_box(name, rng):
    """A fit can end anywhere in `[0, 1]` for the reflectivity and the edge tint (on a bound
    included): the model builds there, concretely, and evaluates to finite values. A bright
    metal with its edge tint at 0 has `eta = (1 + √r) / (1 - √r)`, 78 at `r = 0.95`."""
    spec = brdf.get_model(name)
    wi, wo = random_hemisphere(rng, 64), random_hemisphere(rng, 64)
    for r in (0.0, 0.5, 0.95, 0.999, 1.0):
        for g in (0.0, 0.5, 1.0):
            model = spec(alpha=np.float32(0.2), reflectivity=np.full(3, r, np.float32),
                         edge_tint=np.full(3, g, np.float32))
            f, _ = eval_pdf_eager(model, wi, wo)
            assert np.all(np.isfinite(np.asarray(f))), (r, g)


def test_sum_needs_two_lobes():
    with pytest.raises(ValueError, match="at least two lobes"):
        brdf.Sum(brdf.Lambertian(WHITE))


@pytest.mark.parametrize("name", [*brdf.model_names(), "ggx+lambert", "lambert+blinn-phong"])
def test_registry_names_build_working_models(name, rng):
    spec = brdf.get_model(name)
    assert spec.name == name
    model = spec(**spec.defaults())
    assert isinstance(model, brdf.AbstractBRDF)
    assert spec.num_params == sum(int(np.prod(p.shape)) for p in spec.params)
    f, pdf = eval_pdf_eager(model, random_hemisphere(rng, 64), random_hemisphere(rng, 64))
    assert np.all(np.isfinite(f)) and np.all(np.asarray(f) >= 0) and np.any(np.asarray(pdf) > 0)


def test_registry_sum_prefixes_parameters():
    spec = brdf.get_model("ggx+lambert")
    assert [p.name for p in spec.params] == ["ggx.alpha", "ggx.f0", "lambert.albedo"]
    model = spec(**spec.defaults())
    assert isinstance(model, brdf.Sum)
    assert [type(lobe) for lobe in model.lobes] == [brdf.GGX, brdf.Lambertian]


@pytest.mark.parametrize(
    "name, message",
    [
        ("glossy", r"unknown model 'glossy'.*known lobes: lambert"),
        ("ggx+lamberd", r"unknown model 'lamberd' in 'ggx\+lamberd'"),
        ("ggx+ggx", "repeats a lobe"),
    ],
)
def test_registry_unknown_names_are_clear_errors(name, message):
    with pytest.raises(ValueError, match=message):
        brdf.get_model(name)


def test_registry_reports_missing_and_unknown_parameters():
    with pytest.raises(ValueError, match=r"missing parameters \['f0'\], unknown \['beta'\]"):
        brdf.get_model("ggx")(alpha=0.1, beta=1.0)


@pytest.mark.parametrize("name", [None, 3, ["ggx"]])
def test_registry_names_must_be_strings(name):
    with pytest.raises(TypeError, match="model name: expected a string such as 'ggx\\+lambert'"):
        brdf.get_model(name)


@pytest.mark.parametrize(
    "params, message",
    [
        ('{"f0": [1, 2]}', r"parameter 'f0' must be a number or 3 numbers, got shape \(2,\)"),
        ('{"f0": "red"}', "parameter 'f0' = 'red' is not a number"),
        ('{"alpha": 0}', r"model 'ggx': parameter 'GGX.alpha_u' = 0.0 is outside its domain"),
        ("[0.1]", "parameters must be a JSON object"),
        ('{"alpha": 0.1', "parameters are not valid JSON"),
    ],
)
def test_registry_parameters_from_json_are_plain_errors(params, message):
    with pytest.raises(ValueError, match=message):
        brdf.get_model("ggx").from_json(params)


# --------------------------------------------------------------------------------------
# Gradients
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", CASES)
def test_gradients_match_finite_differences(name, rng):
    """Reverse-mode gradients of `eval` with respect to every parameter and to both
    directions (`wi` unit, `wo` not: both branches of `frame.normalize`) agree with central
    differences, in float64, near the mirror configuration where every lobe is non-zero."""
    wo = random_hemisphere(rng, 8, grazing_fraction=0.0)
    wi = wo * np.array([-1.0, -1.0, 1.0]) + rng.normal(scale=0.02, size=wo.shape)
    wi[:, 2] = np.abs(wi[:, 2])
    wi /= np.linalg.norm(wi, axis=1, keepdims=True)
    with jax.enable_x64(True):
        params, static = eqx.partition(cast_model(CASES[name](), jnp.float64), eqx.is_inexact_array)

        def fn(params, wi, wo):
            return eqx.combine(params, static).eval(wi, wo)

        args = (params, jnp.asarray(wi), jnp.asarray(0.6 * wo))
        assert np.all(np.asarray(fn(*args)) > 0)
        check_grads(fn, args, order=1, modes=("rev",), eps=1e-6, rtol=1e-5)
