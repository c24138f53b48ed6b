"""Fitting: parameter recovery, noisy data, hard cases, batching, selection and files.

Sample sets are kept small (a few thousand pairs) and share one padded size class, so that
each model compiles its solve once for the whole file.
"""

from __future__ import annotations

import json
import math

import equinox as eqx
import numpy as np
import pytest

from brdf import get_model
from brdf.mitsuba.interop import wrap
from brdf.mitsuba.presets import conductor_preset
from fitting import Samples, measure_eval, plans
from fitting.fitter import fit, fit_batch, size_class
from fitting.result import FitResult, load_results, save_results
from fitting.select import information_criteria, select_model
from fitting.usd_export import input_to_param, param_to_input, write_material_layer

COUNT = 3000
SIZE = size_class(COUNT)  # every set below pads to this size: one compile per model
ALPHAS = (0.01, 0.05, 0.2, 0.6)


@eqx.filter_jit
def _eval(model, wi, wo):
    return model.eval(wi, wo)


def own_samples(name: str, plan: plans.Plan | None = None, **params) -> Samples:
    """Noise-free samples of one of our registry models on `plan` (uniform by default)."""
    plan = plan or plans.uniform(COUNT, seed=1)
    model = get_model(name)(**params)
    value = np.asarray(_eval(model, plan.wi.astype(np.float32), plan.wo.astype(np.float32)))
    return Samples(plan.wi, plan.wo, value, plan.weight, {"source": name})


def roughconductor(distribution: str, alpha: float, material: str = "Au") -> dict:
    return {"type": "roughconductor", "distribution": distribution, "alpha": alpha,
            "material": material}


def mitsuba_samples(bsdf: dict, alpha: float) -> Samples:
    """`eval`-mode samples; the sharpest lobe (alpha 0.01) uses the specular-focused plan."""
    if alpha <= 0.02:
        from brdf.mitsuba.interop import load_bsdf

        plan = plans.specular(load_bsdf(bsdf), COUNT, seed=2)
    else:
        plan = plans.uniform(COUNT, seed=2)
    return measure_eval(bsdf, plan)


@pytest.mark.parametrize("distribution", ["ggx", "beckmann"])
def test_recovers_roughconductor_alpha_and_normal_reflectance(distribution):
    """Mitsuba `roughconductor` (Au) at alpha 0.01 ... 0.6, all fitted in one batched solve
    by the matching conductor model: alpha within 1 % and the reflectance at normal incidence
    within 1 % (relative, every channel)."""
    sets = [mitsuba_samples(roughconductor(distribution, a), a) for a in ALPHAS]
    results = fit_batch(f"{distribution}-conductor", sets, loss="log", starts=8, size=SIZE)
    true_r0 = np.asarray(conductor_preset("Au").normal_reflectance())
    for alpha, r in zip(ALPHAS, results, strict=True):
        assert r.converged, r.summary()
        assert r.params["alpha"] == pytest.approx(alpha, rel=0.01), r.summary()
        np.testing.assert_allclose(r.params["reflectivity"], true_r0, rtol=0.01,
                                   err_msg=r.summary())
        assert r.batch_size == len(ALPHAS)


@pytest.mark.parametrize("name", ["phong", "blinn-phong"])
def test_recovers_own_lobes_with_exponents_1_to_1e4(name):
    exponents = (1.0, 10.0, 100.0, 1e3, 1e4)
    sets = []
    for n in exponents:
        model = get_model(name)(ks=np.array([0.7, 0.5, 0.3]), exponent=n)
        plan = plans.specular(wrap(model), COUNT, seed=3) if n >= 100 else None
        sets.append(own_samples(name, plan, ks=[0.7, 0.5, 0.3], exponent=n))
    results = fit_batch(name, sets, loss="log", starts=2, size=SIZE)
    for n, r in zip(exponents, results, strict=True):
        assert r.params["exponent"] == pytest.approx(n, rel=0.01), r.summary()
        np.testing.assert_allclose(r.params["ks"], [0.7, 0.5, 0.3], rtol=0.01)


def test_recovers_ggx_plus_lambert():
    truth = {"ggx.alpha": 0.15, "ggx.f0": [0.05, 0.05, 0.05], "lambert.albedo": [0.6, 0.3, 0.1]}
    r = fit("ggx+lambert", own_samples("ggx+lambert", **truth), loss="log", starts=2, size=SIZE)
    assert r.params["ggx.alpha"] == pytest.approx(0.15, rel=0.01)
    np.testing.assert_allclose(r.params["lambert.albedo"], truth["lambert.albedo"], rtol=0.01)
    # every loss is reported, whichever one was optimised
    assert set(r.losses) == {"l2cos", "log", "rel", "cbrt"}
    assert all(v < 1e-8 for v in r.losses.values())


def test_noisy_image_samples_recover_ggx_alpha_within_5_percent():
    from fitting import measure_image

    bsdf = roughconductor("ggx", 0.2)
    measurement = measure_image(bsdf, lights=4, resolution=48, spp=64, seed=0, progress=False)
    r = fit("ggx-conductor", measurement.samples, loss="log", starts=4)
    assert r.params["alpha"] == pytest.approx(0.2, rel=0.05), r.summary()
    assert r.losses["log"] > 0  # the render's noise remains


def test_smooth_plastic_gives_a_finite_diffuse_fit():
    """Mitsuba's smooth `plastic`: its specular lobe is a delta, invisible to samples; what
    remains is the diffuse base, which `lambert` fits without NaN."""
    samples = measure_eval({"type": "plastic", "diffuse_reflectance": {
        "type": "rgb", "value": [0.5, 0.3, 0.2]}}, plans.uniform(COUNT, seed=4))
    r = fit("lambert", samples, loss="log", starts=2, size=SIZE)
    assert r.converged
    assert all(math.isfinite(v) for v in r.params["albedo"])
    assert all(0 < v < 1 for v in r.params["albedo"])


@pytest.mark.parametrize("name", ["beckmann", "blinn-phong"])
def test_model_mismatch_converges_and_reports_its_error(name):
    data = own_samples("ggx", alpha=0.2, f0=[0.9, 0.6, 0.3])
    r = fit(name, data, loss="log", starts=2, size=SIZE)
    assert r.converged, r.summary()
    assert all(np.isfinite(np.ravel(v)).all() for v in r.params.values())
    assert 1e-8 < r.losses["log"] < 1.0  # a real, finite mismatch error


def test_degenerate_inputs():
    base = own_samples("lambert", albedo=[0.5, 0.5, 0.5])
    zero = Samples(base.wi, base.wo, np.zeros_like(base.value), base.weight, {"source": "z"})
    with pytest.raises(ValueError, match="all sample values are zero"):
        fit("lambert", zero)
    one = Samples(base.wi[:1], base.wo[:1], base.value[:1], base.weight[:1], {"source": "1"})
    r = fit("ggx", one, size=SIZE, starts=2)
    assert any(f.startswith("underdetermined") for f in r.flags)
    assert all(np.isfinite(np.ravel(v)).all() for v in r.params.values())
    n = 50
    same = Samples(np.repeat(base.wi[:1], n, 0), np.repeat(base.wo[:1], n, 0),
                   np.repeat(base.value[:1], n, 0), np.full(n, 0.1), {"source": "same"})
    r = fit("ggx", same, size=SIZE, starts=2)
    assert any(f.startswith("underdetermined") for f in r.flags)
    assert math.isinf(r.uncertainty["alpha"])
    assert all(np.isfinite(np.ravel(v)).all() for v in r.params.values())


def test_nlopt_global_stage_finds_the_optimum_a_local_start_misses():
    """A two-lobe metal (sharp GGX + broad Beckmann): Levenberg-Marquardt from the default
    start (both alphas 0.1) settles in a local minimum where both lobes are sharp; nlopt's
    DIRECT-L (then polished) finds the true parameters."""
    truth = {"ggx.alpha": 0.03, "ggx.f0": [0.9, 0.1, 0.1],
             "beckmann.alpha": 0.6, "beckmann.f0": [0.1, 0.1, 0.9]}
    data = own_samples("ggx+beckmann", **truth)
    local = fit("ggx+beckmann", data, loss="log", solver="lm", starts=1, size=SIZE)
    best = fit("ggx+beckmann", data, loss="log", solver="direct-l", starts=1, size=SIZE)
    assert local.value > 1e-4
    assert best.value < 1e-10
    assert best.params["beckmann.alpha"] == pytest.approx(0.6, rel=0.01)


def test_batch_matches_single_fits_and_compiles_once():
    sets = [own_samples("lambert", albedo=[a, 0.5, 0.2]) for a in (0.2, 0.4, 0.8)]
    batch = fit_batch("lambert", sets, starts=2, size=SIZE)
    again = fit_batch("lambert", sets, starts=2, size=SIZE)
    assert again[0].time_compile == 0.0
    # a different number of sets of this size runs the same compiled group solve
    more = fit_batch("lambert", sets + sets[:2], starts=2, size=SIZE)
    assert more[0].time_compile == 0.0
    for s, b, m in zip(sets, batch, more, strict=False):
        single = fit("lambert", s, starts=2, size=SIZE)
        assert single.time_compile == 0.0
        np.testing.assert_allclose(single.params["albedo"], b.params["albedo"], rtol=1e-5)
        np.testing.assert_allclose(m.params["albedo"], b.params["albedo"], rtol=1e-5)


def test_small_sets_run_vectorised_in_padded_groups():
    """20 sets of 256 samples: groups of 16 side by side (`lanes_for`), the last group
    padded; every set gets the result its own fit gives."""
    from fitting.compiled_solve import lanes_for

    albedos = np.linspace(0.1, 0.9, 20)
    sets = [own_samples("lambert", plans.uniform(256, seed=4), albedo=[a, 0.3, 0.6])
            for a in albedos]
    assert lanes_for(size_class(256) * 2, len(sets)) == 16
    batch = fit_batch("lambert", sets, starts=2)
    for i in (0, 15, 16, 19):
        single = fit("lambert", sets[i], starts=2)
        np.testing.assert_allclose(batch[i].params["albedo"], single.params["albedo"],
                                   rtol=1e-5)
        np.testing.assert_allclose(batch[i].params["albedo"], [albedos[i], 0.3, 0.6],
                                   rtol=1e-3)


def test_fit_result_json_round_trip(tmp_path):
    r = fit("lambert", own_samples("lambert", albedo=[0.3, 0.3, 0.3]), starts=2, size=SIZE)
    assert FitResult.from_json(r.to_json()) == r
    save_results([r, r], tmp_path / "fits.json")
    assert load_results(tmp_path / "fits.json") == [r, r]
    np.testing.assert_allclose(np.asarray(r.brdf().albedo), 0.3, rtol=1e-4)


@pytest.mark.parametrize("level", [1e30, 1e300, 1e-300])
def test_values_out_of_the_models_range_are_scaled_and_reported(level):
    """Values whose float32 solve would overflow or underflow are fitted as `value / scale`
    (a power of two), the scale reported; the status is that of a real, finite fit."""
    from fitting.fitter import data_scale

    base = own_samples("lambert", albedo=[0.5, 0.4, 0.3])
    far = Samples(base.wi, base.wo, base.value * level, base.weight, {"source": "far"})
    scale = data_scale(far)
    assert scale != 1.0 and math.log2(scale) == round(math.log2(scale))
    r = fit("lambert", far, starts=2, size=SIZE)
    assert r.scale == scale and r.converged and not r.failed
    assert all(math.isfinite(v) for v in r.losses.values())
    np.testing.assert_allclose(np.asarray(r.params["albedo"]) * scale,
                               np.array([0.5, 0.4, 0.3]) * level, rtol=1e-4)
    assert data_scale(base) == 1.0 and fit("lambert", base, starts=2, size=SIZE).scale == 1.0


def test_a_non_finite_optimised_loss_is_a_failed_fit():
    r = fit("lambert", own_samples("lambert", albedo=[0.3, 0.3, 0.3]), starts=2, size=SIZE)
    assert not r.failed
    r.losses[r.loss] = math.inf
    assert r.failed
    r.losses[r.loss], r.status = 1e-3, "failed"
    assert r.failed


@pytest.mark.parametrize("options, message", [
    ({"starts": 0}, "starts: must be a positive integer, got 0"),
    ({"starts": 2.5}, "starts: must be a positive integer"),
    ({"max_steps": -1}, "max_steps: must be a positive integer"),
])
def test_fit_options_are_validated(options, message):
    with pytest.raises(ValueError, match=message):
        fit("lambert", own_samples("lambert", albedo=[0.3, 0.3, 0.3]), **options)
    with pytest.raises(ValueError, match="sample_sets: nothing to fit"):
        fit_batch("lambert", [])


def test_strict_json_restores_non_finite_numbers(tmp_path):
    r = fit("lambert", own_samples("lambert", albedo=[0.3, 0.3, 0.3]), starts=2, size=SIZE)
    r.uncertainty["albedo"] = [math.inf, 0.1, math.nan]
    r.losses["rel"] = -math.inf
    d = json.loads(r.to_json(), parse_constant=lambda c: pytest.fail(f"non-standard {c}"))
    assert d["uncertainty"]["albedo"] == [None, 0.1, None] and d["losses"]["rel"] is None
    assert d["nonfinite"] == {"/uncertainty/albedo/0": "inf", "/uncertainty/albedo/2": "nan",
                              "/losses/rel": "-inf"}
    back = FitResult.from_json(r.to_json())
    assert math.isinf(back.uncertainty["albedo"][0]) and math.isnan(back.uncertainty["albedo"][2])
    assert back.losses["rel"] == -math.inf and back.params == r.params
    save_results([r], tmp_path / "f.json")
    assert "Infinity" not in (tmp_path / "f.json").read_text()


def test_selection_prefers_the_simplest_good_enough_model():
    data = own_samples("lambert", albedo=[0.5, 0.4, 0.3])
    sel = select_model(data, ["ggx+lambert", "lambert"], loss="log", starts=2, size=SIZE)
    assert sel.best.model == "lambert"
    table = sel.to_dict()
    assert {row["model"] for row in table["rows"]} == {"ggx+lambert", "lambert"}
    assert all(math.isfinite(row["aic"]) and math.isfinite(row["bic"]) for row in table["rows"])
    aic, bic = information_criteria(0.01, 4, 300)
    assert bic > aic  # ln(300) > 2


def test_usd_material_layer(tmp_path):
    from pxr import Usd, UsdShade

    truth = {"ggx.alpha": 0.15, "ggx.f0": [0.05, 0.05, 0.05], "lambert.albedo": [0.6, 0.3, 0.1]}
    r = fit("ggx+lambert", own_samples("ggx+lambert", **truth), loss="log", starts=2, size=SIZE)
    path = write_material_layer({"red plastic": r}, tmp_path / "fitted.usda")
    stage = Usd.Stage.Open(str(path))
    shader = UsdShade.Shader(stage.GetPrimAtPath("/Materials/red_plastic/Shader"))
    assert shader.GetIdAttr().Get() == "brdf:ggx+lambert"
    values = {input_to_param(i.GetFullName()): i.Get() for i in shader.GetInputs()}
    assert values["ggx.alpha"] == pytest.approx(r.params["ggx.alpha"])
    np.testing.assert_allclose(values["lambert.albedo"], r.params["lambert.albedo"], rtol=1e-6)
    assert param_to_input("ggx.alpha") == "ggx:alpha"
    material = UsdShade.Material(stage.GetPrimAtPath("/Materials/red_plastic"))
    assert material.GetSurfaceOutput().HasConnectedSource()


def test_parametrization_maps_on_the_host_and_in_the_solve():
    """`pack` (NumPy, float64) and the traceable `natural` are inverse maps; `split` rebuilds
    the parameter dict; `on_bound` reads the unconstrained vector."""
    import jax.numpy as jnp

    from fitting.parametrize import Parametrization

    param = Parametrization.of("ggx+lambert")
    natural = {"ggx.alpha": 0.3, "ggx.f0": [0.9, 0.5, 0.2], "lambert.albedo": [0.1, 0.2, 0.7]}
    y = param.pack(natural)
    assert isinstance(y, np.ndarray) and y.dtype == np.float64 and y.shape == (7,)
    back = param.split(np.asarray(param.natural(jnp.asarray(y, jnp.float32))))
    for name, value in natural.items():
        np.testing.assert_allclose(back[name], value, rtol=1e-5, err_msg=name)
    assert back["ggx.f0"].shape == (3,) and back["ggx.alpha"].shape == ()
    lo, hi = param.natural_bounds()
    np.testing.assert_array_equal(lo, [1e-4, 0, 0, 0, 0, 0, 0])
    np.testing.assert_array_equal(hi, [4, 1, 1, 1, 1, 1, 1])
    assert param.on_bound(y) == []
    stuck = param.pack({**natural, "ggx.alpha": 1e-4, "lambert.albedo": [0.1, 1.0, 0.7]})
    assert param.on_bound(stuck) == ["ggx.alpha", "lambert.albedo[1]"]
