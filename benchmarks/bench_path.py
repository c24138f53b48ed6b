"""Mode `path` against Mitsuba 3's `path` integrator: error against time; prints one JSON object.

The scene is the Cornell box of `../shared/data/usd/cornell-box.usda` with its materials'
Lambertian parts (`renderer.radiosity.diffuse_scene`): Mitsuba has no plugin for the file's
`UsdPreviewSurface` lobe sum, and its Python-BSDF wrapper would time the wrapper, not Mitsuba.
At `--size` × `--size` (default 256) and `max_depth = 8`:

1. a Mitsuba `path` reference at `--reference-spp` (default 4096) spp (`llvm_ad_rgb`);
2. our `path` mode and Mitsuba's `path` at each of `--spp` (default 4, 16, 64, 256), each
   timed after a warm-up render of the same shape (our time excludes compilation, reported
   apart; Mitsuba's kernels are cached by Dr.Jit after the warm-up), and the relative MSE
   (`renderer.metrics.rel_mse`) of each image against the reference;
3. the **equal-error time ratio**: `log t` is fitted linearly in `log relMSE` for each
   renderer, and the ratio of our fitted time to Mitsuba's is taken at the geometric middle
   of the error range both cover (`ratio_at_errors` lists it at each of our errors too);
4. a **profile** of one bounce of our bounce loop on the Cornell box's own paths: the time
   of the whole bounce, of its closest-hit traversal and of its shadow-ray traversal, and
   the traversals' share;
5. the plot of error against time for both, written to `--plot` (PNG).

Run: `.venv/bin/python benchmarks/bench_path.py [--size 256] [--plot bench_path.png]`
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from brdf.compilation_cache import enable as enable_compilation_cache
from renderer import bvh
from renderer.camera import generate_rays
from renderer.integrator import Rays
from renderer.metrics import rel_mse
from renderer.mitsuba_scene import render_reference
from renderer.path import PathIntegrator
from renderer.radiosity import diffuse_scene
from renderer.render import RenderOptions, render
from renderer.surface import surface_at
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


def profile_bounce(scene, tree, size: int, lanes: int) -> dict:
    """Seconds of one bounce of the loop for `lanes` paths after their first hit, and of
    the traversals it runs (closest hit of the next rays, shadow rays)."""
    integrator = PathIntegrator.from_scene(scene, tree, max_depth=MAX_DEPTH)
    spp = max(lanes // (size * size), 1)
    o, d, tmin, tmax = generate_rays(scene.camera, size, size, jax.random.key(0), spp=spp)
    rays = Rays(o.reshape(-1, 3)[:lanes], d.reshape(-1, 3)[:lanes], tmin.reshape(-1)[:lanes],
                tmax.reshape(-1)[:lanes])
    state = integrator._fresh(rays, jnp.arange(rays.origins.shape[0]))
    bounce = jax.jit(lambda s, k: integrator._bounce(s, k))
    state = bounce(state, jax.random.key(1))  # the paths after their first bounce
    hit = bvh.intersect(tree, state.origin, state.direction)
    surf = surface_at(scene.geometry, hit, state.origin, state.direction)
    shadow = jax.random.normal(jax.random.key(2), surf.p.shape)
    shadow = shadow * jnp.sign(jnp.sum(shadow * surf.ng, -1, keepdims=True))
    closest = jax.jit(lambda o, d: bvh.intersect(tree, o, d))
    anyhit = jax.jit(lambda o, d: bvh.occluded(tree, o, d, 10.0))

    def best(fn, *args, repeat=3):
        jax.block_until_ready(fn(*args))
        times = []
        for _ in range(repeat):
            start = time.perf_counter()
            jax.block_until_ready(fn(*args))
            times.append(time.perf_counter() - start)
        return min(times)

    t_bounce = best(bounce, state, jax.random.key(3))
    t_closest = best(closest, state.origin, state.direction)
    t_shadow = best(anyhit, surf.spawn(shadow), shadow)
    return {"lanes": int(rays.origins.shape[0]), "bounce_s": t_bounce,
            "closest_hit_s": t_closest, "shadow_rays_s": t_shadow,
            "traversal_fraction": (t_closest + t_shadow) / t_bounce}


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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--size", type=int, default=256)
    parser.add_argument("--spp", type=int, nargs="+", default=[4, 16, 64, 256])
    parser.add_argument("--reference-spp", type=int, default=4096)
    parser.add_argument("--plot", type=Path, default=Path("bench_path.png"))
    args = parser.parse_args()
    enable_compilation_cache()
    scene = diffuse_scene(load_stage(CORNELL).scene)[0]
    tree = bvh.build(scene.geometry.vertices)
    size = args.size
    start = time.perf_counter()
    reference, reference_s = mitsuba(scene, size, args.reference_spp, seed=1000)
    mitsuba(scene, size, 1, seed=999)  # warm-up
    ours(scene, tree, size, args.spp[0], seed=999)
    rows, ours_pts, mitsuba_pts = [], [], []
    for spp in args.spp:
        image, seconds, compile_s = ours(scene, tree, size, spp, seed=spp)
        m_image, m_seconds = mitsuba(scene, size, spp, seed=spp)
        e, m_e = rel_mse(image, reference), rel_mse(m_image, reference)
        ours_pts.append((e, seconds, spp))
        mitsuba_pts.append((m_e, m_seconds, spp))
        rows.append({"spp": spp, "ours": {"rel_mse": e, "render_s": seconds,
                                          "compile_s": compile_s,
                                          "samples_per_s": size * size * spp / seconds},
                     "mitsuba": {"rel_mse": m_e, "render_s": m_seconds,
                                 "samples_per_s": size * size * spp / m_seconds}})
    ratio = equal_error_ratio([p[:2] for p in ours_pts], [p[:2] for p in mitsuba_pts])
    plot(args.plot, ours_pts, mitsuba_pts, size)
    report = {
        "benchmark": "bench_path",
        "scene": f"{CORNELL.name} (Lambertian parts), {scene.geometry.num_triangles} triangles",
        "size": size,
        "max_depth": MAX_DEPTH,
        "reference": {"renderer": "mitsuba path", "spp": args.reference_spp,
                      "render_s": reference_s},
        "curve": rows,
        "equal_error_time_ratio": ratio,
        "profile": profile_bounce(scene, tree, size, PathIntegrator.from_scene(
            scene, tree).lanes),
        "plot": str(args.plot),
        "machine": {"platform": platform.platform(), "jax": jax.__version__,
                    "backend": jax.default_backend()},
        "wall_s": time.perf_counter() - start,
    }
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
