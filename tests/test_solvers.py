"""Every solver of `fitting.solvers.SOLVERS` through the one `fit` interface, each stage
against the true values of a GGX conductor (Mitsuba's `roughconductor`, copper, α 0.3):
noise-free samples, fitted by `ggx` (Schlick Fresnel), whose `f0` is then the conductor's
reflectance at normal incidence.

The nlopt solvers are followed by an `lm` polish (to convergence after a global stage, one
step after a local one), which alone would recover the truth from a stage that did nothing;
so the nlopt stage's own result, the polish's starting point, is tested on its own:

- **local stages** (`bobyqa`, `lbfgs`) and `mlsl-lds` (a global method whose local searches
  are L-BFGS) converge by themselves: α within 1 % of the truth (the Schlick model's bias
  against the exact conductor Fresnel is 0.6 %), `f0` within 1 % of copper's normal
  reflectance, the loss within 0.1 % of the converged `lm` fit's.
- **derivative-free global stages** (`direct-l`, `crs2-lm`, `isres`; `NLOPT_MAXEVAL`
  evaluations from the default start, α 0.1, which is 67 % off) land in the optimum's basin,
  where the polish converges: α within 5 % of the truth and the loss at least 10 times below
  that of the start; they stop short of the last digits, which is why they are polished.
- after the polish, and for the JAX and optimistix solvers (no polish), the fit is
  converged: α and `f0` within 1 %, the loss within 1 % of the `lm` fit's.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from brdf.mitsuba.presets import conductor_preset
from fitting import fitter, measure_eval, plans
from fitting.fitter import fit
from fitting.losses import all_losses
from fitting.parametrize import Parametrization
from fitting.solvers import SOLVERS

ALPHA = 0.3
MATERIAL = "Cu"
PARAM = Parametrization.of("ggx")
CONVERGED_STAGES = ("bobyqa", "lbfgs", "mlsl-lds")
NLOPT = sorted(name for name, info in SOLVERS.items() if info.library == "nlopt")
COMPILED = sorted(name for name, info in SOLVERS.items() if info.library != "nlopt")


@pytest.fixture(scope="module")
def samples():
    bsdf = {"type": "roughconductor", "distribution": "ggx", "alpha": ALPHA,
            "material": MATERIAL}
    return measure_eval(bsdf, plans.uniform(1000, seed=7))


@pytest.fixture(scope="module")
def true_f0():
    return np.asarray(conductor_preset(MATERIAL).normal_reflectance())


@pytest.fixture(scope="module")
def reference(samples):
    return fit("ggx", samples, loss="log", solver="lm", starts=1)


def log_loss(samples, y) -> float:
    """The `log` loss of `ggx` at the unconstrained point `y` on `samples`."""
    f32 = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731
    model = PARAM.build(f32(y))
    value = model.eval(f32(samples.wi), f32(samples.wo))
    losses = all_losses(value, f32(samples.value), f32(samples.wi[:, 2]), f32(samples.weight))
    return float(losses["log"])


def assert_converged(result, reference, true_f0):
    assert np.isfinite(result.value), result.summary()
    assert result.params["alpha"] == pytest.approx(ALPHA, rel=0.01), result.summary()
    np.testing.assert_allclose(result.params["f0"], true_f0, rtol=0.01, err_msg=result.summary())
    assert result.value <= reference.value * 1.01, result.summary()


@pytest.mark.parametrize("solver", COMPILED)
def test_jax_and_optimistix_solvers_recover_a_ggx_conductor(solver, samples, reference,
                                                           true_f0):
    result = fit("ggx", samples, loss="log", solver=solver, starts=2, seed=1)
    assert_converged(result, reference, true_f0)
    assert result.solver == solver


@pytest.mark.parametrize("solver", NLOPT)
def test_each_nlopt_stage_on_its_own_then_polished(solver, samples, reference, true_f0,
                                                   monkeypatch):
    polish_starts = []
    polish = fitter.run_lsq

    def recording_polish(settings, y0s, data):
        polish_starts.append(np.array(y0s))
        return polish(settings, y0s, data)

    monkeypatch.setattr(fitter, "run_lsq", recording_polish)
    result = fit("ggx", samples, loss="log", solver=solver, starts=2, seed=1)
    assert_converged(result, reference, true_f0)  # polished
    assert result.solver == solver
    assert len(polish_starts) == 1 and polish_starts[0].shape == (1, 1, PARAM.size)
    stage = polish_starts[0][0, 0]
    natural = PARAM.split(np.asarray(PARAM.natural(jnp.asarray(stage))))
    loss = log_loss(samples, stage)
    summary = f"{solver} stage: α {float(natural['alpha']):.5f}, f0 {natural['f0']}, loss {loss:.4g}"
    if solver in CONVERGED_STAGES:
        assert natural["alpha"] == pytest.approx(ALPHA, rel=0.01), summary
        np.testing.assert_allclose(natural["f0"], true_f0, rtol=0.01, err_msg=summary)
        assert loss <= reference.value * 1.001, summary
    else:
        start = fitter.initial_points(PARAM, 1, seed=1)[0]
        assert natural["alpha"] == pytest.approx(ALPHA, rel=0.05), summary
        assert loss * 10 <= log_loss(samples, start), summary
