"""Verdicts that match the images: regions without the emitters in view, the per-pixel
relative error, local against global told as the light it misses, paired renders that share
their sampled directions, and shading costs timed in interleaved rounds.

The renders are of the Cornell box with its ceiling given a material of its own: the
ceiling light faces down, so the ceiling is lit only by interreflection, right behind a
light that the camera sees. They are small (16 × 16 pixels, 4 samples per batch) and made
once for the module; every assertion rests on bounds from independent batches, far from
their limits, so that it holds on any CPU.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from conftest import ROOT

from brdf import Lambertian
from renderer import trace
from renderer.compare import cost as cost_mod
from renderer.compare.local_global import judge, local_against_global
from renderer.compare.paired import PairedRenders
from renderer.compare.regions import pixel_regions
from renderer.compare.selection import ErrorSettings, Status, decide, select_materials
from renderer.scene import MaterialLayout
from renderer.statistics.errors import (
    Decision,
    missed_share,
    pair_gain,
    pixel_weights,
    relative_error,
)
from renderer.usd import load_stage

SIZE, SPP, BATCHES = 16, 4, 6
CEILING = "/World/Looks/CeilingWhite"
GLOSSY = "/World/Looks/GlossyWhite"
LIGHT = "/World/CeilingLight"


def _ceiling_stage(tmp_path):
    """cornell-glossy.usda with the ceiling bound to a copy of `White` of its own."""
    text = (ROOT / "scenes" / "cornell-glossy.usda").read_text()
    start = text.index('        def Material "White"')
    end = text.index('        def Material "Red"')
    copy = text[start:end].replace('"White"', '"CeilingWhite"').replace(
        "/World/Looks/White/", "/World/Looks/CeilingWhite/")
    text = text[:end] + copy + text[end:]
    ceiling = text.index('def Mesh "Ceiling"')
    binding = text.index("</World/Looks/White>", ceiling)
    text = text[:binding] + f"<{CEILING}>" + text[binding + len("</World/Looks/White>"):]
    path = tmp_path / "ceiling.usda"
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def box(tmp_path_factory):
    """The scene, its regions, and paired renders sharing the truth's samples and not."""
    path = _ceiling_stage(tmp_path_factory.mktemp("verdicts"))
    scene = load_stage(path).scene
    tree = trace.build(scene.geometry)
    swap = {GLOSSY: Lambertian(np.array([0.6, 0.6, 0.65], np.float32))}
    layout = MaterialLayout.of([[r.model for r in scene.materials],
                                [swap.get(r.name, r.model) for r in scene.materials]])
    scene = dataclasses.replace(scene, layout=layout)
    regions = pixel_regions(scene, tree, SIZE, SIZE)

    def renders(share, seed=0):
        return PairedRenders(scene, tree, width=SIZE, height=SIZE, spp_per_batch=SPP,
                             seed=seed, max_depth=3, share_samples=share)

    return scene, regions, swap, renders(True), renders(False), renders(True, seed=7919)


def test_the_light_in_view_is_its_own_region(box):
    scene, regions, *_ = box
    light = regions.lights[LIGHT]
    assert light.sum() > 0 and regions.emitters == light.sum()
    assert not np.any(light & regions.image)
    for mask in regions.materials.values():
        assert not np.any(mask & light)
    assert CEILING in regions.materials  # seen around the light
    covered = sum(m.astype(int) for m in regions.materials.values()) + light
    assert covered.max() == 1  # every pixel in one region at most


def test_a_visible_dome_is_its_own_region():
    """Under every light type: the sky seen past the objects is the dome's region, the
    light shapes in view are theirs, and no pixel is in two regions."""
    scene = load_stage(ROOT / "scenes" / "light-types.usda").scene
    regions = pixel_regions(scene, trace.build(scene.geometry), SIZE, SIZE)
    dome = scene.light_names["dome"][0]
    assert regions.lights[dome].sum() > 0
    covered = sum(m.astype(int) for m in [*regions.materials.values(),
                                          *regions.lights.values()])
    assert covered.max() == 1
    assert regions.emitters == sum(int(m.sum()) for m in regions.lights.values())
    assert not np.any(regions.image & (covered - sum(
        m.astype(int) for m in regions.materials.values()) > 0))


def test_a_surface_lit_only_by_interreflection_scores_one_in_direct(box):
    """Under `direct` the ceiling is black: E = 1 and all of its light is missed, however
    bright the light next to it; the white walls and floor miss a bounded share too."""
    _, regions, _, shared, _, held = box
    reference = held.batches("path", "truth", {}, BATCHES).mean(axis=0)  # independent seeds
    for weights in (pixel_weights(reference, regions.image), None):
        settings = ErrorSettings(tolerance=0.05, confidence=0.95, weights=weights)
        verdicts = local_against_global(shared, ("direct", "path"), regions, settings,
                                        batches=BATCHES, max_batches=BATCHES)["direct"]
        ceiling = verdicts.regions[CEILING]
        assert 0.9 < ceiling.error.lower <= ceiling.error.upper < 1.1
        assert ceiling.missed.lower > 0.9
        assert ceiling.verdict == "needs global illumination"
        white = verdicts.regions["/World/Looks/White"]
        assert white.decision is Decision.bad and white.missed.lower > 0.05
        assert verdicts.image.decision is not Decision.good


def test_a_brighter_light_in_view_changes_no_verdict(box):
    """The emitter pixels of every render (and of the reference) made 1000 times brighter:
    every local-against-global error and every candidate's error stay the same."""
    _, regions, swap, shared, _, held = box
    light = ~regions.image
    brighter = lambda images: np.where(light[..., None], images * 1000.0, images)  # noqa: E731
    path = shared.batches("path", "truth", {}, BATCHES)
    direct = shared.batches("direct", "truth", {}, BATCHES)
    candidate = shared.batches("path", "swap", swap, BATCHES)
    reference = held.batches("path", "truth", {}, BATCHES).mean(axis=0)
    for error in ("pixel", "energy"):
        results = []
        for scale in (lambda x: x, brighter):
            weights = pixel_weights(scale(reference), regions.image) if error == "pixel" else None
            settings = ErrorSettings(tolerance=0.05, confidence=0.95, weights=weights)
            lg = judge("direct", scale(direct), scale(path), regions, settings, BATCHES * SPP)
            pick = decide("lambert", scale(candidate), scale(path), regions.judged(GLOSSY),
                          regions.image, settings, BATCHES * SPP)
            results.append(([(p.decision, p.error.squared) for p in lg.parts()],
                             (pick.decision, pick.image.squared, pick.region.squared)))
        assert results[0] == results[1], error


def test_shared_samples_are_unbiased_and_reduce_the_variance(box):
    """The candidate rendered with the truth's samples against the candidate rendered with
    its own (independent seeds): the same expected image within bounds, in every region;
    and the pair's variance far below two independent renders'."""
    _, regions, swap, shared, own, _ = box
    a = shared.batches("path", "swap", swap, BATCHES)
    b = own.batches("path", "swap", swap, BATCHES)
    independent = PairedRenders(own.scene, own.tree, width=SIZE, height=SIZE,
                                spp_per_batch=SPP, seed=104729, max_depth=3,
                                share_samples=False).batches("path", "swap", swap, BATCHES)
    for mask in [regions.image, *regions.materials.values()]:
        sa = a[:, mask].sum(axis=(1, 2))
        sb = independent[:, mask].sum(axis=(1, 2))
        z = (sa.mean() - sb.mean()) / np.sqrt(sa.var(ddof=1) / BATCHES
                                              + sb.var(ddof=1) / BATCHES)
        assert abs(z) < 4.5, z
    truth_shared = shared.batches("path", "truth", {}, BATCHES)
    truth_own = own.batches("path", "truth", {}, BATCHES)
    region = regions.materials[GLOSSY]
    gain_shared = pair_gain(a, truth_shared, region)
    gain_own = pair_gain(b, truth_own, region)
    assert gain_shared > 2.0 * gain_own and gain_shared > 4.0, (gain_shared, gain_own)


def _lone_sphere_stage(tmp_path):
    """cornell-glossy.usda's rough-gold sphere and camera alone, under a sun."""
    text = (ROOT / "scenes" / "cornell-glossy.usda").read_text()
    head = text[: text.index('    def Mesh "Floor"')]
    sphere = text[text.index('    def Sphere "GoldSphere"'): text.index('    def RectLight')]
    camera = text[text.index('    def Camera "Camera"'):]
    sun = '''    def DistantLight "Sun"
    {
        float inputs:angle = 0.53
        float inputs:intensity = 3
        float3 xformOp:rotateXYZ = (-50, 20, 0)
        uniform token[] xformOpOrder = ["xformOp:rotateXYZ"]
    }

'''
    path = tmp_path / "lone-sphere.usda"
    path.write_text(head + sphere + sun + camera)
    return path


def test_a_lone_convex_object_under_a_sun_needs_no_global_illumination(tmp_path):
    """A convex sphere sees nothing but the sun: `direct` gives it all of its light."""
    scene = load_stage(_lone_sphere_stage(tmp_path)).scene
    tree = trace.build(scene.geometry)
    scene = dataclasses.replace(scene, layout=scene.material_layout())
    regions = pixel_regions(scene, tree, SIZE, SIZE)
    renders, held = (PairedRenders(scene, tree, width=SIZE, height=SIZE,
                                   spp_per_batch=SPP, seed=seed, max_depth=3)
                     for seed in (0, 7919))
    reference = held.batches("path", "truth", {}, 3).mean(axis=0)  # independent seeds
    settings = ErrorSettings(tolerance=0.05, confidence=0.95,
                             weights=pixel_weights(reference, regions.image))
    verdict = local_against_global(renders, ("direct", "path"), regions, settings,
                                   batches=BATCHES, max_batches=BATCHES)["direct"]
    gold = verdict.regions["/World/Looks/RoughGold"]
    assert gold.verdict == "local suffices", gold
    assert abs(gold.missed.value) < 0.05 and gold.missed.upper < 0.05


# -------------------------------------------------------------------------------------------
# the estimator on synthetic batches
# -------------------------------------------------------------------------------------------


def _light_and_walls(rng, darker, batches=8):
    """Truth batches of an image with a light in view (100, its first two rows) over a bright
    wall (1.0) and a dim one (0.3), a candidate `darker` too dark on the dim wall (shared
    noise), the expected truth, and the pixels that are no emitter."""
    base = np.full((8, 8, 3), 1.0)
    base[:, 4:] = 0.3
    base[:2] = 100.0
    truth = base + rng.normal(0, 0.02, (batches, 8, 8, 3)) * base
    candidate = truth.copy()
    candidate[:, 2:, 4:] *= 1.0 - darker
    walls = np.ones((8, 8), bool)
    walls[:2] = False
    return candidate, truth, base, walls


def test_the_pixel_error_sees_a_dim_surface_that_a_visible_light_hides():
    rng = np.random.default_rng(11)
    candidate, truth, base, walls = _light_and_walls(rng, 0.4)
    weights = pixel_weights(base, walls)
    pixel = relative_error(candidate, truth, walls, weights=weights)
    assert pixel.value == pytest.approx(0.4 / np.sqrt(2), rel=0.05)  # half the pixels 40 % off
    assert relative_error(candidate, truth).upper < 0.01  # energy, light included: hidden
    scaled = relative_error(candidate / 1e4, truth / 1e4, walls,
                            weights=pixel_weights(base / 1e4, walls))
    assert scaled.squared == pytest.approx(pixel.squared, rel=1e-9)
    exact = relative_error(truth.copy(), truth, walls, weights=weights)
    assert (exact.value, exact.upper, exact.squared_se) == (0.0, 0.0, 0.0)


@pytest.mark.parametrize("bias", [0.0, 0.05])
def test_the_pixel_error_is_unbiased_and_its_bounds_cover(bias):
    rng = np.random.default_rng(12)
    base = rng.uniform(0.01, 10.0, (12, 12, 3))
    weights = pixel_weights(base)
    estimates, covered = [], 0
    for _ in range(200):
        truth = base + rng.normal(0, 0.3, (6, *base.shape)) * base
        candidate = truth * (1 + bias) + rng.normal(0, 0.05, truth.shape) * base
        e = relative_error(candidate, truth, weights=weights)
        estimates.append(e.squared)
        covered += e.lower <= bias <= e.upper
    assert abs(np.mean(estimates) - bias**2) < 0.1 * bias**2 + 2e-4
    assert covered >= 0.8 * 200


def test_the_missed_share_covers_the_light_a_local_mode_misses():
    rng = np.random.default_rng(13)
    covered = 0
    for _ in range(200):
        global_ = 1.0 + rng.normal(0, 0.3, (6, 8, 8, 3))
        local = 0.7 * global_ + rng.normal(0, 0.05, global_.shape)
        share = missed_share(local, global_)
        covered += share.lower <= 0.3 <= share.upper
    assert covered >= 0.8 * 200
    assert missed_share(np.zeros((4, 2, 2, 3)), np.ones((4, 2, 2, 3))).value == 1.0


def test_pair_gain_is_large_for_shared_noise_and_one_for_independent():
    rng = np.random.default_rng(14)
    truth = 1.0 + rng.normal(0, 0.3, (8, 8, 8, 3))
    assert pair_gain(truth * 1.01 + rng.normal(0, 0.01, truth.shape), truth) > 50
    other = 1.0 + rng.normal(0, 0.3, truth.shape)
    assert pair_gain(other, truth) == pytest.approx(1.0, abs=0.3)


# -------------------------------------------------------------------------------------------
# the adaptive loop on synthetic batches
# -------------------------------------------------------------------------------------------


class _Renders:
    """Synthetic paired renders: batch `b` of the truth is `1 + noise_b`; a candidate of
    relative bias `bias` is the truth times `1 + bias` plus its own noise `sigma` (the same
    numbers for batch `b` whenever asked). Counts the batches rendered."""

    spp_per_batch = 4

    def __init__(self, candidates):
        self.candidates = candidates
        self.rendered = {}

    def _batch(self, name, b):
        rng = np.random.default_rng(b)
        truth = 1.0 + rng.normal(0, 0.2, (8, 8, 3))
        if name.endswith("truth"):
            return truth
        bias, sigma = self.candidates[name.rsplit("=", 1)[-1]]
        own = np.random.default_rng([b, *name.encode()]).normal(0, sigma, truth.shape)
        return truth * (1 + bias) + own

    def prefetch(self, wanted):
        for _mode, name, _models, count in wanted:
            self.rendered[name] = max(self.rendered.get(name, 0), count)

    def batches(self, mode, name, models, count):
        self.prefetch([(mode, name, models, count)])
        return np.stack([self._batch(name, b) for b in range(count)])


def _regions():
    from renderer.compare.regions import PixelRegions

    return PixelRegions(materials={}, lights={}, image=np.ones((8, 8), bool))


def _select(candidates, max_batches):
    renders = _Renders(candidates)
    models = {"m": {name: None for name in candidates}}
    choices = select_materials(renders, models, list(candidates), _regions(),
                               ErrorSettings(tolerance=0.05, confidence=0.95),
                               batches=4, max_batches=max_batches)
    return choices["m"], renders


def test_the_adaptive_loop_adds_batches_until_it_decides():
    """A cheap candidate 1 % off behind noise: undecided at 4 batches, decided good with
    more; the costlier exact one, good at once, takes no batch beyond the first round."""
    first, _ = _select({"cheap": (0.01, 0.4), "exact": (0.0, 0.0)}, max_batches=4)
    assert first.candidates[0].decision is Decision.undecided
    choice, renders = _select({"cheap": (0.01, 0.4), "exact": (0.0, 0.0)}, max_batches=64)
    cheap = choice.candidates[0]
    assert (cheap.model, cheap.decision) == ("cheap", Decision.good)
    assert 4 * 4 < cheap.spp <= 64 * 4
    assert (choice.model, choice.status) == ("cheap", Status.decided)
    assert renders.rendered == {"truth": cheap.spp // 4, "m=cheap": cheap.spp // 4,
                                "m=exact": 4}


def test_every_candidate_may_stay_undecided():
    """Candidates that sit on the tolerance stay undecided up to the largest budget: the
    material keeps its ground truth and says so."""
    choice, renders = _select({"a": (0.05, 0.3), "b": (0.05, 0.3)}, max_batches=12)
    assert [c.decision for c in choice.candidates] == [Decision.undecided] * 2
    assert all(c.spp == 12 * 4 for c in choice.candidates)
    assert (choice.model, choice.status, choice.label) == ("truth", Status.undecided, "truth?")
    assert renders.rendered["truth"] == 12


# -------------------------------------------------------------------------------------------
# costs
# -------------------------------------------------------------------------------------------


def test_identical_models_cost_the_same_within_their_spread():
    """The truth Lambertian and a fitted one (the same model) timed in interleaved rounds:
    their medians differ by less than their spreads."""
    albedo = np.array([0.5, 0.4, 0.3], np.float32)
    costs = cost_mod.shading_costs({"truth": Lambertian(albedo),
                                    "fitted": Lambertian(albedo.copy())},
                                   samples=1 << 14, repeats=15)
    a, b = costs["truth"], costs["fitted"]
    assert a.ns > 0 and b.ns > 0 and a.repeats == 15
    assert abs(a.ns - b.ns) <= a.spread_ns + b.spread_ns
