"""Throughput of the virtual gonioreflectometer; prints one JSON object.

- mode `eval`: `fitting.gonio.measure` of a gold GGX `roughconductor` on 100,000 stratified
  uniform pairs (plan, one vectorised Mitsuba `eval`, validation), best of 5 after a warm-up
  (the warm-up pays Dr.Jit's kernel compile, reported as `first_s`). Target >= 1e6 samples/s.
- mode `image`: the same BSDF on a sphere, 8 light directions at 256 x 256 pixels and 16 spp,
  one cold job (scene load, pixel geometry, kernel compile, 8 renders, pixels to samples).
  Target < 10 s.

No ratio is compared, so nothing is interleaved; the JSON carries the run's `conditions`
(`benchmarks/conditions.py`).

Run: `.venv/bin/python benchmarks/bench_gonio.py [--quick]` (`--quick`: best of 3 in eval
mode, and 4 lights at 128 x 128 and 4 spp in image mode, whose target is then not tested)
"""

from __future__ import annotations

import argparse
import time

from conditions import Conditions

from fitting import gonio

GOLD = {"type": "roughconductor", "distribution": "ggx", "alpha": 0.1, "material": "Au"}
PAIRS = 100_000


def bench_eval(runs: int) -> dict:
    start = time.perf_counter()
    gonio.measure(GOLD, mode="eval", plan="uniform", count=PAIRS, seed=0)
    first = time.perf_counter() - start
    times = []
    for seed in range(1, runs + 1):
        start = time.perf_counter()
        samples = gonio.measure(GOLD, mode="eval", plan="uniform", count=PAIRS, seed=seed).samples
        times.append(time.perf_counter() - start)
    best = min(times)
    return {
        "pairs": len(samples),
        "first_s": round(first, 4),
        "runs": runs,
        "best_s": round(best, 4),
        "samples_per_s": round(len(samples) / best),
        "target_samples_per_s": 1_000_000,
        "meets_target": len(samples) / best >= 1e6,
    }


def bench_image(lights: int, resolution: int, spp: int) -> dict:
    start = time.perf_counter()
    m = gonio.measure(GOLD, mode="image", lights=lights, resolution=resolution, spp=spp, seed=0,
                      progress=False)
    seconds = time.perf_counter() - start
    full = (lights, resolution, spp) == (8, 256, 16)
    return {
        "lights": lights,
        "resolution": resolution,
        "spp": spp,
        "samples": len(m.samples),
        "seconds": round(seconds, 3),
        "samples_per_s": round(len(m.samples) / seconds),
        "target_s": 10.0,
        "meets_target": seconds < 10.0 if full else None,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer runs, a smaller image job")
    args = parser.parse_args()
    conditions = Conditions.start()
    from brdf.mitsuba.runtime import variant

    result = {"benchmark": "gonio", "quick": args.quick, "mitsuba_variant": variant()}
    result["eval"] = bench_eval(3 if args.quick else 5)
    result["image"] = bench_image(*((4, 128, 4) if args.quick else (8, 256, 16)))
    conditions.emit(result)


if __name__ == "__main__":
    main()
