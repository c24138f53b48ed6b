"""End to end: the comparison pipeline on the glossy corner, tiny, with two models, a fresh
cache and scene-weighted fits (so that both selections run).

The glossy corner's answer is known: its floor and ball are Lambertian (their exact model is
a candidate: `lambert` is selected and never loses to `truth`), and its walls are rough
conductors (`lambert` is decided bad, `ggx` good). Every assertion rests on paired errors
with their confidence bounds (`renderer.statistics.errors`), far from the tolerance, so it does
not depend on the CPU that runs it. The comparison runs once for the module.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import ROOT

from renderer.compare import CompareOptions, compare_scenes
from renderer.compare.material_fits import FitSettings

MODES = ("direct", "direct+shadows", "path")
OPTIONS = CompareOptions(models=("lambert", "ggx"), modes=MODES, width=24, height=24, spp=16,
                         batches=4, max_spp=32, reference_spp=1024, max_depth=6,
                         fit_weighting="scene", scene_pairs=4000,
                         fit=FitSettings(count=2000, starts=2))
WALLS = ("/World/Looks/Aluminium", "/World/Looks/Copper")
DIFFUSE = ("/World/Looks/Floor", "/World/Looks/Ball")


def _refuse_constant(name):
    raise ValueError(f"results.json holds {name}: not strict JSON")


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("compare")
    cache = tmp_path_factory.mktemp("compare-cache")
    compare_scenes([ROOT / "scenes" / "glossy-corner.usda"], OPTIONS, out, cache_dir=cache)
    results = json.loads((out / "results.json").read_text(), parse_constant=_refuse_constant)
    return out, results, results["scenes"][0]


def test_files_are_written_and_the_json_is_strict(run):
    out, results, scene = run
    assert (out / "report.html").stat().st_size > 10_000  # inlined images
    assert results["scenes"][0]["scene"].endswith("glossy-corner.usda")
    scene_dir = out / "glossy-corner"
    for name in ("reference.exr", "path__truth.exr", "path__selected.exr", "fitted_ggx.usda",
                 "fitted_ggx_scene.usda"):
        assert (scene_dir / name).exists(), name
    assert not scene["errors"]
    assert not list(out.rglob("*.tmp"))


def test_each_mode_compiles_once_for_the_whole_comparison(run):
    _, _, scene = run
    assert set(scene["compiles"]) == set(MODES)
    for mode, cost in scene["compiles"].items():
        assert cost["compiles"] == 1, (mode, cost)
        assert cost["renders"] >= 3 * OPTIONS.batches


@pytest.mark.parametrize("selection", ["selection", "uniform_selection"])
def test_the_selection_gives_the_known_answer(run, selection):
    _, _, scene = run
    materials = scene[selection]["materials"]
    for name in DIFFUSE:  # the exact model is a candidate: it is selected, never `truth`
        assert materials[name]["model"] == "lambert", materials[name]
        assert materials[name]["status"] == "decided"
        lambert = materials[name]["candidates"][0]
        assert lambert["image"]["upper"] < 1e-3  # common random numbers: identical paths
    for name in WALLS:  # a rough conductor rejects `lambert`
        tried = {c["model"]: c for c in materials[name]["candidates"]}
        assert tried["lambert"]["decision"] == "bad"
        assert tried["lambert"]["region"]["lower"] > OPTIONS.tolerance
        assert materials[name]["model"] == "ggx"


def test_the_truth_render_agrees_with_mitsuba_and_the_lambert_set_does_not(run):
    """Our path tracer with the ground truths against Mitsuba's reference, and the Lambert
    set against both, decided by bounds (not by which of two noisy numbers is smaller)."""
    _, _, scene = run
    items = {(r["mode"], r["model_set"]): r for r in scene["renders"]}
    lambert = items[("path", "lambert")]["error"]
    assert lambert["image"]["lower"] > OPTIONS.tolerance  # far from the truth
    truth = items[("path", "truth")]["reference_error"]
    far = items[("path", "lambert")]["reference_error"]
    assert truth["upper"] < far["lower"]  # disjoint intervals: the truth set is closer
    mix = scene["selection"]["mix"]
    assert mix["error"]["image"]["upper"] < OPTIONS.tolerance  # the selected mix is good


def test_local_modes_miss_the_interreflection(run):
    """The glossy corner's aluminium wall sees the copper wall and the floor, and the ball
    sits between them: direct lighting (with or without shadows) needs global illumination
    there, decided at this budget; no wall is ever judged to do without it."""
    _, _, scene = run
    for mode in ("direct", "direct+shadows"):
        regions = scene["local_vs_global"][mode]["regions"]
        for name in ("/World/Looks/Aluminium", "/World/Looks/Ball"):
            assert regions[name]["verdict"] == "needs global illumination", (mode, name)
            assert regions[name]["missed"]["lower"] > 0  # the light it misses, bounded
        for name in WALLS:
            assert regions[name]["verdict"] != "local suffices", (mode, name)


def test_scene_pairs_and_costs_are_reported(run):
    _, _, scene = run
    pairs = scene["scene_pairs"]
    assert set(pairs) == set(WALLS + DIFFUSE)
    assert sum(p["share"] for p in pairs.values()) == pytest.approx(1.0, abs=1e-6)
    for name in DIFFUSE:
        assert pairs[name]["losses"]["lambert"]["log"] < 1e-10  # exact
    for name in WALLS:
        assert pairs[name]["losses"]["ggx"]["rel"] < pairs[name]["losses"]["lambert"]["rel"]
    cost = scene["cost"]
    assert set(cost["models"]) == {"lambert", "ggx"}
    assert all(np.isfinite(c["ns"]) and c["ns"] > 0 and c["spread_ns"] >= 0
               for c in cost["models"].values())
    assert cost["mix_selected_ns"] > 0 and cost["mix_truth_ns"] > 0


def test_compare_command_rejects_an_unknown_mode(tmp_path):
    from typer.testing import CliRunner

    from renderer.cli import app

    r = CliRunner().invoke(app, ["compare", str(ROOT / "scenes" / "glossy-corner.usda"),
                                 "-o", str(tmp_path), "--modes", "direct,raytraced"])
    assert r.exit_code == 2  # a usage error: refused before any work
    assert "raytraced" in r.output


@pytest.mark.parametrize("args, message", [
    (["--batches", "2"], "--batches"),
    (["--spp", "10", "--batches", "4"], "multiple of batches"),
    (["--max-spp", "8"], "max_spp"),
    (["--fit-weighting", "everywhere"], "fit_weighting"),
    (["--error", "median"], "pixel, energy"),
    (["--confidence", "1.5"], "confidence"),
])
def test_compare_command_rejects_bad_selection_options(tmp_path, args, message):
    from typer.testing import CliRunner

    from renderer.cli import app

    r = CliRunner().invoke(app, ["compare", str(ROOT / "scenes" / "glossy-corner.usda"),
                                 "-o", str(tmp_path), *args])
    assert r.exit_code == 2  # a usage error: refused before any work
    assert message in r.output
