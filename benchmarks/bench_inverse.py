"""Inverse rendering: time to recover material parameters, ours against Mitsuba 3's.

The scene is `scenes/sphere-trio.usda`: a diffuse floor (Floor) and sphere (Clay), two
rough GGX conductors (Gold α 0.2, Aluminium α 0.3) under a rect light and a dome. The
target is Mitsuba's `direct` render of its ground truths at 128 × 128
(`renderer.inverse.targets.mitsuba_target`, `TARGET_SPP` samples per pixel). Both solvers
start from the same point (albedos 0.3 grey, α 0.5) and are scored on the same **8 compared
parameters**: the two diffuse albedos (per channel) and the two conductors' α. The error of
a point is the largest relative error of those 8 against the ground truth.

- **Ours**: `renderer.inverse.fit_image` in mode `direct+shadows` (the same light transport
  as Mitsuba's `direct`), loss `rel`, Levenberg-Marquardt with forward-mode Jacobians at
  fixed random numbers, the image cut into bands of `--band-rows` rows (default 64: 2
  bands, none padded). The conductors are fitted with `ggx-conductor`, so besides α it
  also solves for each conductor's `reflectivity` and `edge_tint` (20 unknowns in all); the
  error is taken over the 8 compared parameters only. Its points are the solver's accepted
  points (`ImageFit.trajectory`), timed from the start of the run; the compile (tracing and
  XLA, `ImageFit.compile_s`) is reported apart and added to the total.
- **Mitsuba**: its inverse-rendering tutorials' loop: the `prb` integrator (`max_depth` 2:
  direct light only, as `direct`), `mi.ad.Adam` on exactly the 8 compared parameters (the
  conductors' `eta` and `k` stay at their true values), mean squared error against the
  target, a new seed per iteration, values clipped to their domains after each step, on the
  `llvm_ad_rgb` variant (`brdf.mitsuba.runtime`), once per learning rate of
  `--mitsuba-lr`; each threshold compares with the learning rate that reached it first. Its first iteration
  (Dr.Jit's tracing and kernel compile) is reported apart and is part of the total.

**Time to accuracy**: the time (compile included) until the error falls below a threshold
and stays below it for the rest of the run, for each of `--thresholds` (default 25 %, 15 %
and 10 %); per threshold, ratio = ours / Mitsuba's at its best learning rate (goal: at
most 1). The headline ratio is the one at the tightest threshold both reach. When a
solver never gets there, its figure is null and the JSON says what it reached. What our
time consists of is in `ours` (`compile_s`, `evaluations`, `s_per_evaluation`: one render
of the image with `P + 1` forward-mode values per sample), against Mitsuba's
`first_iteration_s` and `s_per_iteration` (one render and its adjoint).

**Repetitions.** Our fit and Mitsuba's runs (every learning rate) are repeated interleaved
(`conditions.interleaved`: ours, Mitsuba, ours, Mitsuba, ...) `--repeats` times (at least
3). Each of our repetitions compiles its solve again from an empty persistent compilation
cache, so that every repetition pays the compile that a first `brdf-scene fit-image` pays;
Dr.Jit keeps its own kernel cache, as Mitsuba's users have it. Each threshold's ratio, and
the headline, is the median of the per-repetition ratios with its min and max
(`conditions.spread`, flagged above 20 % spread); the rest of `ours` and `mitsuba` describes
the first repetition.

Prints one JSON object with the run's `conditions`. `python benchmarks/bench_inverse.py
[--quick]` (`--quick`: 64 × 64 pixels, 128 target samples, 8 spp for ours, 60 Mitsuba
iterations at one learning rate, thresholds 50 % and 35 %: at 8 spp on 64 × 64 pixels the
fixed-seed bias keeps our error above the full run's thresholds).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from conditions import Conditions, interleaved, spread
from jax._src import compilation_cache as jax_compilation_cache

from brdf.mitsuba.runtime import mitsuba
from common import compilation_cache
from renderer import trace
from renderer.inverse import ImageFitOptions, fit_image, mitsuba_target
from renderer.inverse import solve as inverse_solve
from renderer.inverse.problem import Unknowns, material_lobes
from renderer.reference.scene import load_scene
from renderer.rendering import CHUNK_SAMPLES
from renderer.usd import load_stage

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "scenes" / "sphere-trio.usda"
SIZE = 128
TARGET_SPP = 512
MATERIALS = ("/World/Looks/Floor", "/World/Looks/Clay", "/World/Looks/Gold",
             "/World/Looks/Aluminium")
MODELS = ("lambert", "lambert", "ggx-conductor", "ggx-conductor")
COMPARED = {"/World/Looks/Floor": "albedo", "/World/Looks/Clay": "albedo",
            "/World/Looks/Gold": "alpha", "/World/Looks/Aluminium": "alpha"}
"""The parameter of each material that both solvers fit and are scored on."""
START = {"albedo": [0.3, 0.3, 0.3], "alpha": 0.5}
ALPHA_MIN = 1e-3


def truth_vector(scene) -> np.ndarray:
    """The 8 compared parameters of the ground truths, in `COMPARED` order."""
    parts = []
    for path in MATERIALS:
        record = next(r for r in scene.materials if r.name == path)
        model = material_lobes(record)
        value = model.albedo if COMPARED[path] == "albedo" else model.alpha_u
        parts.append(np.ravel(np.asarray(value, np.float64)))
    return np.concatenate(parts)


def max_relative_error(values, truth) -> float:
    return float(np.max(np.abs(np.asarray(values, np.float64) / truth - 1.0)))


def time_to_accuracy(times, errors, threshold) -> float | None:
    """The first time after which every error is below `threshold` (None if the last is
    not)."""
    below = np.asarray(errors) < threshold
    if not below[-1]:
        return None
    above = np.flatnonzero(~below)
    return float(times[0] if not len(above) else times[above[-1] + 1])


def run_ours(scene, tree, target, truth, options: ImageFitOptions, thresholds) -> dict:
    evaluations = [0]

    def count():
        evaluations[0] += 1

    init = {path: {COMPARED[path]: START[COMPARED[path]]} for path in MATERIALS}
    start = time.perf_counter()
    fit = fit_image(scene, target, MATERIALS, MODELS, init=init, options=options, tree=tree,
                    progress=count)
    wall = time.perf_counter() - start
    unknowns = fit.unknowns
    index = _compared_index(unknowns)
    times, errors = [], []
    for seconds, y, _cost in fit.trajectory:
        natural = np.asarray(unknowns.clipped_natural(jnp.asarray(y)))
        times.append(fit.compile_s + seconds)
        errors.append(max_relative_error(natural[index], truth))
    final = np.concatenate([np.ravel(fit.results[p].params[COMPARED[p]]) for p in MATERIALS])
    reached = {str(t): time_to_accuracy(times, errors, t) for t in thresholds}
    return {
        "time_to_accuracy_s": reached,
        "evaluations_to_accuracy": {t: None if r is None else _evaluations_before(
            fit, r, evaluations[0]) for t, r in reached.items()},
        "compile_s": round(fit.compile_s, 2),
        "run_s": round(fit.run_s, 2),
        "wall_s": round(wall, 2),
        "evaluations": evaluations[0],
        "s_per_evaluation": round(fit.run_s / max(evaluations[0], 1), 3),
        "steps": fit.steps,
        "status": fit.status,
        "unknowns": unknowns.size,
        "final_error": round(errors[-1], 4),
        "final_compared": np.round(final, 4).tolist(),
        "conductor_fresnel": {p: {k: np.round(fit.results[p].params[k], 3).tolist()
                                  for k in ("reflectivity", "edge_tint")}
                              for p in MATERIALS if COMPARED[p] == "alpha"},
        "check_relative_rms": round(fit.check.error.value, 4),
        "trajectory": [[round(t, 2), round(e, 4)] for t, e in zip(times, errors, strict=True)],
    }


def chunk_samples(scene, rows: int, size: int) -> int:
    """Our camera samples per band and pass so that a band is `rows` image rows of one
    sample each, with the `P + 1` forward-mode values shared out
    (`renderer.inverse.problem`); 0 rows: the default budget (`CHUNK_SAMPLES`), which
    here cuts 128 rows into 2 bands of 97, a third of them padding."""
    if rows <= 0:
        return CHUNK_SAMPLES
    return (Unknowns.of(scene, MATERIALS, MODELS).size + 1) * size * rows


def _compared_index(unknowns) -> np.ndarray:
    """The positions of the compared parameters in `Unknowns.natural`'s vector."""
    out = []
    for name, param, block in zip(unknowns.names, unknowns.params, unknowns.blocks(),
                                  strict=False):
        positions = param.split(np.arange(block.start, block.stop))
        out.extend(np.ravel(positions[COMPARED[name]]).tolist())
    return np.asarray(out)


def _evaluations_before(fit, reached, evaluations) -> int:
    """Evaluations run by the time `reached` (in proportion of run time: they cost alike)."""
    share = (reached - fit.compile_s) / max(fit.run_s, 1e-9)
    return int(np.ceil(np.clip(share, 0.0, 1.0) * evaluations))


def mitsuba_keys(scene, mi_scene) -> dict[str, str]:
    """The Mitsuba parameter key of each compared parameter (meshes are named
    `mesh_<material row>_<double sided>`: `renderer.reference.scene`)."""
    mi = mitsuba()
    params = mi.traverse(mi_scene)
    keys = {}
    for path in MATERIALS:
        row = next(i for i, r in enumerate(scene.materials) if r.name == path)
        leaf = "reflectance.value" if COMPARED[path] == "albedo" else "alpha.value"
        found = [k for k in params.keys() if k.startswith(f"mesh_{row}_") and k.endswith(leaf)]
        if len(found) != 1:
            raise RuntimeError(f"no single Mitsuba parameter for {path} ({leaf}): {found}")
        keys[path] = found[0]
    return keys


def run_mitsuba(scene, target, truth, thresholds, lr: float, iterations: int,
                spp: int) -> dict:
    mi = mitsuba()
    import drjit as dr

    loaded = load_scene(scene, target.width, target.height, spp=spp, integrator="direct")
    integrator = mi.load_dict({"type": "prb", "max_depth": 2})
    params = mi.traverse(loaded.scene)
    keys = mitsuba_keys(scene, loaded.scene)
    reference = mi.TensorXf(np.asarray(target.image, np.float32))
    opt = mi.ad.Adam(lr=lr)
    for path, key in keys.items():
        value = START[COMPARED[path]]
        opt[key] = mi.Color3f(*value) if COMPARED[path] == "albedo" else mi.Float(value)
    params.update(opt)
    times, errors, first = [], [], None
    start = time.perf_counter()
    for it in range(iterations):
        image = mi.render(loaded.scene, params, spp=spp, seed=it, integrator=integrator)
        loss = dr.mean(dr.square(image - reference))
        dr.backward(loss)
        opt.step()
        for path, key in keys.items():
            lo = 0.0 if COMPARED[path] == "albedo" else ALPHA_MIN
            opt[key] = dr.clip(opt[key], lo, 1.0)
        params.update(opt)
        values = np.concatenate([np.ravel(np.asarray(params[k], np.float64))
                                 for k in keys.values()])
        now = time.perf_counter() - start
        first = now if first is None else first
        times.append(now)
        errors.append(max_relative_error(values, truth))
    reached = {str(t): time_to_accuracy(times, errors, t) for t in thresholds}
    steady = (times[-1] - first) / max(iterations - 1, 1)
    return {
        "lr": lr,
        "time_to_accuracy_s": reached,
        "iterations_to_accuracy": {t: None if r is None else int(np.searchsorted(times, r) + 1)
                                   for t, r in reached.items()},
        "first_iteration_s": round(first, 2),
        "s_per_iteration": round(steady, 3),
        "iterations": iterations,
        "total_s": round(times[-1], 2),
        "final_error": round(errors[-1], 4),
        "min_error": round(min(errors), 4),
        "final_compared": np.round(values, 4).tolist(),
        "trajectory": [[round(t, 2), round(e, 4)] for t, e in
                       zip(times[::5], errors[::5], strict=True)],
    }


def cold_fit(folder: str, run):
    """`run()` with our compiled solves dropped and a fresh, empty persistent compilation
    cache in `folder` (JAX's cache object reset so that it opens the new one)."""
    inverse_solve._SOLVES.clear()
    compilation_cache.enable(tempfile.mkdtemp(dir=folder))
    jax_compilation_cache.reset_cache()
    return run()


def compare(ours: dict, theirs: list[dict], thresholds) -> dict:
    """Per threshold: our time, Mitsuba's at its best learning rate, and their ratio (None
    where either never gets there)."""
    comparison = {}
    for key in map(str, thresholds):
        reached = [m for m in theirs if m["time_to_accuracy_s"][key] is not None]
        best = min(reached, key=lambda m: m["time_to_accuracy_s"][key]) if reached else None
        mine = ours["time_to_accuracy_s"][key]
        theirs_s = None if best is None else best["time_to_accuracy_s"][key]
        comparison[key] = {
            "ours_s": None if mine is None else round(mine, 2),
            "mitsuba_s": None if theirs_s is None else round(theirs_s, 2),
            "mitsuba_lr": None if best is None else best["lr"],
            "ratio_ours_over_mitsuba": (None if mine is None or theirs_s is None
                                        else mine / theirs_s)}
    return comparison


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true",
                        help="64 x 64 pixels, 128 target spp, our 8 spp, 60 Mitsuba "
                             "iterations, one learning rate")
    parser.add_argument("--thresholds", type=float, nargs="+", default=None,
                        help="max relative errors of the compared parameters to reach "
                             "(default 0.25 0.15 0.10; quick: 0.5 0.35)")
    parser.add_argument("--size", type=int, default=SIZE, help="image width and height")
    parser.add_argument("--spp", type=int, default=16, help="our samples per pixel")
    parser.add_argument("--rounds", type=int, default=1, help="our solves (proposals)")
    parser.add_argument("--max-steps", type=int, default=20, help="our LM steps per round")
    parser.add_argument("--band-rows", type=int, default=None,
                        help="our image rows per band (0: the default chunk budget; "
                             "default half the image)")
    parser.add_argument("--mitsuba-spp", type=int, default=4, help="Mitsuba's spp per iteration")
    parser.add_argument("--mitsuba-iterations", type=int, default=120)
    parser.add_argument("--mitsuba-lr", type=float, nargs="+", default=[0.02, 0.05])
    parser.add_argument("--repeats", type=int, default=3, help="interleaved repetitions")
    args = parser.parse_args()
    conditions = Conditions.start()
    target_spp = TARGET_SPP
    if args.quick:
        target_spp, args.spp, args.size = 128, 8, 64
        args.mitsuba_iterations, args.mitsuba_lr = 60, args.mitsuba_lr[:1]
    args.thresholds = args.thresholds or ([0.5, 0.35] if args.quick else [0.25, 0.15, 0.10])
    size = args.size
    band_rows = size // 2 if args.band_rows is None else args.band_rows
    mi = mitsuba()
    scene = load_stage(SCENE).scene
    tree = jax.block_until_ready(trace.build(scene.geometry))
    truth = truth_vector(scene)
    start = time.perf_counter()
    target = mitsuba_target(scene, size, size, spp=target_spp, mode="direct+shadows",
                            max_depth=3)
    target_s = time.perf_counter() - start
    options = ImageFitOptions(mode="direct+shadows", spp=args.spp, loss="rel",
                              rounds=args.rounds, max_steps=args.max_steps, check_batches=3,
                              chunk_samples=chunk_samples(scene, band_rows, size))
    with tempfile.TemporaryDirectory(prefix="bench-inverse-jax-") as folder:
        runs = interleaved({
            "ours": lambda: cold_fit(folder, lambda: run_ours(scene, tree, target, truth,
                                                              options, args.thresholds)),
            "mitsuba": lambda: [run_mitsuba(scene, target, truth, args.thresholds, lr,
                                            args.mitsuba_iterations, args.mitsuba_spp)
                                for lr in args.mitsuba_lr]}, args.repeats)
    comparisons = [compare(o, t, args.thresholds)
                   for o, t in zip(runs["ours"], runs["mitsuba"], strict=True)]
    comparison = {}
    for key in map(str, args.thresholds):
        ratios = [c[key]["ratio_ours_over_mitsuba"] for c in comparisons]
        comparison[key] = {**comparisons[0][key], "ratio_ours_over_mitsuba": (
            spread(ratios) if None not in ratios else None),
            "reached_in_repetitions": sum(r is not None for r in ratios)}
    both = [k for k, v in comparison.items() if v["ratio_ours_over_mitsuba"] is not None]
    headline = min(both, key=float) if both else None
    ratio = None if headline is None else comparison[headline]["ratio_ours_over_mitsuba"]
    ours, theirs = runs["ours"][0], runs["mitsuba"][0]
    conditions.emit({
        "benchmark": "inverse rendering time to accuracy, ours / Mitsuba prb + Adam",
        "quick": args.quick,
        "mitsuba_variant": mi.variant(),
        "jax_device": str(jax.devices()[0]),
        "scene": SCENE.name,
        "image": [size, size],
        "target": {"source": target.source, "seconds": round(target_s, 2)},
        "compared_parameters": {p: COMPARED[p] for p in MATERIALS},
        "truth": np.round(truth, 4).tolist(),
        "start": START,
        "thresholds_max_relative_error": args.thresholds,
        "settings": {"ours": {"mode": options.mode, "spp": options.spp, "loss": options.loss,
                              "models": dict(zip(MATERIALS, MODELS, strict=True)),
                              "rounds": options.rounds, "max_steps": options.max_steps,
                              "chunk_samples": options.chunk_samples,
                              "band_rows": band_rows},
                     "mitsuba": {"integrator": "prb", "max_depth": 2, "optimizer": "mi.ad.Adam",
                                 "loss": "mse", "spp": args.mitsuba_spp,
                                 "iterations": args.mitsuba_iterations,
                                 "learning_rates": args.mitsuba_lr},
                     "repeats": args.repeats},
        "ours": ours,
        "mitsuba": theirs,
        "ours_compile_s_per_repetition": [o["compile_s"] for o in runs["ours"]],
        "time_to_accuracy": comparison,
        "headline_threshold": None if headline is None else float(headline),
        "time_to_accuracy_ratio_ours_over_mitsuba": ratio,
        "target_ratio": 1.0,
        "meets_target": ratio is not None and ratio["median"] <= 1.0,
    })


if __name__ == "__main__":
    main()
