"""The main job: which model each material of a scene needs, and what local against global
illumination costs there.

For each scene, one step per function:

1. **Load** the stage and its fingerprint (`renderer.compare.cache.stage_fingerprint`: every
   layer and asset of the composed stage), the key of its cached results.
2. **Measure and fit** every ground-truth material with every candidate model
   (`renderer.compare.material_fits`), on the uniform plan or, with `fit_weighting =
   "scene"`, on the scene's own direction pairs (step 4); write one fitted-material USD
   layer per model (`fitting.usd_export`).
3. **The truth** of each material (`truth_model`: Mitsuba's plugin through our exact
   equivalent, else a `Tabulated` measurement of it on the MERL grid), and the scene's
   `MaterialLayout` over the truths and every candidate: each mode compiles once.
4. **Scene pairs** (`renderer.compare.scene_pairs`): the pairs of directions at which the
   truth scene's paths meet each material, and each candidate's BRDF losses under them.
5. **Reference and regions**: Mitsuba's `path` render with the ground truths (cached by
   fingerprint and options), and the view's pixel regions (`renderer.compare.regions`:
   each material's pixels; the emitters in view, left out of every figure). With the
   `pixel` error (the default) the reference also weights every error per pixel
   (`renderer.statistics.errors.pixel_weights`).
6. **Renders** of every mode × model set (`truth`, and each candidate model on every
   material), in `batches` batches of common seeds that share the truth's sampled
   directions (`renderer.compare.paired`): each set's mean image against the reference
   (`renderer.statistics.metrics`), and its paired error against the truth set of the same
   mode with uncertainty (`renderer.statistics.errors`).
7. **Local against global** (`renderer.compare.local_global`): per material region, each
   local mode's truth against `path`'s, with the share of light it misses, in adaptive
   batches: does this material need global illumination in this scene?
8. **Selection** (`renderer.compare.selection`): per material, one at a time, the cheapest
   candidate whose paired error's upper confidence bound is within the tolerance, with more
   batches while a decision is undecided (up to `max_spp`); then the selected mix is
   rendered as a final check.
9. **Cost** (`renderer.compare.cost`): each model's measured shading time per sample
   (median of interleaved rounds, with its spread), and the BRDF time per path vertex of
   the truth and of the selected mix.

**Units of work.** The fit groups of step 2 (`fitting.units`) and every render batch of
steps 6 to 8 (`renderer.compare.units`) are units of work: pure functions of
content-hashed inputs, run in this process or, with `client` (a `distributed.Client`,
`common.cluster`), on a Dask cluster, many at once (`common.units.Runner`: retries on
other workers, a dead worker's units run again). This process alone writes the caches (each
fit and each render batch as it finishes, atomically, under its content key) and the
outputs, so an interrupted comparison run again renders and fits only what is missing,
and the results are the same wherever the units ran.

**Results are typed until they are written**: `SceneResult` and its parts are frozen
dataclasses with keyword construction (`Selection`, `MaterialChoice`, `LocalAgainstGlobal`,
`RenderItem`, `CostReport`, ...; decisions are `renderer.statistics.errors.Decision`), turned
into a dict once, by `to_dict`, when `compare_scenes` writes them.

A failing item (a material's fit, a render) is recorded with its error and the rest goes
on. `compare_scenes` writes `results.json` (strict JSON: a non-finite number is `null`, and
`nonfinite` records where it was, as in `common.strict_json`),
`report.html` and the EXR files into the output directory, each scene's files in a folder
of its own (`scene_folders`: the file's stem, or, for scenes of one file name in different
folders, a name from the path).
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
import traceback
import warnings
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np

from brdf import AbstractBRDF, Tabulated, get_model
from brdf.mitsuba.interop import from_native_dict, load_bsdf
from common.atomic import atomic_path
from common.exr import write_exr
from common.strict_json import strict
from common.units import RETRIES, Runner
from fitting import measure_eval, plans
from fitting.merl import to_table
from fitting.result import FitResult
from fitting.usd_export import MTLX_SURFACES, write_material_layer
from renderer import trace
from renderer.compare import cost as cost_mod
from renderer.compare.cache import Cache, content_key, stage_fingerprint
from renderer.compare.local_global import LocalAgainstGlobal, local_against_global, with_flip
from renderer.compare.material_fits import FitOutcome, FitSettings, fit_materials
from renderer.compare.paired import (
    COMPARISON_MODES,
    GLOBAL_MODE,
    ModeCost,
    PairedRenders,
    RenderFailed,
)
from renderer.compare.regions import PixelRegions, pixel_regions
from renderer.compare.scene_pairs import ScenePairs, record_pairs, scene_losses
from renderer.compare.selection import ErrorSettings, MaterialChoice, rank, select_materials
from renderer.reference import render_reference
from renderer.scene import MaterialLayout, Scene
from renderer.statistics.errors import (
    WEIGHTINGS,
    RelativeError,
    pixel_weights,
    relative_error_to,
)
from renderer.statistics.metrics import all_metrics
from renderer.usd import load_stage

FIT_WEIGHTINGS = ("uniform", "scene")
SCENE_PAIR_SPP = 4
"""Samples per pixel of the paths that record the scene's direction pairs."""
UNBOUNDED_PAIR_VERTICES = 8
"""Path vertices the scene pairs record when `max_depth` is unbounded (-1)."""
IMAGE = "image"
"""The key of the whole image (emitters in view left out) among the metrics' regions (no
material's name: those are prim paths)."""


@dataclasses.dataclass(frozen=True)
class CompareOptions:
    """Settings of a comparison run (every field that changes a result enters a cache key).

    - `models`: candidate registry models; `modes`: of `COMPARISON_MODES`.
    - `width`, `height`: the JAX renders; `spp`: samples per pixel of each render, made in
      `batches` batches of `spp / batches` (the uncertainty comes from the batches, at least
      3); `max_spp`: the most samples per pixel that an undecided selection (or local
      against global verdict) may take.
    - `reference_spp`: Mitsuba's reference.
    - `max_depth`: path length limit of `path` and of the reference (Mitsuba's meaning).
    - `tolerance`: the largest error `E` of a material's swap that is good enough
      (`renderer.statistics.errors`); `confidence`: of its one-sided bounds.
    - `error`: the weighting of `E` (`WEIGHTINGS`): `pixel` (RMS relative error per pixel,
      weighted by the reference) or `energy` (relative error of the energy).
    - `share_samples`: paired renders draw their directions from the ground truths'
      samplers (`renderer.compare.paired`).
    - `fit_weighting`: `uniform` (fits to the uniform plan) or `scene` (fits to the scene's
      own direction pairs; the report also gives the uniform fits' selection).
    - `mtlx_surfaces`: the MaterialX surfaces of the fitted layers
      (`fitting.usd_export.write_material_layer`).
    - `scene_pairs`: pairs per material for the scene-weighted losses.
    - `fit`: measurement and fit settings; `seed`: render seed.
    """

    models: tuple[str, ...] = ("lambert", "ggx", "ggx+lambert")
    modes: tuple[str, ...] = COMPARISON_MODES
    width: int = 96
    height: int = 96
    spp: int = 64
    batches: int = 4
    max_spp: int = 256
    reference_spp: int = 1024
    max_depth: int = 8
    tolerance: float = 0.05
    confidence: float = 0.95
    error: str = "pixel"
    share_samples: bool = True
    fit_weighting: str = "uniform"
    mtlx_surfaces: tuple[str, ...] = MTLX_SURFACES
    scene_pairs: int = 100_000
    seed: int = 0
    fit: FitSettings = FitSettings()

    def __post_init__(self):
        unknown = [m for m in self.modes if m not in COMPARISON_MODES]
        if unknown:
            raise ValueError(f"unknown modes {unknown}; known: {', '.join(COMPARISON_MODES)}")
        if not self.models:
            raise ValueError("no candidate models")
        for name in self.models:
            get_model(name)
        if self.fit_weighting not in FIT_WEIGHTINGS:
            raise ValueError(f"fit_weighting {self.fit_weighting!r} is not one of "
                             f"{', '.join(FIT_WEIGHTINGS)}")
        if self.error not in WEIGHTINGS:
            raise ValueError(f"error {self.error!r} is not one of {', '.join(WEIGHTINGS)}")
        for name in ("width", "height", "spp", "reference_spp", "scene_pairs"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be a positive integer, got {getattr(self, name)}")
        if self.batches < 3:
            raise ValueError(f"batches must be at least 3 (the uncertainty needs them), "
                             f"got {self.batches}")
        if self.spp % self.batches:
            raise ValueError(f"spp ({self.spp}) must be a multiple of batches ({self.batches})")
        if self.max_spp < self.spp:
            raise ValueError(f"max_spp ({self.max_spp}) is below spp ({self.spp})")
        if not (self.tolerance > 0 and math.isfinite(self.tolerance)):
            raise ValueError(f"tolerance must be a positive number, got {self.tolerance}")
        if not 0.5 < self.confidence < 1.0:
            raise ValueError(f"confidence must lie in (0.5, 1), got {self.confidence}")
        if self.max_depth == 0 or self.max_depth < -1:
            raise ValueError(f"max_depth must be -1 or a positive integer, got {self.max_depth}")

    @property
    def spp_per_batch(self) -> int:
        return self.spp // self.batches

    @property
    def max_batches(self) -> int:
        """The most batches an adaptive decision may use (`max_spp` in whole batches)."""
        return max(self.max_spp // self.spp_per_batch, self.batches)


# -------------------------------------------------------------------------------------------
# materials
# -------------------------------------------------------------------------------------------


def truth_model(plugin: dict, cache: Cache) -> tuple[AbstractBRDF, str]:
    """Our rendering of a Mitsuba ground truth: its exact equivalent, else a `Tabulated`
    measurement of it on the MERL grid (cached). Returns the model and how it was made."""
    exact = from_native_dict(plugin)
    if exact is not None:
        return exact, "exact"
    key = content_key(plugin)
    stored = cache.load_arrays("tables", key)
    if stored is not None:
        return Tabulated(stored["table"]), "tabulated"
    table = to_table(measure_eval(load_bsdf(plugin), plans.halfdiff_grid()))
    cache.store_arrays("tables", key, table=table)
    return Tabulated(table), "tabulated"


# -------------------------------------------------------------------------------------------
# results
# -------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True, kw_only=True)
class RegionErrors:
    """A render's paired error against the truth of its mode: on the `image` (emitters in
    view left out) and on each material region (`regions`, by material name)."""

    image: RelativeError
    regions: dict[str, RelativeError]

    def to_dict(self) -> dict:
        return {"image": self.image.to_dict(),
                "regions": {n: e.to_dict() for n, e in self.regions.items()}}


@dataclasses.dataclass(frozen=True, kw_only=True)
class RenderItem:
    """One mode × model set of the comparison: its mean image's `metrics` against the
    reference (whole image, and per region with `image` the emitter-free image), its error
    `reference_error` against the reference, its paired `error` against the truth of the
    same mode (None for the truth itself), and what it cost (or its `error_message`)."""

    mode: str
    model_set: str
    spp: int
    exr: str | None = None
    metrics: dict | None = None
    reference_error: RelativeError | None = None
    error: RegionErrors | None = None
    render_s: float = 0.0
    error_message: str | None = None

    def to_dict(self) -> dict:
        return {"mode": self.mode, "model_set": self.model_set, "spp": self.spp,
                "exr": self.exr, "metrics": self.metrics,
                "reference_error": _dict_or_none(self.reference_error),
                "error": _dict_or_none(self.error), "render_s": self.render_s,
                "error_message": self.error_message}


@dataclasses.dataclass(frozen=True, kw_only=True)
class MixCheck:
    """The selected mix rendered in the global mode: the model per material, its paired
    `error` against the truth, and the `metrics` of it and of the truth against the
    reference."""

    models: dict[str, str]
    error: RegionErrors
    metrics: dict
    truth_metrics: dict

    def to_dict(self) -> dict:
        return {"models": self.models, "error": self.error.to_dict(), "metrics": self.metrics,
                "truth_metrics": self.truth_metrics}


@dataclasses.dataclass(frozen=True, kw_only=True)
class Selection:
    """One selection (`renderer.compare.selection`): the mode, `tolerance`, `confidence`
    and `error` weighting it decided with, the candidates `ranked` cheapest first, the
    choice per material and the final check of the selected mix (None before it)."""

    mode: str
    tolerance: float
    confidence: float
    error: str
    ranked: tuple[str, ...]
    materials: dict[str, MaterialChoice]
    mix: MixCheck | None = None

    def chosen(self) -> dict[str, str]:
        """Per material (the last part of its name), the chosen model with `?` when the
        choice is undecided."""
        return {name.rsplit("/", 1)[-1]: c.label for name, c in self.materials.items()}

    def to_dict(self) -> dict:
        return {"mode": self.mode, "tolerance": self.tolerance,
                "confidence": self.confidence, "error": self.error,
                "ranked": list(self.ranked),
                "materials": {n: c.to_dict() for n, c in self.materials.items()},
                "mix": _dict_or_none(self.mix)}


@dataclasses.dataclass(frozen=True, kw_only=True)
class CostReport:
    """Shading costs (`renderer.compare.cost`): per candidate model and per truth material,
    and the BRDF time per path vertex of the truths and of the selected mix (None without a
    selection)."""

    models: dict[str, cost_mod.ShadingCost]
    truth: dict[str, cost_mod.ShadingCost]
    mix_truth_ns: float | None = None
    mix_selected_ns: float | None = None

    def to_dict(self) -> dict:
        return {"models": {n: c.to_dict() for n, c in self.models.items()},
                "truth": {n: c.to_dict() for n, c in self.truth.items()},
                "mix_truth_ns": self.mix_truth_ns, "mix_selected_ns": self.mix_selected_ns}


@dataclasses.dataclass(frozen=True, kw_only=True)
class Reference:
    """Mitsuba's reference render: its file, seconds and samples per pixel."""

    exr: str
    seconds: float
    spp: int

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True, kw_only=True)
class RegionCounts:
    """How many pixels each region covers: per material, per light in view, and the
    `emitters` left out of every figure."""

    materials: dict[str, int]
    lights: dict[str, int]
    emitters: int

    @classmethod
    def of(cls, regions: PixelRegions) -> RegionCounts:
        return cls(materials={n: int(m.sum()) for n, m in regions.materials.items()},
                   lights={n: int(m.sum()) for n, m in regions.lights.items()},
                   emitters=regions.emitters)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True, kw_only=True)
class SceneResult:
    """Everything `compare_scene` found for one scene (JSON through `to_dict`); `images`
    (mode, set) -> mean image and `reference_image` stay in memory for the report.

    `fits`: per material, per model (`model@scene` for the scene-weighted fits) its
    `FitResult`; `skipped`: materials not fitted and why; `truth`: how each ground truth
    is rendered (`exact` or `tabulated`); `scene_pairs`: per material, its share of the
    scene's light and of its path vertices, and each candidate's loss on its pairs."""

    scene: str
    summary: str = ""
    fingerprint: str = ""
    errors: tuple[str, ...] = ()
    warnings: tuple[str, ...] = ()
    fit_s: float = 0.0
    fits: dict[str, dict[str, FitResult]] = dataclasses.field(default_factory=dict)
    skipped: dict[str, str] = dataclasses.field(default_factory=dict)
    truth: dict[str, str] = dataclasses.field(default_factory=dict)
    reference: Reference | None = None
    regions: RegionCounts | None = None
    renders: tuple[RenderItem, ...] = ()
    local_vs_global: dict[str, LocalAgainstGlobal] = dataclasses.field(default_factory=dict)
    selection: Selection | None = None
    uniform_selection: Selection | None = None
    scene_pairs: dict[str, dict] = dataclasses.field(default_factory=dict)
    cost: CostReport | None = None
    compiles: dict[str, ModeCost] = dataclasses.field(default_factory=dict)
    images: dict = dataclasses.field(default_factory=dict, repr=False)
    reference_image: np.ndarray | None = dataclasses.field(default=None, repr=False)

    def to_dict(self) -> dict:
        return {
            "scene": self.scene, "summary": self.summary, "fingerprint": self.fingerprint,
            "errors": list(self.errors), "warnings": list(self.warnings), "fit_s": self.fit_s,
            "fits": {n: {m: r.to_dict() for m, r in by.items()} for n, by in self.fits.items()},
            "skipped": self.skipped, "truth": self.truth,
            "reference": _dict_or_none(self.reference),
            "regions": _dict_or_none(self.regions),
            "renders": [r.to_dict() for r in self.renders],
            "local_vs_global": {m: v.to_dict() for m, v in self.local_vs_global.items()},
            "selection": _dict_or_none(self.selection),
            "uniform_selection": _dict_or_none(self.uniform_selection),
            "scene_pairs": self.scene_pairs, "cost": _dict_or_none(self.cost),
            "compiles": {m: dataclasses.asdict(c) for m, c in self.compiles.items()}}


@dataclasses.dataclass(frozen=True, kw_only=True)
class Comparison:
    """What `compare_scenes` found: the `options` and one `SceneResult` per scene."""

    options: CompareOptions
    scenes: tuple[SceneResult, ...]

    def to_dict(self) -> dict:
        """The content of `results.json` (strict JSON: a non-finite number is None, and
        `nonfinite` records where it was)."""
        nonfinite: dict = {}
        out = strict({"options": dataclasses.asdict(self.options),
                      "scenes": [s.to_dict() for s in self.scenes]}, "", nonfinite)
        out["nonfinite"] = nonfinite
        return out


def _dict_or_none(value):
    return None if value is None else value.to_dict()


# -------------------------------------------------------------------------------------------
# steps
# -------------------------------------------------------------------------------------------


class _Log:
    """The errors and warnings a scene's steps record as they go."""

    def __init__(self):
        self.errors: list[str] = []
        self.warnings: list[str] = []


def _fit_step(scene: Scene, options: CompareOptions, cache: Cache, say, runner: Runner, *,
              plan="uniform", pairs: ScenePairs | None = None) -> FitOutcome:
    scene_pairs = None
    if plan == "scene":
        scene_pairs = {name: tuple(a[: options.fit.count] for a in p)
                       for name, p in (pairs.pairs if pairs else {}).items()}
        scene_pairs = {n: (wi, wo, np.full(len(wi), 1.0 / len(wi)))
                       for n, (wi, wo, _) in scene_pairs.items()}
    return fit_materials(scene.materials, options.models, cache, options.fit, say, plan=plan,
                         scene_pairs=scene_pairs, runner=runner)


def _write_layers(outcome: FitOutcome, models, out: Path, suffix: str,
                  surfaces: tuple[str, ...]) -> None:
    for model in models:
        layer = {name: mf.fits[model] for name, mf in outcome.fits.items() if model in mf.fits}
        if layer:
            write_material_layer(layer, out / f"fitted_{model.replace('+', '_')}{suffix}.usda",
                                 {name: outcome.fits[name].samples for name in layer},
                                 surfaces=surfaces)


def _candidates(outcome: FitOutcome) -> dict[str, dict[str, AbstractBRDF]]:
    """Per material, each model's fitted brdf (fits that failed are left out)."""
    return {name: {m: r.brdf() for m, r in mf.fits.items() if r.status != "failed"}
            for name, mf in outcome.fits.items()}


@dataclasses.dataclass(frozen=True, kw_only=True)
class _Fitted:
    """Step 2's outcome: the candidates `{weighting: {material: {model: brdf}}}`, every
    `FitResult` by material and model (`model@scene` for scene-weighted fits), the
    materials skipped and the seconds it took."""

    candidates: dict
    fits: dict
    skipped: dict
    seconds: float


def _fit_candidates(scene, options: CompareOptions, cache: Cache, out: Path, pairs,
                    log: _Log, say, runner: Runner) -> _Fitted:
    """Step 2: the candidates fitted to the uniform plan (and to the scene's pairs with
    `fit_weighting = "scene"`), written as USD layers."""
    t0 = time.perf_counter()
    fits: dict = {}
    skipped: dict = {}
    candidates = {}
    plans_to_fit = [("uniform", "", "")] + (
        [("scene", "@scene", "_scene")] if options.fit_weighting == "scene" else [])
    for plan, suffix, file_suffix in plans_to_fit:
        outcome = _fit_step(scene, options, cache, say, runner, plan=plan, pairs=pairs)
        for name, mf in outcome.fits.items():
            fits.setdefault(name, {}).update({f"{m}{suffix}": r for m, r in mf.fits.items()})
        skipped.update(outcome.skipped)
        log.errors.extend(outcome.failed.values())
        _write_layers(outcome, options.models, out, file_suffix, options.mtlx_surfaces)
        candidates[plan] = _candidates(outcome)
    return _Fitted(candidates=candidates, fits=fits, skipped=skipped,
                   seconds=time.perf_counter() - t0)


def _reference(scene, options, cache, fingerprint):
    key = content_key({"stage": fingerprint, "w": options.width, "h": options.height,
                       "spp": options.reference_spp, "depth": options.max_depth,
                       "seed": options.seed})
    stored = cache.load_arrays("references", key)
    if stored is not None and stored["image"].shape == (options.height, options.width, 3):
        return stored["image"], float(stored["seconds"])
    ref = render_reference(scene, options.width, options.height, options.reference_spp,
                           integrator="path", max_depth=options.max_depth, seed=options.seed)
    cache.store_arrays("references", key, image=ref.image, seconds=np.float64(ref.render_s))
    return ref.image, ref.render_s


def _region_errors(candidate, truth, regions: PixelRegions,
                   settings: ErrorSettings) -> RegionErrors:
    return RegionErrors(image=settings.error(candidate, truth, regions.image),
                        regions={name: settings.error(candidate, truth, m)
                                 for name, m in regions.materials.items()})


def _metric_regions(regions: PixelRegions) -> dict[str, np.ndarray]:
    """The masks the metrics are given: the emitter-free image and every material."""
    return {IMAGE: regions.image, **regions.materials}


def _render_matrix(renders, sets, options, ref_image, regions, settings, out, images, say):
    """Step 6: every mode × model set, against the reference and the truth of its mode (all
    batches rendered at once, as units of work). Returns the `RenderItem`s."""
    say("renders")
    renders.prefetch([(mode, set_name, models, options.batches) for mode in options.modes
                      for set_name, models in sets.items()])
    truth_batches = {}
    items = []
    for mode in options.modes:
        for set_name, models in sets.items():
            say(f"{mode} / {set_name}")
            base = dict(mode=mode, model_set=set_name, spp=options.spp)
            try:
                batches = renders.batches(mode, set_name, models, options.batches)
                image = batches.mean(axis=0)
                name = f"{mode}__{set_name}".replace("+", "_")
                write_exr(out / f"{name}.exr", image)
                if set_name == "truth":
                    truth_batches[mode] = batches
                error = (_region_errors(batches, truth_batches[mode], regions, settings)
                         if set_name != "truth" and mode in truth_batches else None)
                items.append(RenderItem(
                    **base, exr=f"{name}.exr",
                    metrics=all_metrics(image, ref_image, _metric_regions(regions)),
                    reference_error=relative_error_to(batches, ref_image, regions.image,
                                                      weights=settings.weights,
                                                      confidence=options.confidence),
                    error=error,
                    render_s=renders.seconds(mode, set_name, models, options.batches)))
                images[(mode, set_name)] = image
            except RenderFailed as exc:  # reported with the unit's error; the rest goes on
                items.append(RenderItem(**base, error_message=str(exc)))
            except Exception as exc:  # an item's failure is reported; the batch goes on
                traceback.print_exc()
                items.append(RenderItem(**base, error_message=f"{type(exc).__name__}: {exc}"))
    return items


def _flips(items: Sequence[RenderItem]) -> dict[str, dict[str, float]]:
    """Per mode, the FLIP of its truth render against the reference, by region."""
    return {it.mode: {n: m["flip"] for n, m in it.metrics.get("regions", {}).items()}
            for it in items if it.model_set == "truth" and it.metrics}


def _selection(renders, candidates, options, regions, settings, costs, label, say):
    ranked = rank(options.models, {n: c.ns for n, c in costs.items()})
    choices = select_materials(renders, candidates, ranked, regions, settings,
                               batches=options.batches, max_batches=options.max_batches,
                               label=label, progress=say)
    return Selection(mode=GLOBAL_MODE, tolerance=options.tolerance,
                     confidence=options.confidence, error=options.error, ranked=tuple(ranked),
                     materials=choices)


def _mix(choices: Mapping[str, MaterialChoice], candidates) -> dict[str, AbstractBRDF]:
    return {name: candidates[name][c.model] for name, c in choices.items()
            if c.model != "truth"}


def _costs(candidates, truth_models) -> tuple[dict, dict]:
    """Shading cost per candidate model (of its first fitted instance) and per truth, all
    timed in one set of interleaved rounds."""
    models = {}
    for by_model in candidates.values():
        for name, model in by_model.items():
            models.setdefault(name, model)
    timed = cost_mod.shading_costs({**{("model", n): m for n, m in models.items()},
                                    **{("truth", n): m for n, m in truth_models.items()}})
    return ({n: c for (kind, n), c in timed.items() if kind == "model"},
            {n: c for (kind, n), c in timed.items() if kind == "truth"})


def scene_folders(paths: Sequence) -> list[str]:
    """The output folder of each scene, distinct: its file's stem (`duo`), or where two
    scenes share a stem, the stem after as many of its parent folders as tell them apart
    (`a/duo.usda`, `b/duo.usda`: `a-duo`, `b-duo`), numbered where nothing does (the same
    file named twice: `duo`, `duo-2`)."""
    paths = [Path(p).absolute() for p in paths]
    stems = [p.stem for p in paths]
    names = []
    for path, stem in zip(paths, stems, strict=True):
        name = stem
        clash = [q.parent.parts for q in paths if q.stem == stem]
        for depth in range(1, len(path.parent.parts)) if len(clash) > 1 else ():
            if len({parts[-depth:] for parts in clash}) == len(clash):
                name = "-".join([*path.parent.parts[-depth:], stem])
                break
        names.append(name)
    folders = []
    for name in names:
        folder, k = name, 2
        while folder in folders:
            folder, k = f"{name}-{k}", k + 1
        folders.append(folder)
    return folders


def compare_scene(path, options: CompareOptions, out_dir, cache_dir,
                  progress: Callable[[str], None] | None = None, *,
                  runner: Runner | None = None, folder: str | None = None) -> SceneResult:
    """Run the whole comparison for one scene (module docstring), writing into
    `out_dir/folder` (default: the file's stem); `runner`: where its units of work run
    (default: this process)."""
    path = Path(path)
    out = Path(out_dir) / (folder or path.stem)
    out.mkdir(parents=True, exist_ok=True)
    cache = Cache(cache_dir)

    def say(label):
        if progress:
            progress(f"{path.stem}: {label}")

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = _compare(path, options, out, cache, say, runner or Runner())
    return dataclasses.replace(result, warnings=result.warnings + tuple(
        str(w.message) for w in caught))


def _truth_models(scene, cache: Cache, log: _Log) -> tuple[dict, dict]:
    """Step 3: the `brdf` model of each ground truth (non-emissive materials with a Mitsuba
    BSDF) and how it was made; a failure is recorded and the material keeps its own
    model."""
    truth, how = {}, {}
    for record in scene.materials:
        if record.mitsuba is not None and not record.emissive:
            try:
                truth[record.name], how[record.name] = truth_model(record.mitsuba, cache)
            except Exception as exc:  # noqa: BLE001 - the material keeps its own model
                log.errors.append(f"truth of {record.name}: {type(exc).__name__}: {exc}")
    return truth, how


def _layout(truth_scene, candidates: dict, models) -> MaterialLayout:
    """The one material layout of every assignment the comparison renders (the truth and
    each candidate model in each weighting), so that each mode compiles once."""
    assignments = [[r.model for r in truth_scene.materials]]
    for by_set in candidates.values():
        for model in models:
            assignments.append([by_set.get(r.name, {}).get(model, r.model)
                                for r in truth_scene.materials])
    return MaterialLayout.of(assignments)


def _scene_pair_losses(pairs, truth: dict, candidates: dict) -> dict:
    """Step 4: each truth material's share of the scene's direction pairs and every
    candidate's loss on them (`scene_losses`)."""
    out = {}
    for name, p in pairs.pairs.items():
        if name in truth:
            out[name] = {
                "share": pairs.share[name], "visits": pairs.visits.get(name, 0.0),
                "pairs": len(p[0]),
                "losses": {f"{m}{'' if w == 'uniform' else '@' + w}":
                           scene_losses(model, truth[name], p)
                           for w, by in candidates.items()
                           for m, model in by.get(name, {}).items()}}
    return out


def _final_check(renders, selection: Selection, chosen, options, regions, settings,
                 ref_image, out, images, say) -> Selection:
    """Step 8's final check: the selected mix in the global mode."""
    mix = _mix(selection.materials, chosen)
    say("selected mix")
    renders.prefetch([(GLOBAL_MODE, "selected", mix, options.batches),
                      (GLOBAL_MODE, "truth", {}, options.batches)])
    batches = renders.batches(GLOBAL_MODE, "selected", mix, options.batches)
    truth = renders.batches(GLOBAL_MODE, "truth", {}, options.batches)
    image = batches.mean(axis=0)
    write_exr(out / "path__selected.exr", image)
    images[(GLOBAL_MODE, "selected")] = image
    masks = _metric_regions(regions)
    return dataclasses.replace(selection, mix=MixCheck(
        models={n: c.model for n, c in selection.materials.items()},
        error=_region_errors(batches, truth, regions, settings),
        metrics=all_metrics(image, ref_image, masks),
        truth_metrics=all_metrics(truth.mean(axis=0), ref_image, masks)))


def _mix_costs(selection: Selection, per_model, per_truth, pairs) -> tuple[float, float]:
    """Step 9: the BRDF time per path vertex of the truths and of the selected mix."""
    truth_cost = {n: c.ns for n, c in per_truth.items()}
    mix_cost = {n: per_model[c.model].ns if c.model != "truth" else truth_cost.get(n, 0.0)
                for n, c in selection.materials.items()}
    return (cost_mod.mix_cost_ns(truth_cost, pairs.visits),
            cost_mod.mix_cost_ns(mix_cost, pairs.visits))


def _pair_bounces(max_depth: int) -> int:
    """The path vertices the scene pairs record for a `max_depth` (Mitsuba's meaning: 1 is
    the camera's own hits, -1 unbounded): `max_depth - 1`, at least the primary hit, and
    `UNBOUNDED_PAIR_VERTICES` when unbounded."""
    return max(max_depth - 1, 1) if max_depth > 0 else UNBOUNDED_PAIR_VERTICES


def _compare(path: Path, options: CompareOptions, out: Path, cache: Cache, say,
             runner: Runner) -> SceneResult:
    """One scene through the steps of the module docstring."""
    loaded = load_stage(path)
    scene = loaded.scene
    log = _Log()
    log.warnings.extend(str(w) for w in loaded.warnings)
    fingerprint = stage_fingerprint(path)
    tree = trace.build(scene.geometry)

    say("truth materials")
    truth, truth_how = _truth_models(scene, cache, log)
    truth_scene = dataclasses.replace(
        scene, materials=tuple(dataclasses.replace(r, model=truth.get(r.name, r.model))
                               for r in scene.materials))

    say("scene pairs")
    pairs = record_pairs(truth_scene, tree, width=options.width, height=options.height,
                         spp=SCENE_PAIR_SPP, seed=options.seed, count=options.scene_pairs,
                         bounces=_pair_bounces(options.max_depth))

    say("measure and fit")
    fitted = _fit_candidates(scene, options, cache, out, pairs, log, say, runner)
    candidates = fitted.candidates
    chosen = candidates[options.fit_weighting]
    sets = {"truth": {}}
    for model in options.models:
        sets[model] = {n: by[model] for n, by in chosen.items() if model in by}
    truth_scene = dataclasses.replace(truth_scene,
                                      layout=_layout(truth_scene, candidates, options.models))

    say("scene-weighted losses")
    scene_pairs = _scene_pair_losses(pairs, truth, candidates)

    say("Mitsuba reference")
    ref_image, ref_s = _reference(scene, options, cache, fingerprint)
    write_exr(out / "reference.exr", ref_image)
    regions = pixel_regions(scene, tree, options.width, options.height)
    settings = ErrorSettings(
        tolerance=options.tolerance, confidence=options.confidence,
        weights=pixel_weights(ref_image, regions.image) if options.error == "pixel" else None)

    renders = PairedRenders(truth_scene, tree, width=options.width,
                            height=options.height, spp_per_batch=options.spp_per_batch,
                            seed=options.seed, max_depth=options.max_depth, runner=runner,
                            cache=cache, scene_key=fingerprint,
                            share_samples=options.share_samples)
    images: dict = {}
    items = _render_matrix(renders, sets, options, ref_image, regions, settings, out, images,
                           say)
    local_vs_global = {}
    if GLOBAL_MODE in options.modes:
        local_vs_global = with_flip(
            local_against_global(renders, options.modes, regions, settings,
                                 batches=options.batches, max_batches=options.max_batches,
                                 progress=say),
            _flips(items))

    say("shading cost")
    per_model, per_truth = _costs(chosen, truth)
    cost = CostReport(models=per_model, truth=per_truth)

    selection = uniform_selection = None
    if GLOBAL_MODE in options.modes:
        selection = _selection(renders, chosen, options, regions, settings, per_model, "", say)
        if options.fit_weighting == "scene":
            uniform_selection = _selection(renders, candidates["uniform"], options, regions,
                                           settings, per_model, "uniform:", say)
        selection = _final_check(renders, selection, chosen, options, regions, settings,
                                 ref_image, out, images, say)
        mix_truth, mix_selected = _mix_costs(selection, per_model, per_truth, pairs)
        cost = dataclasses.replace(cost, mix_truth_ns=mix_truth, mix_selected_ns=mix_selected)
    log.errors.extend(f"{r.mode} / {r.model_set}: {r.error_message}"
                      for r in items if r.error_message)
    return SceneResult(
        scene=str(path), summary=scene.summary(), fingerprint=fingerprint,
        errors=tuple(log.errors), warnings=tuple(log.warnings), fit_s=fitted.seconds,
        fits=fitted.fits, skipped=fitted.skipped, truth=truth_how,
        reference=Reference(exr="reference.exr", seconds=ref_s, spp=options.reference_spp),
        regions=RegionCounts.of(regions), renders=tuple(items),
        local_vs_global=local_vs_global, selection=selection,
        uniform_selection=uniform_selection, scene_pairs=scene_pairs, cost=cost,
        compiles=dict(renders.costs), images=images, reference_image=ref_image)


def compare_scenes(paths: Sequence, options: CompareOptions, out_dir,
                   cache_dir=None, progress: Callable[[str], None] | None = None, *,
                   client=None, retries: int = RETRIES,
                   unit_progress: bool = False) -> Comparison:
    """Compare every scene; writes `results.json` (`Comparison.to_dict`) and `report.html`
    into `out_dir`.

    A scene that fails as a whole is recorded with its error; the others go on.
    `client`: a `distributed.Client` to run the units of work on (None: this process);
    `retries`: further tries of a failing unit on other workers; `unit_progress`: a
    progress bar of each step's units (done, running, failed). Returns the `Comparison`.
    """
    from renderer.compare.report import write_html_report

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    cache_dir = Path(cache_dir) if cache_dir else out_dir / "cache"
    runner = Runner(client, retries=retries, progress=unit_progress)
    scenes = []
    for p, folder in zip(paths, scene_folders(paths), strict=True):
        try:
            scenes.append(compare_scene(p, options, out_dir, cache_dir, progress,
                                        runner=runner, folder=folder))
        except Exception as exc:  # noqa: BLE001 - recorded with its message; the rest goes on
            scenes.append(SceneResult(scene=str(p),
                                      errors=(f"{p}: {type(exc).__name__}: {exc}",)))
    comparison = Comparison(options=options, scenes=tuple(scenes))
    results = comparison.to_dict()
    write_html_report(results, scenes, out_dir / "report.html")
    with atomic_path(out_dir / "results.json") as tmp:
        tmp.write_text(json.dumps(results, indent=1, allow_nan=False))
    return comparison
