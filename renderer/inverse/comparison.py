"""Image fits beside the gonioreflectometer fits and the ground truths of the same materials.

For a scene whose materials carry a Mitsuba ground truth (`MaterialRecord.mitsuba`), the
report of an image fit places side by side, per material:

- the **truth** in the fitted model's parameters (`truth_params`), where the model holds it
  exactly: `lambert` for Mitsuba's `diffuse` (the albedo is its reflectance),
  `ggx-conductor` / `beckmann-conductor` for an isotropic `roughconductor` (its `alpha`, and
  the normal reflectivity and edge tint of its `(eta, k)`,
  `brdf.Conductor.reflectivity_and_edge_tint`); every such mapping is verified by
  evaluating both models on random direction pairs, and anything else (a `roughplastic`, a
  model with other lobes) has no truth in the model's terms;
- the **gonioreflectometer fit** of the same model to the ground truth
  (`renderer.compare.material_fits.fit_materials`: the virtual gonioreflectometer's
  uniform plan, cached);
- the **image fit**.

Each candidate's **image error** is measured the same way as the fit's check
(`renderer.inverse.solve.check_render`: batches at the fit's fresh seeds, the relative RMS
error against the target with a confidence interval), with the scene's other materials and
light scales as the image fit left them; the truth is rendered by the JAX renderer, so
against a Mitsuba target its error is the floor that the two renderers' differences and
the target's noise set.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

from brdf import GGX, AbstractBRDF, Beckmann, Conductor, Lambertian, get_model
from common.units import Runner
from fitting.result import FitResult
from renderer.inverse.problem import with_unknowns
from renderer.inverse.solve import CheckRender, ImageFit, check_renders
from renderer.inverse.targets import Target
from renderer.scene import MaterialRecord

EXACT_TOLERANCE = 1e-4
"""Largest relative difference of BRDF values for a truth to count as exact in a model."""


def _candidate_params(model_name: str, exact: AbstractBRDF) -> dict | None:
    """The parameters of `model_name` that should reproduce `exact`, or None."""
    if model_name == "lambert" and isinstance(exact, Lambertian):
        return {"albedo": np.asarray(exact.albedo, np.float64)}
    families = {"ggx-conductor": GGX, "beckmann-conductor": Beckmann}
    cls = families.get(model_name)
    if (cls is not None and type(exact) is cls and isinstance(exact.fresnel, Conductor)
            and float(exact.alpha_u) == float(exact.alpha_v)):
        r, g = exact.fresnel.reflectivity_and_edge_tint()
        return {"alpha": float(exact.alpha_u), "reflectivity": np.asarray(r, np.float64),
                "edge_tint": np.asarray(g, np.float64)}
    return None


def _agree(a: AbstractBRDF, b: AbstractBRDF, seed: int = 0) -> bool:
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(2, 256, 3))
    v[..., 2] = np.abs(v[..., 2]) + 0.05
    wi, wo = (v / np.linalg.norm(v, axis=-1, keepdims=True)).astype(np.float32)
    fa, fb = np.asarray(a.eval(wi, wo)), np.asarray(b.eval(wi, wo))
    return bool(np.all(np.abs(fa - fb) <= EXACT_TOLERANCE * np.maximum(np.abs(fb), 1e-6)))


def truth_params(record: MaterialRecord, model_name: str) -> dict | None:
    """The ground truth of `record` as natural parameters of `model_name` (lists for RGB),
    or None where the model does not hold it exactly (module docstring)."""
    if record.mitsuba is None:
        return None
    from brdf.mitsuba.interop import from_native_dict

    exact = from_native_dict(dict(record.mitsuba))
    params = None if exact is None else _candidate_params(model_name, exact)
    if params is None:
        return None
    params = {k: np.clip(v, 0.0, None) for k, v in params.items()}
    spec = get_model(model_name)
    clipped = {p.name: np.clip(params[p.name], p.constraint.lo, p.constraint.hi)
               for p in spec.params}
    model = spec(**{k: np.asarray(v, np.float32) for k, v in clipped.items()})
    if not _agree(model, exact):
        return None
    return {k: np.asarray(v).tolist() for k, v in clipped.items()}


@dataclasses.dataclass
class MaterialComparison:
    """One material's row: the parameters and image error of each candidate (`image`,
    `gonio`, `truth`; absent where there is none) and each fit's time in seconds."""

    material: str
    model: str
    params: dict[str, dict]
    errors: dict[str, dict]
    times: dict[str, float]
    notes: list[str]


def compare_fits(fit: ImageFit, target: Target, *, cache_dir, tree=None,
                 progress: Callable[[str], None] | None = None,
                 runner: Runner | None = None) -> list[MaterialComparison]:
    """The side-by-side comparison of every fitted material (module docstring); the
    gonioreflectometer fits are cached under `cache_dir`. The fits and every check render
    are units of work of `runner` (default: this process), the check renders of all
    candidates run together; a check that fails is noted in its material's row."""
    from renderer.compare.cache import Cache
    from renderer.compare.material_fits import FitSettings, fit_materials

    say = progress or (lambda _label: None)
    scene = fit.scene
    unknowns = fit.unknowns
    records = [scene.materials[row] for row in unknowns.rows]
    gonio: dict[str, FitResult] = {}
    notes: dict[str, list[str]] = {name: [] for name in unknowns.names}
    for name, record, param in zip(unknowns.names, records, unknowns.params, strict=True):
        outcome = fit_materials([record], [param.spec.name], Cache(cache_dir), FitSettings(),
                                runner=runner)
        notes[name] += [f"gonioreflectometer: {why}" for why in outcome.skipped.values()]
        notes[name] += list(outcome.failed.values())
        if name in outcome.fits:
            gonio[name] = outcome.fits[name].fits[param.spec.name]
        say(f"gonioreflectometer fit of {name}")
    rows, checks = [], []  # checks: (row, label, scene) of every candidate
    for name, record, param in zip(unknowns.names, records, unknowns.params, strict=True):
        image_fit = fit.results[name]
        params = {"image": image_fit.params}
        times = {"image": image_fit.time}
        errors = {"image": _error_dict(fit.check)}
        truth = truth_params(record, param.spec.name)
        candidates = {}
        if name in gonio:
            params["gonio"] = gonio[name].params
            times["gonio"] = gonio[name].time
            candidates["gonio"] = gonio[name].brdf()
        if truth is not None:
            params["truth"] = truth
            candidates["truth"] = param.spec(**{k: np.asarray(v, np.float32)
                                                for k, v in truth.items()})
        else:
            notes[name].append(f"the ground truth is not exactly a {param.spec.name}")
        row = MaterialComparison(name, param.spec.name, params, errors, times, notes[name])
        for label, model in candidates.items():
            models = [model if n == name else fit.results[n].brdf() for n in unknowns.names]
            checks.append((row, label, with_unknowns(scene, unknowns, models)))
        rows.append(row)
    found = check_renders([c[2] for c in checks], target, fit.weight, fit.options,
                          chunk_samples=fit.chunk_samples, tree=tree,
                          runner=runner,
                          labels=[f"image error of the {label} of {row.material}"
                                  for row, label, _ in checks])
    for (row, label, _), check in zip(checks, found, strict=True):
        if isinstance(check, str):
            row.notes.append(check)
        else:
            row.errors[label] = _error_dict(check)
        say(f"image error of the {label} of {row.material}")
    return rows


def _error_dict(check: CheckRender) -> dict:
    e = check.error
    return {"value": e.value, "lower": e.lower, "upper": e.upper, "spp": check.spp,
            "batches": check.batches}
