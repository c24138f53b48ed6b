"""Ray-casting throughput of the BVH; prints one JSON object.

Section `primary_rays`: for the Cornell box of `../shared/data/usd/cornell-box.usda` (when the
shared data is present) and for a generated 1,000,000-triangle terrain mesh written to a
temporary `.usdc`, the time to load the stage (`renderer.usd.load_stage`), build the BVH
(`renderer.trace.build`), compile and then trace one jittered primary ray per pixel at
512 x 512 (`renderer.trace.camera.generate_rays` + `renderer.trace.intersect`, best of 3 after the
compiling run), in rays per second, with the process's peak resident memory after each
scene.

Section `direct_mode`: the Cornell box rendered by `renderer.rendering` in mode `direct` with
shadow rays and by Mitsuba's `direct` integrator (`renderer.reference.scene.render_reference`)
at `--size` x `--size` and `--direct-spp` samples per pixel: seconds of each (ours after
compilation, whose seconds are reported apart; Mitsuba after a warm-up render that compiles
its kernels), the ratio ours / Mitsuba, and the relative MSE between the two images. Twice:
`cornell_box` as loaded (UsdPreviewSurface Lambertian + GGX, which Mitsuba runs as our model
wrapped in a Python BSDF, in Dr.Jit's evaluated mode) and `cornell_box_diffuse` with the
Lambertian lobes only (Mitsuba's native `diffuse`, its fast path).

Section `against_mitsuba`: on the terrain's triangles, our ray queries against Mitsuba's
(`llvm_ad_rgb`) on the same rays (coherent camera rays, incoherent cosine rays leaving the
surface; closest and any hit), and the acceleration builds.

Every ratio against Mitsuba is the median of `--repeats` (at least 3) interleaved
repetitions (`conditions.interleaved`: ours, Mitsuba, ours, Mitsuba, ...) with its min and
max (`conditions.spread`, flagged above 20 % spread); throughputs are the best repetition's.
`benchmark_sections` collects the sections. Prints one JSON object with the run's
`conditions`.

Run: `.venv/bin/python benchmarks/bench_raycast.py [--size 512] [--million 1000000]
[--direct-spp 16] [--repeats 3] [--quick]` (`--quick`: 128 x 128 rays, a 100,000-triangle
terrain, 4 spp in `direct_mode`)
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import resource
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from conditions import Conditions, interleaved, ratio_spread, timed

from brdf import Lambertian
from renderer import trace
from renderer.reference.scene import render_reference
from renderer.rendering import RenderOptions, render
from renderer.statistics.metrics import rel_mse
from renderer.trace.camera import generate_rays
from renderer.usd import load_stage

CORNELL = (
    Path(__file__).resolve().parents[1].parent / "shared" / "data" / "usd" / "cornell-box.usda"
)


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def terrain(triangles: int) -> tuple[np.ndarray, np.ndarray]:
    """A bumpy square terrain of about `triangles` triangles over `[-10, 10]²` (Y up): its
    grid points `(P, 3)` float32 and quads `(Q, 4)` (each split in two triangles)."""
    n = max(int(math.sqrt(triangles / 2.0)), 1)
    x, z = np.meshgrid(np.linspace(-10, 10, n + 1), np.linspace(-10, 10, n + 1))
    y = 0.5 * np.sin(1.7 * x) * np.cos(1.3 * z) + 0.2 * np.sin(5.1 * x + 2.3 * z)
    points = np.stack([x, y, z], -1).reshape(-1, 3).astype(np.float32)
    corner = (np.arange(n)[:, None] * (n + 1) + np.arange(n)[None]).reshape(-1)
    return points, np.stack([corner, corner + n + 1, corner + n + 2, corner + 1], 1)


def terrain_triangles(triangles: int) -> np.ndarray:
    """`terrain`'s quads as triangles `(T, 3, 3)`, corners in the USD mesh's winding."""
    points, quads = terrain(triangles)
    return points[np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])]


def write_terrain(path: Path, triangles: int) -> int:
    """`terrain` as a `.usdc` mesh with a camera looking down on it at 45° (`TERRAIN_CAMERA`);
    returns the exact triangle count."""
    from pxr import Gf, Usd, UsdGeom, Vt

    points, quads = terrain(triangles)
    n = len(quads)
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    mesh = UsdGeom.Mesh.Define(stage, "/terrain")
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(points))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(n, 4, np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(quads.reshape(-1).astype(np.int32)))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    camera = UsdGeom.Camera.Define(stage, "/camera")
    camera.CreateFocalLengthAttr(24.0)
    camera.CreateHorizontalApertureAttr(36.0)
    camera.CreateVerticalApertureAttr(36.0)
    xform = camera.AddTransformOp()
    xform.Set(
        Gf.Matrix4d().SetRotate(Gf.Rotation(Gf.Vec3d(1, 0, 0), -45.0))
        * Gf.Matrix4d().SetTranslate(Gf.Vec3d(0.0, 9.0, 9.0))
    )
    stage.GetRootLayer().Save()
    return 2 * n


def primary_rays(path: Path, size: int, repeats: int = 3) -> dict:
    """Load, build and trace one scene (see the module docstring)."""
    start = time.perf_counter()
    scene, warnings = load_stage(path)
    load_s = time.perf_counter() - start
    start = time.perf_counter()
    tree = jax.block_until_ready(trace.build(scene.geometry))
    build_s = time.perf_counter() - start

    @jax.jit
    def trace_pixels(tree, camera, key):
        origins, directions, tmin, tmax = generate_rays(camera, size, size, key)
        return trace.intersect(tree, origins, directions, tmin=tmin, tmax=tmax)

    start = time.perf_counter()
    hit = jax.block_until_ready(trace_pixels(tree, scene.camera, jax.random.PRNGKey(0)))
    first_s = time.perf_counter() - start
    times = []
    for k in range(repeats):
        start = time.perf_counter()
        hit = jax.block_until_ready(trace_pixels(tree, scene.camera, jax.random.PRNGKey(k + 1)))
        times.append(time.perf_counter() - start)
    best = min(times)
    rays = size * size
    return {
        "triangles": scene.geometry.num_triangles,
        "backend": tree.backend,
        "load_s": round(load_s, 3),
        "build_s": round(build_s, 3),
        "compile_and_first_trace_s": round(first_s, 3),
        "trace_s": round(best, 4),
        "rays": rays,
        "rays_per_s": round(rays / best),
        "hit_fraction": round(float(np.mean(np.asarray(hit.triangle) >= 0)), 4),
        "peak_rss_mb": round(peak_rss_mb()),
        "warnings": list(warnings),
    }


def terrain_view_rays(size: int) -> tuple[np.ndarray, np.ndarray]:
    """Coherent rays: one per pixel centre of a `size²` pinhole image of the terrain from
    `write_terrain`'s camera (at (0, 9, 9), looking down at 45°, 73.7° field of view)."""
    centre = (np.arange(size) + 0.5) / size
    sx, sy = np.meshgrid(centre, centre)
    half = 18.0 / 24.0  # half aperture / focal length
    local = np.stack([(2 * sx - 1) * half, (1 - 2 * sy) * half, -np.ones_like(sx)], -1)
    c, s = math.cos(math.radians(-45.0)), math.sin(math.radians(-45.0))
    rotate_x = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    d = local.reshape(-1, 3) @ rotate_x.T
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o = np.broadcast_to(np.array([0.0, 9.0, 9.0]), d.shape)
    return o.astype(np.float32), d.astype(np.float32)


def surface_rays(triangles: np.ndarray, count: int, seed: int = 0):
    """Incoherent rays: origins uniform on random triangles (lifted off the surface by
    `renderer.trace.surface.RAY_EPSILON`'s rule), directions cosine-distributed about the
    triangle's normal."""
    rng = np.random.default_rng(seed)
    tri = triangles[rng.integers(0, len(triangles), count)].astype(np.float64)
    a, b = rng.random((2, count, 1))
    fold = a + b > 1
    a, b = np.where(fold, 1 - a, a), np.where(fold, 1 - b, b)
    p = tri[:, 0] + a * (tri[:, 1] - tri[:, 0]) + b * (tri[:, 2] - tri[:, 0])
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    r, phi = np.sqrt(rng.random(count)), 2 * np.pi * rng.random(count)
    helper = np.where(np.abs(n[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]])
    s = np.cross(n, helper)
    s /= np.linalg.norm(s, axis=1, keepdims=True)
    t = np.cross(n, s)
    d = ((r * np.cos(phi))[:, None] * s + (r * np.sin(phi))[:, None] * t
         + np.sqrt(1 - r * r)[:, None] * n)
    p = p + (1e-4 * (1 + np.abs(p).max(axis=1)))[:, None] * n
    return p.astype(np.float32), d.astype(np.float32)


def mitsuba_ray_scene(triangles: np.ndarray):
    """A Mitsuba scene of one mesh holding `triangles` in order (prim index = our triangle
    index), and the seconds its creation took (the mesh upload and Mitsuba's acceleration
    build)."""
    from brdf.mitsuba.runtime import mitsuba

    mi = mitsuba()
    start = time.perf_counter()
    mesh = mi.Mesh("terrain", 3 * len(triangles), len(triangles))
    params = mi.traverse(mesh)
    params["vertex_positions"] = np.ascontiguousarray(triangles, np.float32).reshape(-1)
    params["faces"] = np.arange(3 * len(triangles), dtype=np.uint32)
    params.update()
    scene = mi.load_dict({"type": "scene", "terrain": mesh})
    return scene, time.perf_counter() - start


def against_mitsuba(triangle_count: int, size: int, repeats: int) -> dict:
    """Ray queries on one `triangle_count`-triangle terrain: `renderer.trace` against
    Mitsuba's `ray_intersect_preliminary` (closest hit) and `ray_test` (any hit) on the
    same rays in this process, and the two acceleration builds (module docstring)."""
    import drjit as dr

    from brdf.mitsuba.runtime import mitsuba

    mi = mitsuba()
    tri = terrain_triangles(triangle_count)
    builds = interleaved({"ours": timed(lambda: jax.block_until_ready(trace.build(tri))),
                          "mitsuba": lambda: mitsuba_ray_scene(tri)[1]}, repeats)
    tree = jax.block_until_ready(trace.build(tri))
    m_scene, _ = mitsuba_ray_scene(tri)
    closest = jax.jit(lambda tree, o, d: trace.intersect(tree, o, d))
    anyhit = jax.jit(lambda tree, o, d: trace.occluded(tree, o, d, tmax=jnp.inf))
    rays = {"coherent": terrain_view_rays(size), "incoherent": surface_rays(tri, size * size)}
    build_ratio = ratio_spread(builds["ours"], builds["mitsuba"])
    out = {"triangles": int(len(tri)), "rays": size * size, "backend": tree.backend,
           "build_s": round(min(builds["ours"]), 3),
           "mitsuba_build_s": round(min(builds["mitsuba"]), 3),
           "build_time_ratio_ours_over_mitsuba": build_ratio}
    ratios = {"build_time_ours_over_mitsuba": build_ratio}
    for kind, (o, d) in rays.items():
        oj, dj = jnp.asarray(o), jnp.asarray(d)
        m_ray = mi.Ray3f(mi.Point3f(*(mi.Float(o[:, k].copy()) for k in range(3))),
                         mi.Vector3f(*(mi.Float(d[:, k].copy()) for k in range(3))))
        dr.eval(m_ray)

        def m_closest(m_ray=m_ray):
            pi = m_scene.ray_intersect_preliminary(m_ray)
            dr.eval(pi.t, pi.prim_index)
            dr.sync_thread()
            return pi

        def m_any(m_ray=m_ray):
            hit = m_scene.ray_test(m_ray)
            dr.eval(hit)
            dr.sync_thread()
            return hit

        seconds = interleaved({
            "closest": timed(lambda oj=oj, dj=dj: jax.block_until_ready(closest(tree, oj, dj))),
            "mitsuba_closest": timed(m_closest),
            "any": timed(lambda oj=oj, dj=dj: jax.block_until_ready(anyhit(tree, oj, dj))),
            "mitsuba_any": timed(m_any)}, repeats, warmup=True)
        hit, m_hit = closest(tree, oj, dj), m_closest()
        ours_tri = np.asarray(hit.triangle)
        m_valid = np.isfinite(np.asarray(m_hit.t))
        m_tri = np.where(m_valid, np.asarray(m_hit.prim_index).astype(np.int64), -1)
        blocked, m_blocked = np.asarray(anyhit(tree, oj, dj)), np.asarray(m_any())
        n = len(o)
        section = {}
        for query in ("closest", "any"):
            ours_s, m_s = seconds[query], seconds[f"mitsuba_{query}"]
            ratio = ratio_spread(m_s, ours_s)  # rays per second, ours over Mitsuba's
            section[query] = {"rays_per_s": round(n / min(ours_s)),
                              "mitsuba_rays_per_s": round(n / min(m_s)),
                              "ratio_ours_over_mitsuba": ratio}
            ratios[f"{kind}_{query}_hit_ours_over_mitsuba"] = ratio
        section["hit_fraction"] = round(float(np.mean(ours_tri >= 0)), 4)
        section["same_triangle_as_mitsuba"] = round(float(np.mean(ours_tri == m_tri)), 5)
        section["same_any_hit_as_mitsuba"] = round(float(np.mean(blocked == m_blocked)), 5)
        out[kind] = section
    out["ratios"] = ratios
    return out


def diffuse_only(scene):
    """`scene` with each material reduced to its Lambertian lobe (Mitsuba's `diffuse`)."""
    def lobe(model):
        return next(m for m in getattr(model, "lobes", (model,)) if isinstance(m, Lambertian))

    materials = tuple(dataclasses.replace(m, model=lobe(m.model), mitsuba=None)
                      for m in scene.materials)
    return dataclasses.replace(scene, materials=materials)


def direct_against_mitsuba(scene, size: int, spp: int, repeats: int) -> dict:
    """Mode `direct` with shadows against Mitsuba's `direct` integrator, interleaved
    (module docstring)."""
    options = RenderOptions(mode="direct", shadows=True, width=size, height=size, spp=spp)
    tree = trace.build(scene.geometry)
    first = render(scene, options, tree=tree)  # compiles ours
    render_reference(scene, size, size, 1, seed=1)  # compiles Mitsuba's kernels
    runs = interleaved({"ours": lambda: render(scene, options, tree=tree),
                        "mitsuba": lambda: render_reference(scene, size, size, spp)}, repeats)
    ours, mitsuba = runs["ours"][-1], runs["mitsuba"][-1]
    ours_s = [r.render_s for r in runs["ours"]]
    m_s = [r.render_s for r in runs["mitsuba"]]
    samples = size * size * spp
    return {
        "spp": spp,
        "ours_compile_s": round(first.compile_s, 3),
        "ours_render_s": round(min(ours_s), 3),
        "ours_samples_per_s": round(samples / min(ours_s)),
        "mitsuba_render_s": round(min(m_s), 3),
        "mitsuba_samples_per_s": round(samples / min(m_s)),
        "time_ratio_ours_over_mitsuba": ratio_spread(ours_s, m_s),
        "rel_mse_ours_vs_mitsuba": float(f"{rel_mse(ours.image, mitsuba.image):.4g}"),
        "mitsuba_warnings": list(mitsuba.warnings),
    }


def benchmark_sections(args) -> dict:
    """Every section of this benchmark, by name (add new sections here)."""
    if args.only == "against_mitsuba":
        return {"against_mitsuba": against_mitsuba(args.million, args.size, args.repeats)}
    scenes = {}
    if CORNELL.exists():
        scenes["cornell_box"] = primary_rays(CORNELL, args.size)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "terrain.usdc"
        write_terrain(path, args.million)
        scenes["million_triangles"] = primary_rays(path, args.size)
    sections = {"primary_rays": {"size": [args.size, args.size], "spp": 1, **scenes},
                "against_mitsuba": against_mitsuba(args.million, args.size, args.repeats)}
    if CORNELL.exists():
        cornell = load_stage(CORNELL).scene
        sections["direct_mode"] = {
            "size": [args.size, args.size],
            "cornell_box": direct_against_mitsuba(cornell, args.size, args.direct_spp,
                                                  args.repeats),
            "cornell_box_diffuse": direct_against_mitsuba(diffuse_only(cornell), args.size,
                                                          args.direct_spp, args.repeats),
        }
    return sections


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--size", type=int, default=None,
                        help="image width and height (default 512)")
    parser.add_argument("--million", type=int, default=None,
                        help="terrain triangles (default 1,000,000)")
    parser.add_argument("--direct-spp", type=int, default=None,
                        help="spp of the direct section (default 16)")
    parser.add_argument("--repeats", type=int, default=3,
                        help="interleaved repetitions of each comparison with Mitsuba")
    parser.add_argument("--only", choices=("against_mitsuba",), default=None,
                        help="run one section only")
    parser.add_argument("--quick", action="store_true",
                        help="128 x 128 rays, 100,000 triangles, 4 spp in direct_mode")
    args = parser.parse_args()
    args.size = args.size or (128 if args.quick else 512)
    args.million = args.million or (100_000 if args.quick else 1_000_000)
    args.direct_spp = args.direct_spp or (4 if args.quick else 16)
    conditions = Conditions.start()
    conditions.emit({
        "benchmark": "raycast",
        "quick": args.quick,
        "device": jax.devices()[0].device_kind,
        **benchmark_sections(args),
    })


if __name__ == "__main__":
    main()
