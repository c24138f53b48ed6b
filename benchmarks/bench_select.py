"""Model selection: its time, and whether its decisions are those of 16 times the samples.

The comparison pipeline (`renderer.compare`) decides per material which candidate model is
good enough from paired renders with confidence bounds. A decision taken at the default
budget should be the decision taken with far more samples: this script runs the selection on
the project's scenes at `SPP` samples per pixel (in `BATCHES` batches, up to `MAX_SPP`), and
again at 16 times each of them, with the same fits and the same Mitsuba reference, and
reports per material both choices (model and status), how often they agree, and the time of
each run (compile included: a fresh process compiles each mode once per scene).

A material that the short run calls `undecided` agrees when the long run's choice is the
short run's chosen model; a decided choice must be the same model.

**The pairs' variance reduction**: each candidate decision of the short run records its
pairing gain (`renderer.statistics.errors.pair_gain`: the variance two independent renders
would give the difference, over the paired difference's, with the truth's samples shared);
the script reports its median and range over the candidates whose pair is not identical
(an exact candidate's difference has no variance at all).

Prints one JSON object with the run's `conditions`: `agreement` (fraction of materials),
`undecided` (materials the short run left undecided), `time_s`, `time_16x_s`, `pair_gain`
and the per-material table. The two times are one run each and mostly compile (each mode
compiles once per scene in either run), so no ratio of them is claimed: repeating both three
times to give it a spread would triple the script's cost for a figure that says little about
the selection.

`python benchmarks/bench_select.py [--quick] [--scene NAME ...]` (`--quick`: one scene,
smaller images; `--scene`: these of `SCENES` only, at the full size).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import tempfile
import time
from pathlib import Path

import numpy as np
from conditions import Conditions

from common import compilation_cache
from renderer.compare import CompareOptions, compare_scenes
from renderer.compare.material_fits import FitSettings

ROOT = Path(__file__).resolve().parents[1]
SCENES = ("cornell-glossy", "glossy-corner", "material-lineup")
SPP, BATCHES, MAX_SPP = 32, 4, 128
OPTIONS = CompareOptions(models=("lambert", "ggx", "ggx+lambert"), modes=("path",),
                         width=48, height=48, spp=SPP, batches=BATCHES, max_spp=MAX_SPP,
                         reference_spp=512, max_depth=6, tolerance=0.05,
                         scene_pairs=20_000, fit=FitSettings(count=4000, starts=2))


def _choices(results) -> dict:
    return {f"{Path(s.scene).stem}:{m.rsplit('/', 1)[-1]}": (c.model, c.status.value)
            for s in results.scenes if s.selection
            for m, c in s.selection.materials.items()}


def _pair_gains(results) -> list[float]:
    return sorted(d.pair_gain for s in results.scenes if s.selection
                  for c in s.selection.materials.values() for d in c.candidates
                  if math.isfinite(d.pair_gain))


def _agree(short: tuple, long: tuple) -> bool:
    return short[0] == long[0]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="one scene, 32 x 32 pixels")
    parser.add_argument("--scene", action="append", choices=SCENES,
                        help="run only this scene (repeatable; default: all)")
    args = parser.parse_args()
    conditions = Conditions.start()
    scenes, options = tuple(args.scene or SCENES), OPTIONS
    if args.quick:
        scenes = SCENES[1:2]
        options = dataclasses.replace(options, width=32, height=32)
    long = dataclasses.replace(options, spp=16 * options.spp, max_spp=16 * options.max_spp)
    compilation_cache.enable()
    paths = [ROOT / "scenes" / f"{s}.usda" for s in scenes]
    with tempfile.TemporaryDirectory() as tmp:
        cache = Path(tmp) / "cache"  # shared: same fits and references for both runs
        start = time.perf_counter()
        short_results = compare_scenes(paths, options, Path(tmp) / "short", cache_dir=cache)
        short_s = time.perf_counter() - start
        start = time.perf_counter()
        long_results = compare_scenes(paths, long, Path(tmp) / "long", cache_dir=cache)
        long_s = time.perf_counter() - start
    short, full = _choices(short_results), _choices(long_results)
    rows = {k: {"short": short[k], "long": full.get(k)} for k in short}
    agree = [_agree(v["short"], v["long"]) for v in rows.values() if v["long"]]
    gains = _pair_gains(short_results)
    conditions.emit({
        "benchmark": "selection agreement with 16x the samples",
        "quick": args.quick,
        "scenes": list(scenes),
        "spp": [options.spp, options.max_spp], "spp_16x": [long.spp, long.max_spp],
        "materials": len(agree),
        "agreement": sum(agree) / max(len(agree), 1),
        "undecided": sum(v["short"][1] == "undecided" for v in rows.values()),
        "time_s": round(short_s, 1),
        "time_16x_s": round(long_s, 1),
        "pair_gain": {"median": float(np.median(gains)) if gains else None,
                      "min": gains[0] if gains else None, "max": gains[-1] if gains else None,
                      "candidates": len(gains)},
        "decisions": rows,
    })


if __name__ == "__main__":
    main()
