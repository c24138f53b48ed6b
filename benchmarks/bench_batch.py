"""Batches in this process against a Dask `LocalCluster`: fits and compare renders.

Two batches of units of work (`common.units`), each run in this process and on a
`LocalCluster` of `--workers` worker processes (`common.cluster.local_cluster`: the CPUs of
this process shared out among them):

- **fits**: the 51 measured RGL materials of `../shared/data/nbrdf_rgl.npz`, measured by the
  virtual gonioreflectometer (`eval` mode, `specular` plan, `--count` pairs), written as
  sample files and fitted with each of `--models` by `fitting.batch.fit_files` (fit groups of
  16 files: `fitting.units`); 51 × 3 = 153 fits by default.
- **renders**: the compare renders of two project scenes (`scenes/glossy-corner.usda`,
  `scenes/cornell-glossy.usda`) through `renderer.compare.paired.PairedRenders.prefetch`:
  modes `direct` and `path`, the truth and one Lambertian swap per ground-truth material,
  `--batches` seed batches each (one unit per batch).

Each configuration runs once to warm up (the in-process run compiles and fills the
persistent compilation cache, which the workers then load from; the cluster run starts its
workers and loads the kernels); then the two are timed interleaved (`conditions.interleaved`:
in process, cluster, in process, cluster, ... `--repeats` times, at least 3), each
repetition with its own seed (fits) or base seed (renders), so that no result is reused, and
`speedup` is the median of the per-repetition ratios with its min and max
(`conditions.spread`). Every timed cluster result is checked equal to the in-process one of
its repetition.

Output (one JSON object): per batch, `tasks`, the wall seconds and tasks per second in
process and on the cluster, `speedup` and `scaling_efficiency` (speedup / workers); the
scheduler's `overhead_ms_per_task` (the wall time per unit of a batch of no-op units, all
submitted at once, through the same `Runner`; target: at most 10 ms); and the run's
`conditions` (`benchmarks/conditions.py`: the figures are only as good as the CPUs that were
free).

Run: `.venv/bin/python benchmarks/bench_batch.py [--workers 2] [--count 1024] [--quick]`
(`--quick`: 16 materials, one model (`ggx+lambert`), `glossy-corner` alone in mode `path` at
32 x 32, 2 seed batches: the warm-ups, which compile in this process and load the kernels in
every worker, are most of the time)

The module imports JAX and the workbench inside its functions only: the workers of a
`LocalCluster` start by importing the script that started them (Python's `spawn`), and
must not import JAX before their set-up (`common.worker_setup`).
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

from conditions import Conditions, interleaved, ratio_spread

from common.cluster import cluster_client
from common.compilation_cache import enable as enable_compilation_cache
from common.units import Runner, Unit

ROOT = Path(__file__).resolve().parents[1]
WEIGHTS = ROOT.parent / "shared" / "data" / "nbrdf_rgl.npz"
SCENES = ("glossy-corner.usda", "cornell-glossy.usda")
MODES = ("direct", "path")
NOOP_UNITS = 200
TARGET_OVERHEAD_MS = 10.0
"""The scheduler's cost per unit must stay far below a unit's (a fit group: about a
second; a render batch: tens of milliseconds and more)."""


def worker_settings():
    """What `common.worker_setup` did on a worker."""
    from common import worker_setup

    return worker_setup.settings()


def noop(index: int) -> int:
    """A unit that does nothing (the scheduler's cost alone)."""
    return index


def write_samples(folder: Path, count: int, materials: int | None) -> list[Path]:
    """The RGL materials (the first `materials`, or all) measured and written as sample
    files."""
    from brdf import NeuralBRDF
    from fitting import gonio, load_source, plans, save

    paths = []
    for name, model in list(NeuralBRDF.load_all(WEIGHTS).items())[:materials]:
        source = load_source(model)
        samples = gonio.measure_eval(source, plans.specular(source.bsdf, count, seed=0))
        path = folder / f"{name}.npz"
        save(samples, path)
        paths.append(path)
    return paths


def fit_batch_run(paths, models, starts, seed, client):
    from fitting.batch import fit_files

    start = time.perf_counter()
    files = fit_files(paths, models, starts=starts, seed=seed, progress=False, client=client)
    wall = time.perf_counter() - start
    failed = [f.error for f in files if not f.ok]
    if failed:
        raise RuntimeError(f"fits failed: {failed[:3]}")
    return wall, [(r.params, r.losses) for f in files for r in f.results]


def scene_renders(scenes):
    """Per scene of `scenes`: its `PairedRenders` arguments and the model sets to render."""
    import numpy as np

    from brdf import Lambertian
    from renderer import trace
    from renderer.compare.material_fits import fittable
    from renderer.scene import MaterialLayout
    from renderer.usd import load_stage

    out = []
    for name in scenes:
        scene = load_stage(ROOT / "scenes" / name).scene
        sets = {"truth": {}}
        for record in filter(fittable, scene.materials):
            sets[record.name] = {record.name: Lambertian(np.full(3, 0.5, np.float32))}
        layout = MaterialLayout.of([[models.get(r.name, r.model) for r in scene.materials]
                                    for models in sets.values()])
        scene = dataclasses.replace(scene, layout=layout)
        out.append((scene, trace.build(scene.geometry), sets))
    return out


def render_batch_run(prepared, modes, args, seed, client):
    from renderer.compare.paired import PairedRenders

    runner = Runner(client)
    start = time.perf_counter()
    images = []
    for scene, tree, sets in prepared:
        renders = PairedRenders(scene, tree, width=args.width, height=args.width,
                                spp_per_batch=args.spp, seed=seed, max_depth=4,
                                runner=runner)
        wanted = [(mode, name, models, args.batches) for mode in modes
                  for name, models in sets.items()]
        renders.prefetch(wanted)
        images += [renders.batches(*w) for w in wanted]
    return time.perf_counter() - start, images


def overhead_ms(client) -> float:
    units = [Unit(f"noop-{time.time_ns()}-{i}", noop, (i,)) for i in range(NOOP_UNITS)]
    start = time.perf_counter()
    outcomes = Runner(client).run(units)
    wall = time.perf_counter() - start
    assert all(o.ok for o in outcomes)
    return 1000 * wall / NOOP_UNITS


def figures(tasks, here_s: list[float], there_s: list[float], workers) -> dict:
    """Medians of the interleaved repetitions' seconds, and the speedup's spread."""
    import numpy as np

    here, there = float(np.median(here_s)), float(np.median(there_s))
    speedup = ratio_spread(here_s, there_s)
    return {"tasks": tasks, "in_process_s": round(here, 2), "cluster_s": round(there, 2),
            "in_process_tasks_per_s": round(tasks / here, 2),
            "cluster_tasks_per_s": round(tasks / there, 2), "speedup": speedup,
            "scaling_efficiency": round(speedup["median"] / workers, 3)}


def paired(run, repeats: int, first_seed: int, client):
    """`run(seed, client)` in process and on the cluster, interleaved `repeats` times with
    the seeds `first_seed`, `first_seed + 1`, ... (the same seed for both sides of a
    repetition): the seconds of each side and whether every pair of results is equal."""
    seeds = {"here": iter(range(first_seed, first_seed + repeats)),
             "there": iter(range(first_seed, first_seed + repeats))}
    runs = interleaved({"here": lambda: run(next(seeds["here"]), None),
                        "there": lambda: run(next(seeds["there"]), client)}, repeats)
    seconds = {side: [t for t, _ in results] for side, results in runs.items()}
    pairs = zip(runs["here"], runs["there"], strict=True)
    return seconds, [(a, b) for (_, a), (_, b) in pairs]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--count", type=int, default=1024, help="pairs per material")
    parser.add_argument("--models", default=None,
                        help="default lambert,ggx+lambert,beckmann+lambert")
    parser.add_argument("--starts", type=int, default=4)
    parser.add_argument("--width", type=int, default=None,
                        help="render width and height (default 48)")
    parser.add_argument("--spp", type=int, default=4, help="samples per pixel per batch")
    parser.add_argument("--batches", type=int, default=None, help="seed batches (default 4)")
    parser.add_argument("--repeats", type=int, default=3, help="interleaved repetitions")
    parser.add_argument("--quick", action="store_true",
                        help="16 materials, 1 model, 1 scene in mode path at 32 x 32, "
                             "2 seed batches")
    args = parser.parse_args()
    args.models = args.models or ("ggx+lambert" if args.quick else
                                  "lambert,ggx+lambert,beckmann+lambert")
    scenes, modes = (SCENES[:1], ("path",)) if args.quick else (SCENES, MODES)
    args.width = args.width or (32 if args.quick else 48)
    args.batches = args.batches or (2 if args.quick else 4)
    materials = 16 if args.quick else None
    conditions = Conditions.start()
    import numpy as np

    enable_compilation_cache()
    models = [m.strip() for m in args.models.split(",") if m.strip()]
    with tempfile.TemporaryDirectory() as folder:
        t0 = time.perf_counter()
        paths = write_samples(Path(folder), args.count, materials)
        measure_s = time.perf_counter() - t0
        prepared = scene_renders(scenes)

        def fits(seed, client):
            return fit_batch_run(paths, models, args.starts, seed, client)

        def renders(seed, client):
            return render_batch_run(prepared, modes, args, seed, client)

        fits(0, None)  # warm-up: compiles
        renders(0, None)
        t0 = time.perf_counter()
        with cluster_client(workers=args.workers) as client:
            client.wait_for_workers(args.workers)
            start_s = time.perf_counter() - t0
            fits(0, client)  # warm-up: starts the workers' kernels
            renders(0, client)
            fit_s, fit_pairs = paired(fits, args.repeats, 1, client)
            render_s, render_pairs = paired(lambda seed, c: renders(100 * seed, c),
                                            args.repeats, 1, client)
            noop_ms = overhead_ms(client)
            settings = list(client.run(worker_settings).values())
    fit_tasks = len(models) * -(-len(paths) // 16)
    render_tasks = sum(len(modes) * len(sets) * args.batches for *_, sets in prepared)
    conditions.emit({
        "benchmark": "batch",
        "quick": args.quick,
        "workers": args.workers,
        "fits": {**figures(fit_tasks, fit_s["here"], fit_s["there"], args.workers),
                 "fits": len(fit_pairs[0][0]), "materials": len(paths), "models": models,
                 "pairs_per_material": args.count, "starts": args.starts,
                 "identical": all(repr(a) == repr(b) for a, b in fit_pairs)},
        "renders": {**figures(render_tasks, render_s["here"], render_s["there"], args.workers),
                    "scenes": list(scenes), "modes": list(modes),
                    "size": [args.width, args.width], "spp_per_batch": args.spp,
                    "identical": all(np.array_equal(a, b)
                                     for here, there in render_pairs
                                     for a, b in zip(here, there, strict=True))},
        "overhead_ms_per_task": round(noop_ms, 3),
        "target_overhead_ms_per_task": TARGET_OVERHEAD_MS,
        "meets_target": noop_ms <= TARGET_OVERHEAD_MS,
        "worker_threads": [s["threads"] for s in settings],
        "workers_imported_jax_first": any(s["jax_imported_first"] for s in settings),
        "cluster_start_s": round(start_s, 2),
        "measure_s": round(measure_s, 2),
    }, indent=None)


if __name__ == "__main__":
    main()
