"""Mode `path` against Mitsuba 3's `path` integrator: error against time; prints one JSON object.

The scene is the Cornell box of `../shared/data/usd/cornell-box.usda` with its materials'
Lambertian parts (`renderer.integrators.radiosity.diffuse_scene`): Mitsuba has no plugin for the file's
`UsdPreviewSurface` lobe sum, and its Python-BSDF wrapper would time the wrapper, not Mitsuba.
At `--size` × `--size` (default 256) and `max_depth = 8`:

1. a Mitsuba `path` reference at `--reference-spp` (default 4096) spp (`llvm_ad_rgb`);
2. our `path` mode and Mitsuba's `path` at each of `--spp` (default 4, 16, 64, 256), each
   timed after a warm-up render of the same shape (our time excludes compilation, reported
   apart; Mitsuba's kernels are cached by Dr.Jit after the warm-up), and the relative MSE
   (`renderer.statistics.metrics.rel_mse`) of each image against the reference;
3. the **equal-error time ratio**: `log t` is fitted linearly in `log relMSE` for each
   renderer, and the ratio of our fitted time to Mitsuba's is taken at the geometric middle
   of the error range both cover (`ratio_at_errors` lists it at each of our errors too);
4. a **profile** of one bounce of our bounce loop on the Cornell box's own paths: the time
   of the whole bounce, of its closest-hit intersection and of its shadow rays, and their
   share; and `profile.stages`, the share of each stage of the bounce (named scopes) in the
   kernel time of the compiled loop under `jax.profiler`, with the busy fraction of the
   threads;
5. the plot of error against time for both, written to `--plot` (PNG) when given.

**Large scene** (`--large`, section `large_scene`, in place of the Cornell box): a generated
stage (`write_large_stage`) of a 250,000-triangle terrain (diffuse) under 16 instances of one
20,480-triangle sphere (GGX gold, α 0.2, Mitsuba's `roughconductor`), all through one
`PointInstancer` (so 577,680 triangles are shown, 270,480 stored), lit by a distant light and
a dome, at `--large-size` (default 128) with `max_depth = 4`: the equal-error time ratio as
above (Mitsuba instancing through `shapegroup`/`instance`), and what bounds ours: the ray
throughput of our engine and of Mitsuba on the scene's camera rays and on rays leaving the
surfaces they hit.

**Repetitions.** Each renderer's whole curve (every `--spp`) is one call, and the two are
interleaved (`conditions.interleaved`: ours, Mitsuba, ours, Mitsuba, ...) `--repeats` times
(at least 3), each repetition with its own seeds; the equal-error ratio of each repetition
pairs that repetition's two curves, and `equal_error_time_ratio.ratio` is their median with
min and max (`conditions.spread`, flagged above 20 % spread). `curve` and the plot show the
first repetition; `per_repetition` has every repetition's fit.

Prints one JSON object with the run's `conditions`.

Run: `.venv/bin/python benchmarks/bench_path.py [--size 256] [--plot bench_path.png]
[--repeats 3] [--quick]`, or `.venv/bin/python benchmarks/bench_path.py --large [--quick]`
(`--quick`: Cornell box at 64 × 64, 4-64 spp against 1024, no profile; large scene at
64 × 64, 4 and 16 spp against 256)
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from conditions import Conditions, interleaved, spread

from common.compilation_cache import enable as enable_compilation_cache
from common.compiler_options import compiler_options
from renderer import trace
from renderer.integrators.base import Rays
from renderer.integrators.path import PathIntegrator
from renderer.integrators.radiosity import diffuse_scene
from renderer.reference.scene import render_reference
from renderer.rendering import RenderOptions, render
from renderer.statistics.metrics import rel_mse
from renderer.trace.camera import generate_rays
from renderer.trace.surface import surface_at
from renderer.usd import load_stage

CORNELL = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "usd" / "cornell-box.usda"
MAX_DEPTH = 8


def ours(scene, tree, size: int, spp: int, seed: int) -> tuple[np.ndarray, float, float]:
    """Our render: `(image, render seconds, compile seconds)`."""
    options = RenderOptions(mode="path", width=size, height=size, spp=spp, seed=seed,
                            max_depth=MAX_DEPTH)
    result = render(scene, options, tree=tree)
    return result.image, result.render_s, result.compile_s


def mitsuba(scene, size: int, spp: int, seed: int) -> tuple[np.ndarray, float]:
    ref = render_reference(scene, size, size, spp, integrator="path", max_depth=MAX_DEPTH,
                           seed=seed)
    return ref.image, ref.render_s


def equal_error_ratio(ours_pts, mitsuba_pts) -> dict:
    """Fits `log t = a + b log e` per renderer; the ratio of fitted times at shared errors."""
    (eo, to), (em, tm) = (np.log(np.array(p).T) for p in (ours_pts, mitsuba_pts))
    fit_o, fit_m = np.polyfit(eo, to, 1), np.polyfit(em, tm, 1)
    lo, hi = max(eo.min(), em.min()), min(eo.max(), em.max())
    middle = 0.5 * (lo + hi)

    def ratio(e):
        return float(np.exp(np.polyval(fit_o, e) - np.polyval(fit_m, e)))

    return {
        "ratio": ratio(middle),
        "at_rel_mse": float(np.exp(middle)),
        "errors_overlap": bool(lo <= hi),
        "ratio_at_errors": {f"{np.exp(e):.3g}": ratio(e) for e in eo},
        "fit_log_time_vs_log_error": {"ours": fit_o.tolist(), "mitsuba": fit_m.tolist()},
    }


def repeated_curves(run_ours, run_mitsuba, spp_list, reference, pixels: int,
                    repeats: int) -> dict:
    """Both renderers' error-against-time curves, interleaved `repeats` times (module
    docstring): `run_ours(spp, seed) -> (image, seconds, compile seconds)`,
    `run_mitsuba(spp, seed) -> (image, seconds)`. Returns the first repetition's `curve`
    rows and points, and `equal_error_time_ratio` with the ratio's spread."""
    seeds = {"ours": iter(range(repeats)), "mitsuba": iter(range(repeats))}

    def ours_curve():
        rep = next(seeds["ours"])
        return [(spp, *run_ours(spp, spp + 1000 * rep)) for spp in spp_list]

    def mitsuba_curve():
        rep = next(seeds["mitsuba"])
        return [(spp, *run_mitsuba(spp, spp + 1000 * rep)) for spp in spp_list]

    runs = interleaved({"ours": ours_curve, "mitsuba": mitsuba_curve}, repeats)
    fits, first = [], None
    for ours_run, m_run in zip(runs["ours"], runs["mitsuba"], strict=True):
        ours_pts = [(rel_mse(image, reference), seconds, spp)
                    for spp, image, seconds, _ in ours_run]
        m_pts = [(rel_mse(image, reference), seconds, spp) for spp, image, seconds in m_run]
        fits.append(equal_error_ratio([q[:2] for q in ours_pts], [q[:2] for q in m_pts]))
        if first is None:
            first = (ours_run, m_run, ours_pts, m_pts)
    ours_run, m_run, ours_pts, m_pts = first
    rows = [{"spp": spp,
             "ours": {"rel_mse": e, "render_s": t, "compile_s": run[3],
                      "samples_per_s": pixels * spp / t},
             "mitsuba": {"rel_mse": m_e, "render_s": m_t, "samples_per_s": pixels * spp / m_t}}
            for (e, t, spp), (m_e, m_t, _), run in zip(ours_pts, m_pts, ours_run, strict=True)]
    ratio = {**fits[0], "ratio": spread([f["ratio"] for f in fits]),
             "per_repetition": fits}
    return {"curve": rows, "points": (ours_pts, m_pts), "equal_error_time_ratio": ratio}


STAGES = ("intersect", "surface", "emission", "light_sample", "brdf_eval", "shadow_rays",
          "bsdf", "roulette", "regenerate")
"""Named scopes of `PathIntegrator._bounce`, `estimate_direct` and `li` (innermost first
where they nest: `shadow_rays` lies inside `nee`)."""


def profile_bounce(scene, tree, size: int) -> dict:
    """Seconds of one bounce of the loop for `lanes` paths after their first hit, and of
    the intersections it runs (closest hit of the next rays, shadow rays), every array
    passed as an argument (closure constants would be compiled into the program)."""
    integrator = PathIntegrator.from_scene(scene, tree, max_depth=MAX_DEPTH)
    lanes = integrator.lanes
    spp = max(lanes // (size * size), 1)
    o, d, tmin, tmax = generate_rays(scene.camera, size, size, jax.random.key(0), spp=spp)
    rays = Rays(o.reshape(-1, 3)[:lanes], d.reshape(-1, 3)[:lanes], tmin.reshape(-1)[:lanes],
                tmax.reshape(-1)[:lanes])
    state = integrator._fresh(rays, jnp.arange(rays.origins.shape[0]))
    bounce = eqx.filter_jit(lambda it, s, k: it._bounce(
        s, jnp.arange(s.active.shape[0], dtype=jnp.int32), k))
    state = bounce(integrator, state, jax.random.key(1))[0]  # the paths after their first bounce
    hit = trace.intersect(tree, state.origin, state.direction)
    surf = surface_at(scene.geometry, hit, state.origin, state.direction)
    shadow = jax.random.normal(jax.random.key(2), surf.p.shape)
    shadow = shadow * jnp.sign(jnp.sum(shadow * surf.ng, -1, keepdims=True))
    closest = jax.jit(lambda t, o, d: trace.intersect(t, o, d))
    anyhit = jax.jit(lambda t, o, d: trace.occluded(t, o, d, tmax=10.0))

    def best(fn, *args, repeat=5):
        jax.block_until_ready(fn(*args))
        times = []
        for _ in range(repeat):
            start = time.perf_counter()
            jax.block_until_ready(fn(*args))
            times.append(time.perf_counter() - start)
        return min(times)

    t_bounce = best(bounce, integrator, state, jax.random.key(3))
    t_closest = best(closest, tree, state.origin, state.direction)
    t_shadow = best(anyhit, tree, surf.spawn(shadow), shadow)
    return {"lanes": int(rays.origins.shape[0]),
            "intersector": tree.backend,
            "bounce_s": t_bounce, "closest_hit_s": t_closest, "shadow_rays_s": t_shadow,
            "traversal_fraction": (t_closest + t_shadow) / t_bounce,
            "stages": profile_stages(scene, tree, size)}


def profile_stages(scene, tree, size: int) -> dict:
    """Share of each stage (`STAGES`) in the kernel time of the compiled bounce loop: one
    camera ray per pixel traced under `jax.profiler`, every XLA kernel's time attributed to
    the named scope of its root instruction (from the compiled HLO's `op_name`). Also the
    kernel events and the busy fraction: kernel time over wall time times CPU cores."""
    import collections
    import re
    import tempfile

    integrator = PathIntegrator.from_scene(scene, tree, max_depth=MAX_DEPTH)
    o, d, tmin, tmax = generate_rays(scene.camera, size, size, jax.random.key(0))
    rays = Rays(o.reshape(-1, 3), d.reshape(-1, 3), tmin.reshape(-1), tmax.reshape(-1))
    dyn, static = eqx.partition(integrator, eqx.is_array)
    fn = jax.jit(lambda dy, r, k: eqx.combine(dy, static).li(r, k))
    compiled = fn.lower(dyn, rays, jax.random.key(1)).compile(compiler_options("render"))
    scope_of = {}
    for line in compiled.as_text().split("\n"):
        m = re.match(r"\s*(?:ROOT )?%(\S+) = .*op_name=\"([^\"]+)\"", line)
        if m:
            scope_of[m.group(1)] = next((s for s in STAGES if f"/{s}/" in m.group(2) + "/"),
                                        "other")
    jax.block_until_ready(compiled(dyn, rays, jax.random.key(1)))
    with tempfile.TemporaryDirectory() as folder:
        with jax.profiler.trace(folder):
            start = time.perf_counter()
            jax.block_until_ready(compiled(dyn, rays, jax.random.key(2)))
            wall = time.perf_counter() - start
        data = jax.profiler.ProfileData.from_file(
            str(next(Path(folder).rglob("*.xplane.pb"))))
    per_stage, kernels = collections.Counter(), 0
    for plane in data.planes:
        for line in plane.lines:
            for event in line.events:
                if event.name in scope_of:
                    per_stage[scope_of[event.name]] += event.duration_ns
                    kernels += 1
    total = sum(per_stage.values())
    cores = os.cpu_count() or 1
    return {"rays": int(rays.origins.shape[0]), "wall_s": wall, "kernel_s": total / 1e9,
            "cores": cores, "busy_fraction": total / 1e9 / (wall * cores),
            "kernel_events": kernels,
            "share": {k: round(v / total, 3) for k, v in per_stage.most_common()}}


def plot(path: Path, ours_pts, mitsuba_pts, size: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.6), dpi=120)
    for name, pts in (("ours (JAX, path)", ours_pts), ("Mitsuba llvm_ad_rgb (path)", mitsuba_pts)):
        e, t, spp = zip(*pts, strict=True)
        ax.loglog(t, e, "o-", label=name)
        for x, y, s in zip(t, e, spp, strict=True):
            ax.annotate(str(s), (x, y), textcoords="offset points", xytext=(4, 4), fontsize=7)
    ax.set_xlabel("render time (s)")
    ax.set_ylabel("relative MSE vs 4096-spp Mitsuba")
    ax.set_title(f"Cornell box {size}x{size}, max depth {MAX_DEPTH}", fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)


GOLD = {"type": "roughconductor", "distribution": "ggx", "alpha_u": 0.2, "alpha_v": 0.2,
        "eta": {"type": "rgb", "value": [0.143, 0.374, 1.442]},
        "k": {"type": "rgb", "value": [3.983, 2.385, 1.603]}, "sample_visible": True}
LARGE_DEPTH = 4


def write_large_stage(path: Path) -> None:
    """The large scene's stage (module docstring): terrain, instanced spheres, lights, camera."""
    from bench_raycast import terrain
    from pxr import Gf, Usd, UsdGeom, UsdLux, Vt

    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    points, quads = terrain(250_000)
    mesh = UsdGeom.Mesh.Define(stage, "/terrain")
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(points))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(quads), 4, np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(quads.reshape(-1).astype(np.int32)))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateDisplayColorAttr([(0.5, 0.5, 0.5)])
    instancer = UsdGeom.PointInstancer.Define(stage, "/spheres")
    ball = UsdGeom.Sphere.Define(stage, "/spheres/prototypes/ball")
    ball.CreateDisplayColorAttr([(0.8, 0.6, 0.2)])
    instancer.CreatePrototypesRel().SetTargets([ball.GetPath()])
    grid = [(-6.0 + 4.0 * (k % 4), 1.6, -6.0 + 4.0 * (k // 4)) for k in range(16)]
    instancer.CreatePositionsAttr(grid)
    instancer.CreateProtoIndicesAttr([0] * 16)
    instancer.CreateScalesAttr([(1.2, 1.2, 1.2)] * 16)
    sun = UsdLux.DistantLight.Define(stage, "/sun")
    sun.CreateIntensityAttr(20000.0)
    UsdGeom.Xformable(sun).AddRotateXYZOp().Set((-50, 30, 0))
    UsdLux.DomeLight.Define(stage, "/sky").CreateIntensityAttr(0.3)
    camera = UsdGeom.Camera.Define(stage, "/camera")
    camera.CreateFocalLengthAttr(24.0)
    camera.AddTransformOp().Set(Gf.Matrix4d().SetRotate(Gf.Rotation(Gf.Vec3d(1, 0, 0), -35.0))
                                * Gf.Matrix4d().SetTranslate(Gf.Vec3d(0.0, 9.0, 12.0)))
    stage.GetRootLayer().Save()


def large_scene(size: int, spp_list, reference_spp: int, repeats: int) -> dict:
    """The large-scene section (module docstring)."""
    import dataclasses
    import tempfile

    from brdf.mitsuba.interop import from_native_dict

    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "large.usdc"
        write_large_stage(path)
        scene, _ = load_stage(path, sphere_level=5)
    gold = from_native_dict(GOLD)
    records = tuple(dataclasses.replace(r, model=gold, mitsuba=None, source="brdf:ggx")
                    if "0.8" in r.name else r for r in scene.materials)
    scene = dataclasses.replace(scene, materials=records)
    start = time.perf_counter()
    tree = jax.block_until_ready(trace.build(scene.geometry))
    build_s = time.perf_counter() - start

    def run_ours(spp, seed):
        options = RenderOptions(mode="path", width=size, height=size, spp=spp, seed=seed,
                                max_depth=LARGE_DEPTH)
        result = render(scene, options, tree=tree)
        return result.image, result.render_s, result.compile_s

    def run_mitsuba(spp, seed):
        ref = render_reference(scene, size, size, spp, integrator="path", max_depth=LARGE_DEPTH,
                               seed=seed)
        return ref.image, ref.render_s

    reference, reference_s = run_mitsuba(reference_spp, 100_000)
    run_mitsuba(1, 99_999)
    _, _, first_compile_s = run_ours(spp_list[0], 99_999)
    curves = repeated_curves(run_ours, run_mitsuba, spp_list, reference, size * size, repeats)
    inst = scene.geometry.instances
    return {"triangles_shown": scene.geometry.world_rows + inst.triangles_shown(),
            "triangles_stored": scene.geometry.num_triangles,
            "instances": inst.num_instances, "size": size, "max_depth": LARGE_DEPTH,
            "engine": tree.backend, "build_s": build_s, "compile_s": first_compile_s,
            "reference": {"spp": reference_spp, "render_s": reference_s},
            "curve": curves["curve"],
            "equal_error_time_ratio": curves["equal_error_time_ratio"],
            "rays": large_scene_rays(scene, tree, size)}


def large_scene_rays(scene, tree, size: int) -> dict:
    """Closest-hit rays per second of our engine and of Mitsuba on the camera rays and on
    cosine rays leaving the surfaces they hit (what bounds a bounce of either renderer)."""
    import drjit as dr

    from renderer.reference.scene import load_scene

    o, d, tmin, tmax = generate_rays(scene.camera, size, size, jax.random.key(0), spp=4)
    o, d = o.reshape(-1, 3), d.reshape(-1, 3)
    closest = jax.jit(lambda t, o, d: trace.intersect(t, o, d))
    hit = closest(tree, o, d)
    surf = surface_at(scene.geometry, hit, o, d)
    bounce = jax.random.normal(jax.random.key(1), surf.p.shape)
    bounce = bounce * jnp.sign(jnp.sum(bounce * surf.ng, -1, keepdims=True))
    bounce = bounce / jnp.linalg.norm(bounce, axis=-1, keepdims=True)
    keep = np.asarray(surf.hit)
    o2, d2 = np.asarray(surf.spawn(bounce))[keep], np.asarray(bounce)[keep]
    mi_scene = load_scene(scene, size, size).scene
    from brdf.mitsuba.runtime import mitsuba as mitsuba_module

    mi = mitsuba_module()
    out = {}
    for name, (ro, rd) in {"camera": (np.asarray(o), np.asarray(d)), "bounce": (o2, d2)}.items():
        oj, dj = jnp.asarray(ro), jnp.asarray(rd)
        ray = mi.Ray3f(mi.Point3f(*(mi.Float(ro[:, k].copy()) for k in range(3))),
                       mi.Vector3f(*(mi.Float(rd[:, k].copy()) for k in range(3))))

        def m_run(ray=ray):
            pi = mi_scene.ray_intersect_preliminary(ray)
            dr.eval(pi.t)
            dr.sync_thread()

        times = {"ours": [], "mitsuba": []}
        jax.block_until_ready(closest(tree, oj, dj))
        m_run()
        for _ in range(3):
            t0 = time.perf_counter()
            jax.block_until_ready(closest(tree, oj, dj))
            times["ours"].append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            m_run()
            times["mitsuba"].append(time.perf_counter() - t0)
        out[name] = {"rays": len(ro), **{f"{k}_rays_per_s": len(ro) / min(v)
                                          for k, v in times.items()}}
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--size", type=int, default=None, help="default 256")
    parser.add_argument("--spp", type=int, nargs="+", default=None, help="default 4 16 64 256")
    parser.add_argument("--reference-spp", type=int, default=None, help="default 4096")
    parser.add_argument("--plot", type=Path, default=None,
                        help="write the error-against-time plot here (PNG)")
    parser.add_argument("--repeats", type=int, default=3, help="interleaved repetitions")
    parser.add_argument("--large", action="store_true", help="run the large-scene section")
    parser.add_argument("--large-size", type=int, default=None, help="default 128")
    parser.add_argument("--quick", action="store_true", help="smaller images, fewer samples")
    args = parser.parse_args()
    conditions = Conditions.start()
    enable_compilation_cache()
    machine = {"backend": jax.default_backend()}
    if args.large:
        size = args.large_size or (64 if args.quick else 128)
        spp, reference_spp = ([4, 16], 256) if args.quick else ([4, 16, 64], 1024)
        conditions.emit({"benchmark": "bench_path", "quick": args.quick,
                         "large_scene": large_scene(size, spp, reference_spp, args.repeats),
                         "machine": machine})
        return
    size = args.size or (64 if args.quick else 256)
    spp_list = args.spp or ([4, 16, 64] if args.quick else [4, 16, 64, 256])
    reference_spp = args.reference_spp or (1024 if args.quick else 4096)
    scene = diffuse_scene(load_stage(CORNELL).scene)[0]
    tree = trace.build(scene.geometry)
    start = time.perf_counter()
    reference, reference_s = mitsuba(scene, size, reference_spp, seed=100_000)
    mitsuba(scene, size, 1, seed=99_999)  # warm-up
    ours(scene, tree, size, spp_list[0], seed=99_999)
    curves = repeated_curves(lambda spp, seed: ours(scene, tree, size, spp, seed),
                             lambda spp, seed: mitsuba(scene, size, spp, seed),
                             spp_list, reference, size * size, args.repeats)
    if args.plot is not None:
        plot(args.plot, *curves["points"], size)
    conditions.emit({
        "benchmark": "bench_path",
        "quick": args.quick,
        "scene": f"{CORNELL.name} (Lambertian parts), {scene.geometry.num_triangles} triangles",
        "size": size,
        "max_depth": MAX_DEPTH,
        "reference": {"renderer": "mitsuba path", "spp": reference_spp,
                      "render_s": reference_s},
        "curve": curves["curve"],
        "equal_error_time_ratio": curves["equal_error_time_ratio"],
        "profile": None if args.quick else profile_bounce(scene, tree, size),
        "plot": None if args.plot is None else str(args.plot),
        "machine": machine,
        "wall_s": time.perf_counter() - start,
    }, indent=2)


if __name__ == "__main__":
    main()
