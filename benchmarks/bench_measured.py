"""Fitting analytic models to the 51 measured RGL materials; prints one JSON object.

Each material of `../shared/data/nbrdf_rgl.npz` (a `brdf.NeuralBRDF`) is measured by the
virtual gonioreflectometer in mode `eval` on the `specular` plan (`--count` pairs: `wo`
uniform, `wi` from the material's own sampler mixed with 20 % uniform, so the samples find the
specular peaks and the weights stay unbiased), through the Mitsuba Python BSDF wrapper. Then
each of `lambert`, `blinn-phong+lambert`, `beckmann+lambert` and `ggx+lambert` is fitted to
all 51 sample sets in one batched, compiled solve (`fitting.fitter.fit_batch`, log loss,
Levenberg-Marquardt, `--starts` starting points per material).

Output: `total_s` (loading, measuring and fitting), `fit_s` and `time_per_fit_s` (fitting
only, over the 204 fits), per model the compile and run seconds, and the loss table: the
median, 90th percentile and maximum of the log loss over the materials, the worst materials,
and how many materials each model fits best.

No ratio is compared, so nothing is interleaved; the JSON carries the run's `conditions`
(`benchmarks/conditions.py`).

Run: `.venv/bin/python benchmarks/bench_measured.py [--count 4096] [--starts 4] [--quick]`
(`--quick`: 1024 pairs and 2 starts per material)
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from conditions import Conditions

from brdf import NeuralBRDF
from brdf.mitsuba.runtime import variant
from fitting import gonio, load_source, plans
from fitting.fitter import fit_batch

WEIGHTS = Path(__file__).resolve().parents[2] / "shared" / "data" / "nbrdf_rgl.npz"
MODELS = ("lambert", "blinn-phong+lambert", "beckmann+lambert", "ggx+lambert")
WORST = 5


def measure_all(materials: dict, count: int, seed: int) -> list:
    """One `Samples` per material: mode `eval` on its own `specular` plan."""
    sets = []
    for model in materials.values():
        source = load_source(model)
        plan = plans.specular(source.bsdf, count, seed=seed)
        sets.append(gonio.measure_eval(source, plan))
    return sets


def loss_summary(names: list[str], losses: np.ndarray) -> dict:
    order = np.argsort(losses)[::-1]
    return {
        "median": float(np.median(losses)),
        "p90": float(np.percentile(losses, 90)),
        "max": float(losses.max()),
        "worst": [{"material": names[i], "log_loss": float(losses[i])} for i in order[:WORST]],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--count", type=int, default=None,
                        help="pairs per material (default 4096)")
    parser.add_argument("--starts", type=int, default=None,
                        help="starting points per fit (default 4)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--quick", action="store_true", help="1024 pairs, 2 starts")
    args = parser.parse_args()
    args.count = args.count or (1024 if args.quick else 4096)
    args.starts = args.starts or (2 if args.quick else 4)
    conditions = Conditions.start()

    start = time.perf_counter()
    materials = NeuralBRDF.load_all(WEIGHTS)
    names = list(materials)
    sets = measure_all(materials, args.count, args.seed)
    measure_s = time.perf_counter() - start

    fits, table = {}, {}
    for model in MODELS:
        t0 = time.perf_counter()
        results = fit_batch(model, sets, loss="log", starts=args.starts, seed=args.seed)
        seconds = time.perf_counter() - t0
        losses = np.array([r.losses["log"] for r in results])
        fits[model] = {
            "seconds": round(seconds, 2),
            "compile_s": round(results[0].time_compile, 2),
            "run_s": round(sum(r.time_run for r in results), 2),
            "converged": sum(r.converged for r in results),
            "finite": int(np.isfinite(losses).sum()),
        }
        table[model] = losses
    fit_s = sum(f["seconds"] for f in fits.values())
    best = np.argmin(np.stack([table[m] for m in MODELS]), axis=0)
    result = {
        "benchmark": "measured",
        "quick": args.quick,
        "mitsuba_variant": variant(),
        "materials": len(names),
        "models": list(MODELS),
        "plan": {"name": "specular", "count": args.count, "seed": args.seed},
        "pairs_per_material": int(np.median([len(s) for s in sets])),
        "starts": args.starts,
        "load_and_measure_s": round(measure_s, 2),
        "fit_s": round(fit_s, 2),
        "time_per_fit_s": round(fit_s / (len(names) * len(MODELS)), 4),
        "total_s": round(time.perf_counter() - start, 2),
        "fits": fits,
        "loss_table": {m: loss_summary(names, table[m]) for m in MODELS},
        "best_model_counts": {m: int(np.sum(best == k)) for k, m in enumerate(MODELS)},
    }
    conditions.emit(result)


if __name__ == "__main__":
    main()
