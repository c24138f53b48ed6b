"""Mode `radiosity`: seconds per stage against the patch count, the error against mode `path`
at each patch budget, and the command's seconds; prints one JSON object.

1. **`budgets`**: for each patch budget of `--budgets` (default 512, 1024, 2048, 4096) on
   the diffuse Cornell box (`../shared/data/usd/cornell-box.usda` with its materials'
   Lambertian parts, `renderer.integrators.radiosity.diffuse_scene`): the patches, the
   seconds of the form-factor queries (`form_factors`), of the form-factor kernel's compile
   (`compile`), of the shooting arithmetic (`solve`), of the first shot, the passes, the
   rays traced and the residual; then the render at `--size` × `--size` (seconds of its
   compile and its run), and the error of its luminance against a path-traced reference of
   `--batches` independent batches of `--spp` samples per pixel (`max_depth = -1`), outside
   the light and the pixels next to it: the mean and the 90th percentile of the per-pixel
   relative error, for `gouraud` and `flat` shading, beside the reference's own mean
   relative standard error (what of the error is the reference's noise).
2. **`command`**: `brdf-scene render SCENE --mode radiosity --width 96 --height 96` in a
   fresh interpreter, for each scene of `--scenes` (default `scenes/cornell-glossy.usda` and
   the Cornell box): wall seconds and CPU seconds (user + system of the child), against the
   reference measured in the same run, the same command in mode `path` (16 spp, the
   default), the two interleaved (`conditions.interleaved`, at least three rounds): the
   median wall and CPU seconds of each with their spread, and `ratio`, radiosity's wall
   seconds over path's. Target: at most `TARGET_S` wall seconds, compile included.

The JSON carries the run's `conditions` (`benchmarks/conditions.py`: load before and after,
machine, versions, commit). `--quick` measures two budgets (512, 2048) at 256 spp per batch
and the command on `cornell-glossy` only.

Run: `.venv/bin/python benchmarks/bench_radiosity.py [--budgets 512,1024,2048,4096]
[--size 16] [--spp 1024] [--batches 4] [--quick]`
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from conditions import Conditions, interleaved, ratio_spread, spread
from scipy import ndimage

from renderer import trace
from renderer.integrators.radiosity import default_max_edge, diffuse_scene, solve_scene
from renderer.rendering import RenderOptions, render
from renderer.usd import load_stage

ROOT = Path(__file__).resolve().parents[1]
CORNELL = ROOT.parent / "shared" / "data" / "usd" / "cornell-box.usda"
TARGET_S = 5.0
LUMA = np.array([0.2126, 0.7152, 0.0722])


def errors(image, batches) -> dict:
    """Per-pixel relative error of `image`'s luminance against the mean of `batches`
    outside the light (and its neighbours) and the black pixels."""
    ref = (batches @ LUMA).mean(axis=0)
    se = (batches @ LUMA).std(axis=0, ddof=1) / np.sqrt(len(batches))
    light = ndimage.binary_dilation(batches.mean(axis=0).max(axis=-1) > 1.0)
    mask = ~light & (ref > 0.01)
    rel = np.abs(image @ LUMA - ref)[mask] / ref[mask]
    return {"mean": float(rel.mean()), "p90": float(np.quantile(rel, 0.9)),
            "bias": float(((image @ LUMA - ref)[mask] / ref[mask]).mean()),
            "reference_rel_se": float((se[mask] / ref[mask]).mean()), "pixels": int(mask.sum())}


def budgets(values, size: int, spp: int, batches: int) -> list[dict]:
    scene = diffuse_scene(load_stage(CORNELL).scene)[0]
    tree = trace.build(scene.geometry)
    common = dict(width=size, height=size)
    reference = np.stack([render(scene, RenderOptions(mode="path", spp=spp, seed=100 + b,
                                                      **common), tree=tree).image
                          for b in range(batches)])
    rows = []
    for budget in values:
        edge = default_max_edge(scene, budget)
        solution = solve_scene(scene, tree, max_edge=edge)
        row = {"budget": budget, "patches": solution.patches.count,
               "passes": solution.passes, "queries": solution.queries,
               "residual": solution.residual,
               "seconds": {k: round(v, 3) for k, v in solution.times.items()}}
        for shading in ("gouraud", "flat"):
            result = render(scene, RenderOptions(mode="radiosity", spp=spp * batches, seed=3,
                                                 patch_size=edge, shading=shading, **common),
                            tree=tree)
            row[shading] = errors(result.image, reference)
            row["seconds"][f"render_{shading}"] = round(result.render_s, 3)
            row["seconds"][f"render_compile_{shading}"] = round(result.compile_s, 3)
        rows.append(row)
        print(json.dumps(row), file=sys.stderr, flush=True)
    return rows


def command(scene: Path, mode: str) -> dict:
    """Wall and CPU seconds of `brdf-scene render SCENE --mode MODE` at 96 × 96."""
    with tempfile.TemporaryDirectory() as out:
        argv = [sys.executable, "-c", "from renderer.cli import main; main()",
                "render", str(scene), "--mode", mode, "--width", "96", "--height", "96",
                "-o", str(Path(out) / "out.exr"), "--no-preview"]
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        start = time.perf_counter()
        proc = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, check=True)
        wall = time.perf_counter() - start
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {"wall_s": round(wall, 2), "cpu_s": round(cpu, 2),
            "stages": [line for line in proc.stderr.splitlines() if " in " in line]}


def command_figures(scene: Path, repeats: int) -> dict:
    """`command` in both modes, interleaved `repeats` times: medians with their spread, the
    per-round wall ratio radiosity / path, and whether the median meets `TARGET_S`."""
    runs = interleaved({mode: (lambda mode=mode: command(scene, mode))
                        for mode in ("radiosity", "path")}, repeats)
    out = {mode: {"wall_s": spread([r["wall_s"] for r in results]),
                  "cpu_s": spread([r["cpu_s"] for r in results]),
                  "stages": results[-1]["stages"]}
           for mode, results in runs.items()}
    out["ratio"] = ratio_spread([r["wall_s"] for r in runs["radiosity"]],
                                [r["wall_s"] for r in runs["path"]])
    out["target_s"] = TARGET_S
    out["meets_target"] = out["radiosity"]["wall_s"]["median"] <= TARGET_S
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--budgets", default="512,1024,2048,4096")
    parser.add_argument("--size", type=int, default=16)
    parser.add_argument("--spp", type=int, default=1024)
    parser.add_argument("--batches", type=int, default=4)
    parser.add_argument("--scenes", default=f"scenes/cornell-glossy.usda,{CORNELL}")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--quick", action="store_true",
                        help="two budgets at 256 spp, the command on cornell-glossy only")
    args = parser.parse_args()
    if args.quick:
        args.budgets, args.spp, args.scenes = "512,2048", 256, "scenes/cornell-glossy.usda"
    conditions = Conditions.start()
    commands = {Path(scene).name: command_figures(Path(scene), args.repeats)
                for scene in args.scenes.split(",")}
    rows = budgets([int(b) for b in args.budgets.split(",")], args.size, args.spp,
                   args.batches)
    conditions.emit({"command": commands, "budgets": rows, "size": args.size,
                     "spp": args.spp, "batches": args.batches, "quick": args.quick})


if __name__ == "__main__":
    main()
