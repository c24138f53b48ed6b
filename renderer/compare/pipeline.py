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
5. **Reference**: Mitsuba's `path` render with the ground truths (cached by fingerprint and
   options).
6. **Renders** of every mode × model set (`truth`, and each candidate model on every
   material), in `batches` batches of common seeds (`renderer.compare.paired`): each set's
   mean image against the reference (`renderer.statistics.metrics`), and its paired error
   against the truth set of the same mode with uncertainty (`renderer.statistics.errors`). The
   truth set of a local mode against the truth of `path` is **local against global**, per
   material region: does this material need global illumination in this scene?
7. **Selection** (`renderer.compare.selection`): per material, one at a time, the cheapest
   candidate whose paired error's upper confidence bound is within the tolerance, with more
   batches while a decision is undecided (up to `max_spp`); then the selected mix is
   rendered as a final check.
8. **Cost** (`renderer.compare.cost`): each model's measured shading time per sample, and
   the BRDF time per path vertex of the truth and of the selected mix.

**Units of work.** The fit groups of step 2 (`fitting.units`) and every render batch of
steps 6 and 7 (`renderer.compare.units`) are units of work: pure functions of
content-hashed inputs, run in this process or, with `client` (a `distributed.Client`,
`common.cluster`), on a Dask cluster, many at once (`common.units.Runner`: retries on
other workers, a dead worker's units run again). This process alone writes the caches (each
fit and each render batch as it finishes, atomically, under its content key) and the
outputs, so an interrupted comparison run again renders and fits only what is missing,
and the results are the same wherever the units ran.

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
from collections.abc import Callable, Sequence
from pathlib import Path

import jax
import numpy as np

from brdf import AbstractBRDF, Tabulated, get_model
from brdf.mitsuba.interop import from_native_dict, load_bsdf
from common.atomic import atomic_path
from common.exr import write_exr
from common.strict_json import strict
from common.units import RETRIES, Runner
from fitting import measure_eval, plans
from fitting.merl import to_table
from fitting.usd_export import write_material_layer
from renderer import trace
from renderer.compare import cost as cost_mod
from renderer.compare.cache import Cache, content_key, stage_fingerprint
from renderer.compare.material_fits import FitOutcome, FitSettings, fit_materials
from renderer.compare.paired import GLOBAL_MODE, MODES, PairedRenders, RenderFailed
from renderer.compare.scene_pairs import ScenePairs, record_pairs, scene_losses
from renderer.compare.selection import rank, select_materials
from renderer.reference import render_reference
from renderer.scene import MaterialLayout, Scene
from renderer.statistics.errors import relative_error, relative_error_to
from renderer.statistics.metrics import all_metrics
from renderer.trace.camera import generate_rays
from renderer.usd import load_stage

FIT_WEIGHTINGS = ("uniform", "scene")
SCENE_PAIR_SPP = 4
UNBOUNDED_PAIR_VERTICES = 8
"""Path vertices the scene pairs record when `max_depth` is unbounded (-1)."""
"""Samples per pixel of the paths that record the scene's direction pairs."""


@dataclasses.dataclass(frozen=True)
class CompareOptions:
    """Settings of a comparison run (every field that changes a result enters a cache key).

    - `models`: candidate registry models; `modes`: of `MODES`.
    - `width`, `height`: the JAX renders; `spp`: samples per pixel of each render, made in
      `batches` batches of `spp / batches` (the uncertainty comes from the batches, at least
      3); `max_spp`: the most samples per pixel that an undecided selection may take.
    - `reference_spp`: Mitsuba's reference.
    - `max_depth`: path length limit of `path` and of the reference (Mitsuba's meaning).
    - `tolerance`: the largest relative RMS error `E` of a material's swap that is good
      enough (`renderer.statistics.errors`); `confidence`: of its one-sided bounds.
    - `fit_weighting`: `uniform` (fits to the uniform plan) or `scene` (fits to the scene's
      own direction pairs; the report also gives the uniform fits' selection).
    - `scene_pairs`: pairs per material for the scene-weighted losses.
    - `fit`: measurement and fit settings; `seed`: render seed.
    """

    models: tuple[str, ...] = ("lambert", "ggx", "ggx+lambert")
    modes: tuple[str, ...] = MODES
    width: int = 96
    height: int = 96
    spp: int = 64
    batches: int = 4
    max_spp: int = 256
    reference_spp: int = 1024
    max_depth: int = 8
    tolerance: float = 0.05
    confidence: float = 0.95
    fit_weighting: str = "uniform"
    scene_pairs: int = 100_000
    seed: int = 0
    fit: FitSettings = FitSettings()

    def __post_init__(self):
        unknown = [m for m in self.modes if m not in MODES]
        if unknown:
            raise ValueError(f"unknown modes {unknown}; known: {', '.join(MODES)}")
        if not self.models:
            raise ValueError("no candidate models")
        for name in self.models:
            get_model(name)
        if self.fit_weighting not in FIT_WEIGHTINGS:
            raise ValueError(f"fit_weighting {self.fit_weighting!r} is not one of "
                             f"{', '.join(FIT_WEIGHTINGS)}")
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


def material_ids(scene: Scene, tree, width: int, height: int) -> np.ndarray:
    """`(H, W)` material index of the primary hit at each pixel centre (-1: nothing hit)."""
    o, d, tmin, tmax = generate_rays(scene.camera, width, height, jax.random.PRNGKey(0),
                                     spp=1, jitter=False)
    hit = trace.intersect(tree, o.reshape(-1, 3), d.reshape(-1, 3), tmin=tmin.reshape(-1),
                          tmax=tmax.reshape(-1))
    tri = np.asarray(hit.triangle)
    mat = np.asarray(scene.geometry.material)[np.maximum(tri, 0)]
    return np.where(tri >= 0, mat, -1).reshape(height, width)


def regions(scene: Scene, ids: np.ndarray) -> dict[str, np.ndarray]:
    """Pixel masks by material name (materials that cover no pixel are left out)."""
    return {r.name: ids == k for k, r in enumerate(scene.materials) if np.any(ids == k)}


# -------------------------------------------------------------------------------------------
# results
# -------------------------------------------------------------------------------------------


@dataclasses.dataclass
class RenderItem:
    """One mode × model set of the comparison: its mean image's `metrics` against the
    reference, its error `reference_error` against the reference (`E` with bounds), its
    paired `error` against the truth of the same mode (`image` and per material region;
    None for the truth itself), and what it cost (or its `error_message`)."""

    mode: str
    model_set: str
    spp: int
    exr: str | None = None
    metrics: dict | None = None
    reference_error: dict | None = None
    error: dict | None = None
    render_s: float = 0.0
    error_message: str | None = None


@dataclasses.dataclass
class SceneResult:
    """Everything `compare_scene` found for one scene (JSON through `to_dict`); `images`
    (mode, set) -> mean image and `reference` stay in memory for the report."""

    scene: str
    summary: str = ""
    fingerprint: str = ""
    errors: list = dataclasses.field(default_factory=list)
    warnings: list = dataclasses.field(default_factory=list)
    fit_s: float = 0.0
    fits: dict = dataclasses.field(default_factory=dict)
    skipped: dict = dataclasses.field(default_factory=dict)
    truth: dict = dataclasses.field(default_factory=dict)
    reference: dict = dataclasses.field(default_factory=dict)
    renders: list = dataclasses.field(default_factory=list)
    local_vs_global: dict = dataclasses.field(default_factory=dict)
    selection: dict = dataclasses.field(default_factory=dict)
    uniform_selection: dict | None = None
    scene_pairs: dict = dataclasses.field(default_factory=dict)
    cost: dict = dataclasses.field(default_factory=dict)
    compiles: dict = dataclasses.field(default_factory=dict)
    images: dict = dataclasses.field(default_factory=dict, repr=False)
    reference_image: np.ndarray | None = dataclasses.field(default=None, repr=False)

    def to_dict(self) -> dict:
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
               if f.name not in ("images", "reference_image")}
        out["renders"] = [dataclasses.asdict(r) for r in self.renders]
        return out


# -------------------------------------------------------------------------------------------
# steps
# -------------------------------------------------------------------------------------------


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


def _record_fits(result: SceneResult, outcome: FitOutcome, suffix: str = "") -> None:
    for name, mf in outcome.fits.items():
        result.fits.setdefault(name, {}).update(
            {f"{m}{suffix}": r.to_dict() for m, r in mf.fits.items()})
    result.skipped.update(outcome.skipped)
    result.errors.extend(outcome.failed.values())


def _write_layers(outcome: FitOutcome, models, out: Path, suffix: str = "") -> None:
    for model in models:
        layer = {name: mf.fits[model] for name, mf in outcome.fits.items() if model in mf.fits}
        if layer:
            write_material_layer(layer, out / f"fitted_{model.replace('+', '_')}{suffix}.usda",
                                 {name: outcome.fits[name].samples for name in layer})


def _candidates(outcome: FitOutcome) -> dict[str, dict[str, AbstractBRDF]]:
    """Per material, each model's fitted brdf (fits that failed are left out)."""
    return {name: {m: r.brdf() for m, r in mf.fits.items() if r.status != "failed"}
            for name, mf in outcome.fits.items()}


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


def _error_dict(candidate, truth, masks, confidence) -> dict:
    return {"image": relative_error(candidate, truth, confidence=confidence).to_dict(),
            "regions": {name: relative_error(candidate, truth, m, confidence=confidence).to_dict()
                        for name, m in masks.items()}}


def _render_matrix(renders, sets, options, ref_image, masks, out, result, say):
    """Step 6: every mode × model set, against the reference and the truth of its mode (all
    batches rendered at once, as units of work)."""
    say("renders")
    renders.prefetch([(mode, set_name, models, options.batches) for mode in options.modes
                      for set_name, models in sets.items()])
    truth_batches = {}
    for mode in options.modes:
        for set_name, models in sets.items():
            say(f"{mode} / {set_name}")
            item = RenderItem(mode, set_name, options.spp)
            try:
                batches = renders.batches(mode, set_name, models, options.batches)
                item.render_s = renders.seconds(mode, set_name, models, options.batches)
                image = batches.mean(axis=0)
                name = f"{mode}__{set_name}".replace("+", "_")
                write_exr(out / f"{name}.exr", image)
                item.exr = f"{name}.exr"
                item.metrics = all_metrics(image, ref_image, masks)
                item.reference_error = relative_error_to(
                    batches, ref_image, confidence=options.confidence).to_dict()
                if set_name == "truth":
                    truth_batches[mode] = batches
                elif mode in truth_batches:
                    item.error = _error_dict(batches, truth_batches[mode], masks,
                                             options.confidence)
                result.images[(mode, set_name)] = image
            except RenderFailed as exc:  # reported with the unit's error; the rest goes on
                item.error_message = str(exc)
            except Exception as exc:  # an item's failure is reported; the batch goes on
                item.error_message = f"{type(exc).__name__}: {exc}"
                traceback.print_exc()
            result.renders.append(item)
    return truth_batches


def _local_vs_global(truth_batches, options, masks) -> dict:
    """Step 6's question per material: each local mode's truth render against `path`'s."""
    if GLOBAL_MODE not in truth_batches:
        return {}
    out = {}
    for mode, batches in truth_batches.items():
        if mode == GLOBAL_MODE:
            continue
        errors = _error_dict(batches, truth_batches[GLOBAL_MODE], masks, options.confidence)
        for part in [errors["image"], *errors["regions"].values()]:
            part["decision"] = {"good": "local suffices", "bad": "needs global illumination",
                                "undecided": "undecided"}[_decision(part, options.tolerance)]
        out[mode] = errors
    return out


def _decision(error: dict, tolerance: float) -> str:
    if error["upper"] <= tolerance:
        return "good"
    return "bad" if error["lower"] > tolerance else "undecided"


def _selection(renders, candidates, options, masks, costs, label, say) -> dict:
    ranked = rank(options.models, costs)
    choices = select_materials(
        renders, candidates, ranked, masks, tolerance=options.tolerance,
        confidence=options.confidence, batches=options.batches,
        max_batches=max(options.max_spp // options.spp_per_batch, options.batches),
        label=label, progress=say)
    return {"mode": GLOBAL_MODE, "tolerance": options.tolerance,
            "confidence": options.confidence, "ranked": ranked,
            "materials": {n: c.to_dict() for n, c in choices.items()}}


def _mix(choices: dict, candidates) -> dict[str, AbstractBRDF]:
    return {name: candidates[name][c["model"]] for name, c in choices.items()
            if c["model"] != "truth"}


def _costs(candidates, truth_models) -> tuple[dict, dict]:
    """Shading cost per candidate model (of its first fitted instance) and per truth."""
    models = {}
    for by_model in candidates.values():
        for name, model in by_model.items():
            models.setdefault(name, model)
    per_model = {name: cost_mod.shading_cost_ns(m) for name, m in models.items()}
    per_truth = {name: cost_mod.shading_cost_ns(m) for name, m in truth_models.items()}
    return per_model, per_truth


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
    result.warnings.extend(str(w.message) for w in caught)
    return result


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
    result = SceneResult(str(path), scene.summary(), stage_fingerprint(path))
    result.warnings.extend(str(w) for w in loaded.warnings)
    tree = trace.build(scene.geometry)

    say("truth materials")
    truth = _truth_models(scene, cache, result)
    truth_scene = dataclasses.replace(
        scene, materials=tuple(dataclasses.replace(r, model=truth.get(r.name, r.model))
                               for r in scene.materials))

    say("scene pairs")
    pairs = record_pairs(truth_scene, tree, width=options.width, height=options.height,
                         spp=SCENE_PAIR_SPP, seed=options.seed, count=options.scene_pairs,
                         bounces=_pair_bounces(options.max_depth))

    say("measure and fit")
    candidates = _fit_candidates(scene, options, cache, out, pairs, result, say, runner)
    chosen = candidates[options.fit_weighting]
    sets = {"truth": {}}
    for model in options.models:
        sets[model] = {n: by[model] for n, by in chosen.items() if model in by}
    truth_scene = dataclasses.replace(truth_scene,
                                      layout=_layout(truth_scene, candidates, options.models))

    say("scene-weighted losses")
    result.scene_pairs = _scene_pair_losses(pairs, truth, candidates)

    say("Mitsuba reference")
    ref_image, ref_s = _reference(scene, options, cache, result.fingerprint)
    write_exr(out / "reference.exr", ref_image)
    result.reference = {"exr": "reference.exr", "seconds": ref_s, "spp": options.reference_spp}
    result.reference_image = ref_image
    masks = regions(scene, material_ids(scene, tree, options.width, options.height))

    renders = PairedRenders(truth_scene, tree, width=options.width,
                            height=options.height, spp_per_batch=options.spp_per_batch,
                            seed=options.seed, max_depth=options.max_depth, runner=runner,
                            cache=cache, scene_key=result.fingerprint)
    truth_batches = _render_matrix(renders, sets, options, ref_image, masks, out, result, say)
    result.local_vs_global = _local_vs_global(truth_batches, options, masks)

    say("shading cost")
    per_model, per_truth = _costs(chosen, truth)
    result.cost = {"models_ns": per_model, "truth_ns": per_truth}

    if GLOBAL_MODE in options.modes:
        result.selection = _selection(renders, chosen, options, masks, per_model, "", say)
        if options.fit_weighting == "scene":
            result.uniform_selection = _selection(renders, candidates["uniform"], options,
                                                  masks, per_model, "uniform:", say)
        _final_check(renders, result, chosen, options, masks, ref_image, out, per_model,
                     per_truth, pairs, say)
    result.compiles = {m: dataclasses.asdict(c) for m, c in renders.costs.items()}
    result.errors.extend(f"{r.mode} / {r.model_set}: {r.error_message}"
                         for r in result.renders if r.error_message)
    return result


def _truth_models(scene, cache: Cache, result: SceneResult) -> dict:
    """Step 3: the `brdf` model of each ground truth (non-emissive materials with a Mitsuba
    BSDF), recorded in `result.truth`; a failure is recorded and the material keeps its own
    model."""
    truth = {}
    for record in scene.materials:
        if record.mitsuba is not None and not record.emissive:
            try:
                truth[record.name], result.truth[record.name] = truth_model(record.mitsuba,
                                                                            cache)
            except Exception as exc:  # noqa: BLE001 - the material keeps its own model
                result.errors.append(f"truth of {record.name}: {type(exc).__name__}: {exc}")
    return truth


def _fit_candidates(scene, options: CompareOptions, cache: Cache, out: Path, pairs,
                    result: SceneResult, say, runner: Runner) -> dict:
    """Step 2: the candidates `{weighting: {material: {model: brdf}}}` fitted to the
    uniform plan (and to the scene's pairs with `fit_weighting = "scene"`), recorded in
    `result` and written as USD layers."""
    t0 = time.perf_counter()
    uniform = _fit_step(scene, options, cache, say, runner)
    _record_fits(result, uniform)
    _write_layers(uniform, options.models, out)
    candidates = {"uniform": _candidates(uniform)}
    if options.fit_weighting == "scene":
        weighted = _fit_step(scene, options, cache, say, runner, plan="scene", pairs=pairs)
        _record_fits(result, weighted, "@scene")
        _write_layers(weighted, options.models, out, "_scene")
        candidates["scene"] = _candidates(weighted)
    result.fit_s = time.perf_counter() - t0
    return candidates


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


def _final_check(renders, result, chosen, options, masks, ref_image, out, per_model,
                 per_truth, pairs, say):
    """Step 7's final check and step 8's mix cost: the selected mix in the global mode."""
    mix = _mix(result.selection["materials"], chosen)
    say("selected mix")
    renders.prefetch([(GLOBAL_MODE, "selected", mix, options.batches),
                      (GLOBAL_MODE, "truth", {}, options.batches)])
    batches = renders.batches(GLOBAL_MODE, "selected", mix, options.batches)
    truth = renders.batches(GLOBAL_MODE, "truth", {}, options.batches)
    image = batches.mean(axis=0)
    write_exr(out / "path__selected.exr", image)
    result.images[(GLOBAL_MODE, "selected")] = image
    result.selection["mix"] = {
        "models": {n: c["model"] for n, c in result.selection["materials"].items()},
        "error": _error_dict(batches, truth, masks, options.confidence),
        "metrics": all_metrics(image, ref_image, masks),
        "truth_metrics": all_metrics(truth.mean(axis=0), ref_image, masks)}
    truth_cost = dict(per_truth)
    mix_cost = {n: per_model[c["model"]] if c["model"] != "truth" else per_truth.get(n, 0.0)
                for n, c in result.selection["materials"].items()}
    result.cost["mix_truth_ns"] = cost_mod.mix_cost_ns(truth_cost, pairs.visits)
    result.cost["mix_selected_ns"] = cost_mod.mix_cost_ns(mix_cost, pairs.visits)


def compare_scenes(paths: Sequence, options: CompareOptions, out_dir,
                   cache_dir=None, progress: Callable[[str], None] | None = None, *,
                   client=None, retries: int = RETRIES, unit_progress: bool = False) -> dict:
    """Compare every scene; writes `results.json` and `report.html` into `out_dir`.

    A scene that fails as a whole is recorded with its error; the others go on.
    `client`: a `distributed.Client` to run the units of work on (None: this process);
    `retries`: further tries of a failing unit on other workers; `unit_progress`: a
    progress bar of each step's units (done, running, failed). Returns the results (the
    JSON content).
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
            scenes.append(SceneResult(str(p), errors=[f"{p}: {type(exc).__name__}: {exc}"]))
    nonfinite: dict = {}
    results = strict({"options": dataclasses.asdict(options),
                      "scenes": [s.to_dict() for s in scenes]}, "", nonfinite)
    results["nonfinite"] = nonfinite
    write_html_report(results, scenes, out_dir / "report.html")
    with atomic_path(out_dir / "results.json") as tmp:
        tmp.write_text(json.dumps(results, indent=1, allow_nan=False))
    return results
