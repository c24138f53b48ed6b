"""The comparison's parts on their own: paired errors and their bounds, the selection rule,
metrics at any brightness, caches that cannot lie, and materials with nothing to fit.

No renders here: the statistics are checked on synthetic batches with a known bias (fixed
NumPy seeds, assertions on coverage rates with a margin far wider than their spread).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from conftest import ROOT

from renderer.compare.cache import Cache, content_key, stage_fingerprint
from renderer.compare.selection import CandidateDecision, Status, choice, rank
from renderer.statistics import metrics
from renderer.statistics.errors import Decision, relative_error, relative_error_to

SHAPE = (16, 16, 3)


def _batches(rng, bias, batches=6, noise=0.3, shared=True):
    """Truth and candidate batches: the candidate is the truth scaled by `1 + bias`, with
    noise mostly shared (common random numbers) or independent."""
    base = rng.uniform(0.5, 1.5, SHAPE)
    noise_t = rng.normal(0, noise, (batches, *SHAPE))
    noise_c = noise_t if shared else rng.normal(0, noise, (batches, *SHAPE))
    truth = base + noise_t
    candidate = base * (1 + bias) + noise_c * (1 + bias) + rng.normal(0, 0.05, truth.shape)
    return candidate, truth


@pytest.mark.parametrize("shared", [True, False])
@pytest.mark.parametrize("bias", [0.0, 0.03, 0.1])
def test_relative_error_is_unbiased_and_its_bounds_cover(bias, shared):
    rng = np.random.default_rng(1)
    estimates, covered = [], 0
    for _ in range(200):
        e = relative_error(*_batches(rng, bias, shared=shared), confidence=0.95)
        estimates.append(e.squared)
        covered += e.lower <= bias <= e.upper
    # E² is estimated without noise bias: its mean over 200 trials is within 10 % (plus a
    # floor for bias 0) of the true value, whatever the noise.
    assert abs(np.mean(estimates) - bias**2) < 0.1 * bias**2 + 2e-4
    assert covered >= 0.8 * 200  # two one-sided 95 % bounds: 90 % nominal


def test_an_exact_candidate_has_error_zero_and_decides_good():
    rng = np.random.default_rng(2)
    truth = rng.uniform(0, 1, (4, *SHAPE))
    e = relative_error(truth.copy(), truth)
    assert (e.value, e.lower, e.upper, e.squared_se) == (0.0, 0.0, 0.0, 0.0)
    assert e.decide(1e-6) is Decision.good


def test_decisions_follow_the_bounds():
    rng = np.random.default_rng(3)
    far = relative_error(*_batches(rng, 0.3))
    assert far.decide(0.05) is Decision.bad and far.decide(0.6) is Decision.good
    noisy = relative_error(*_batches(rng, 0.05, batches=3, noise=1.0, shared=False))
    assert noisy.decide(0.05) is Decision.undecided


def test_relative_error_is_scale_invariant_and_takes_a_region():
    rng = np.random.default_rng(4)
    c, t = _batches(rng, 0.1)
    mask = np.zeros(SHAPE[:2], bool)
    mask[:8] = True
    a, b = relative_error(c, t, mask), relative_error(c / 1e4, t / 1e4, mask)
    assert a.squared == pytest.approx(b.squared, rel=1e-9)
    # batches of expectation 1 against a fixed image of 1.2: E = 0.2 / 1.2
    noisy_ones = 1.0 + rng.normal(0, 0.3, (8, *SHAPE))
    fixed = np.full(SHAPE, 1.2)
    assert relative_error_to(noisy_ones, fixed).value == pytest.approx(1 / 6, rel=0.03)


@pytest.mark.parametrize("bad", [dict(batches=2), dict(confidence=1.2)])
def test_relative_error_rejects_too_few_batches_and_bad_levels(bad):
    rng = np.random.default_rng(5)
    c, t = _batches(rng, 0.1, batches=bad.get("batches", 4))
    with pytest.raises(ValueError):
        relative_error(c, t, confidence=bad.get("confidence", 0.95))


def _decision(model, verdict):
    rng = np.random.default_rng(0)
    e = relative_error(*_batches(rng, 0.0))
    return CandidateDecision(model=model, decision=Decision(verdict), image=e, region=None,
                             spp=16, pair_gain=1.0)


def test_the_cheapest_good_candidate_wins_and_undecided_ones_are_said():
    good, bad, undecided = Decision.good, Decision.bad, Decision.undecided
    assert Decision.combine([good, good]) is good
    assert Decision.combine([good, undecided]) is undecided
    assert Decision.combine([undecided, bad]) is bad
    assert rank(["ggx+lambert", "ggx", "lambert"]) == ["lambert", "ggx", "ggx+lambert"]
    assert rank(["ggx", "phong"], {"ggx": 10.0, "phong": 5.0}) == ["phong", "ggx"]
    chosen = choice("m", [_decision("lambert", "bad"), _decision("ggx", "good")])
    assert (chosen.model, chosen.status, chosen.label) == ("ggx", Status.decided, "ggx")
    hedged = choice("m", [_decision("lambert", "undecided"), _decision("ggx", "good")])
    assert (hedged.model, hedged.status, hedged.label) == ("ggx", Status.undecided, "ggx?")
    none = choice("m", [_decision("lambert", "bad"), _decision("ggx", "bad")])
    assert (none.model, none.status) == ("truth", Status.decided)
    assert all(d.message for d in Decision) and all(s.message for s in Status)


def test_metrics_keep_their_meaning_at_any_brightness():
    rng = np.random.default_rng(6)
    reference = rng.uniform(0.0, 2.0, (24, 24, 3)).astype(np.float32)
    test = (reference * rng.uniform(0.7, 1.3, reference.shape)).astype(np.float32)
    mask = np.zeros((24, 24), bool)
    mask[5:15, 3:20] = True
    bright = metrics.all_metrics(test, reference, {"r": mask})
    dim = metrics.all_metrics(test / 1e4, reference / 1e4, {"r": mask})
    for name in metrics.METRICS:
        assert dim[name] == pytest.approx(bright[name], rel=1e-4), name
        assert dim["regions"]["r"][name] == pytest.approx(bright["regions"]["r"][name],
                                                          rel=1e-4), name
    # a dim image's noise is an error, not a rounding to zero
    assert dim["rel_mse"] > 1e-3


def test_fingerprint_covers_every_layer_and_the_cache_recomputes_a_bad_file(tmp_path):
    root = tmp_path / "stage.usda"
    sub = tmp_path / "sub.usda"
    sub.write_text('#usda 1.0\ndef Xform "A" {\n    double3 xformOp:translate = (0, 0, 0)\n}\n')
    root.write_text('#usda 1.0\n(\n    subLayers = [@./sub.usda@]\n)\n' + "# pad\n" * 600)
    before = stage_fingerprint(root)
    sub.write_text(sub.read_text().replace("(0, 0, 0)", "(0, 0, 1)"))  # a sublayer edit
    after_sub = stage_fingerprint(root)
    root.write_text(root.read_text() + "# an edit far past the first 2048 bytes\n")
    after_root = stage_fingerprint(root)
    assert len({before, after_sub, after_root}) == 3
    assert content_key({"a": 1, "b": 2}) == content_key({"b": 2, "a": 1})

    cache = Cache(tmp_path / "cache")
    cache.store_arrays("kind", "k", image=np.ones((2, 2)))
    assert np.array_equal(cache.load_arrays("kind", "k")["image"], np.ones((2, 2)))
    path = cache.path("kind", "k", ".npz")
    path.write_bytes(path.read_bytes()[:40])  # truncated by a killed run
    with pytest.warns(UserWarning, match="does not load"):
        assert cache.load_arrays("kind", "k") is None
    assert not path.exists()
    assert not list((tmp_path / "cache").rglob("*.tmp"))


def test_a_black_material_is_kept_and_named(tmp_path):
    """A material whose ground truth reflects nothing has nothing to fit: it is skipped with
    its prim path, and the other materials are fitted."""
    from renderer.compare.material_fits import FitSettings, fit_materials
    from renderer.usd import load_stage

    scene = load_stage(ROOT / "scenes" / "glossy-corner.usda").scene
    records = list(scene.materials)
    records[0] = dataclasses.replace(records[0], mitsuba={
        "type": "diffuse", "reflectance": {"type": "rgb", "value": [0.0, 0.0, 0.0]}})
    outcome = fit_materials(records[:2], ["lambert"], Cache(tmp_path),
                            FitSettings(count=500, starts=1))
    assert records[0].name in outcome.skipped and "black" in outcome.skipped[records[0].name]
    assert set(outcome.fits) == {records[1].name} and not outcome.failed


def test_a_material_out_of_view_says_it_was_judged_by_the_image():
    from renderer.compare.report import _selection_html
    error = {"value": 0.02, "lower": 0.0, "upper": 0.04}
    selection = {"mode": "path", "tolerance": 0.05, "error": "pixel", "confidence": 0.95,
                 "materials": {
                     "/Looks/Gold": {"model": "lambert", "status": "decided", "candidates": [
                         {"model": "lambert", "decision": "good", "image": error,
                          "region": None, "spp": 32, "pair_gain": 68.7}]},
                     "/Looks/Copper": {"model": "ggx", "status": "decided", "candidates": [
                         {"model": "ggx", "decision": "good", "image": error,
                          "region": error, "spp": 32, "pair_gain": 5e4}]}}}
    table = _selection_html(selection, "Model selection")
    gold, copper = table.split("/Looks/Gold")[1].split("/Looks/Copper")
    assert "not in view: judged by its effect on the image" in gold
    assert "not in view" not in copper and "0.02 [0, 0.04]" in copper
