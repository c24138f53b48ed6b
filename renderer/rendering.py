"""Render a `Scene` into an image: `render(scene, options) -> RenderResult`.

```python
from renderer.usd import load_stage
from renderer.rendering import RenderOptions, render
scene = load_stage("scene.usda").scene
result = render(scene, RenderOptions(mode="direct", shadows=True, spp=64, width=256, height=256))
result.image            # (256, 256, 3) float32 linear RGB radiance
result.aovs["depth"]    # (256, 256) camera-space depth in metres (0 where nothing is hit)
```

**Modes** (`MODES`): `opengl` (`renderer.integrators.opengl`), `direct` (`renderer.integrators.direct`), `path`
(`renderer.integrators.path`) and `radiosity` (`renderer.integrators.radiosity`); a mode is a function
`(scene, options, tree) -> AbstractIntegrator` in `MODES`.

**Chunks.** The image's `width × height × spp` camera samples are processed in chunks of at
most `chunk_samples` samples: all rows and as many samples per pixel as fit (a divisor of
`spp`), or, for large images, bands of rows at one sample per pixel. Every chunk has the same
shape, so the kernel (camera rays, the mode's `li`, the per-pixel sums) compiles once per
scene structure, image size and options; compiled kernels are kept for the process, and JAX's
persistent cache keeps them across processes when enabled (`common.compilation_cache`). A band
is rendered through a camera whose film window is that band of the full window (exactly the
same rays). A progress bar (`common.progress`) counts chunks. The image is the mean of the samples (a box filter of
one pixel, as Mitsuba's `box` reconstruction filter). Chunks run pass by pass (every band of
pass `k` before pass `k + 1`), so that after each pass the sums hold a complete image: a
render interrupted (`KeyboardInterrupt`) after at least one pass returns the running mean of
the passes done (`RenderResult.spp` says how many samples per pixel that is).

**Determinism.** Chunk `(band b, pass k)` uses the key `fold_in(fold_in(PRNGKey(seed), b), k)`,
so an image depends only on the scene, the options and the seed.

**Non-finite samples** (a NaN or inf radiance) are dropped from their pixel's sum (counted as
black) and counted in `RenderResult.nonfinite`, which the command reports; nothing non-finite
reaches the image.

**AOVs**: `depth` (distance along the camera's view axis to the first surface, metres),
`normal` (its shading normal, world frame) and `albedo` (each mode's reflectance estimate),
averaged over the pixel's samples like the image (0 for samples that hit nothing).
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import time
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from common import memory
from common.aot_cache import AotCache
from common.progress import progress_bar
from renderer import trace
from renderer.integrators.base import AbstractIntegrator, Rays
from renderer.integrators.direct import DirectIntegrator
from renderer.integrators.opengl import SHADINGS, VIEWERS, OpenGLIntegrator, camera_axes
from renderer.integrators.opengl_mapping import gl_scene, gl_textures
from renderer.integrators.path import RR_DEPTH, PathIntegrator
from renderer.integrators.radiosity import (
    DEFAULT_RAYS,
    RAYS_PER_QUERY,
    RadiosityIntegrator,
    patch_count,
    solve_scene,
)
from renderer.trace.camera import film_window, generate_rays
from renderer.trace.cutouts import with_cutouts

from .scene import Camera, Scene

CHUNK_SAMPLES = 1 << 18
PIXEL_BYTES = 256  # per pixel: float64 sums of image and AOVs (pass and total), float32 results
CHUNK_SAMPLE_BYTES = 1024  # per camera sample of a chunk: rays, hits, the mode's state
FORM_FACTOR_BYTES = 4  # radiosity, per pair of patches: the float32 form factor kept
FORM_FACTOR_RAY_BYTES = 96  # radiosity, per shadow ray of a batched form-factor query


def render_bytes(scene: Scene, options: RenderOptions) -> float:
    """Estimated peak memory of `render` in bytes (the constants above): the image buffers,
    one chunk's samples, and in mode `radiosity` the `P²` form factors of its patches and
    the rays of one batched form-factor query
    (`renderer.integrators.radiosity.patch_count`). `render` refuses, before allocating, an
    estimate over the limit of `common.memory`."""
    pixels = float(options.width) * options.height
    nbytes = pixels * PIXEL_BYTES + min(options.chunk_samples, pixels * options.spp) \
        * CHUNK_SAMPLE_BYTES
    if options.mode == "radiosity":
        nbytes += (float(patch_count(scene, options.patch_size)) ** 2 * FORM_FACTOR_BYTES
                   + RAYS_PER_QUERY * FORM_FACTOR_RAY_BYTES)
    return nbytes


MODE_FIELDS = {
    "opengl": ("shading", "viewer", "half_vector", "ambient"),
    "direct": ("shadows",),
    "path": ("max_depth", "rr_depth", "hide_emitters"),
    "radiosity": ("shading", "max_depth", "patch_size", "form_factor_samples"),
}
"""The `RenderOptions` fields each mode takes, besides those every mode takes."""


@dataclasses.dataclass(frozen=True)
class RenderOptions:
    """How to render.

    - `mode`: a key of `MODES` (`"opengl"`, `"direct"`, `"path"`, `"radiosity"`).
    - `width`, `height`: image size in pixels; `spp`: camera samples per pixel.
    - `seed`: PRNG seed (the image is a deterministic function of it).
    - `shadows`: shadow rays in mode `direct`.
    - `shading`: `flat`, `gouraud` or `phong` (mode `opengl`); mode `radiosity`: `flat`
      looks up patch values, anything else interpolates vertex values (`gouraud`).
    - `viewer`: `local` or `infinite` (mode `opengl`); `half_vector`: Blinn-Phong specular.
    - `ambient`: the OpenGL global ambient RGB (default: from the dome light, else 0).
    - `max_depth`: longest light path, Mitsuba's meaning (-1: unbounded; 2: direct light)
      in modes `path` and `radiosity` (which iterates `max_depth - 1` bounces).
    - `rr_depth`: depth from which Russian roulette may end paths (mode `path`).
    - `hide_emitters`: camera rays do not see emitters (mode `path`).
    - `patch_size`: longest radiosity patch edge, metres (None: the subdivision within
      `renderer.integrators.radiosity.DEFAULT_PATCH_BUDGET` patches);
      `form_factor_samples`: shadow rays per receiving and shooting patch (mode `radiosity`).
    - `chunk_samples`: most camera samples per chunk (bounds memory).
    - `progress`: show a progress bar.

    Each mode takes the fields `MODE_FIELDS` names for it (besides the size, samples, seed,
    chunking and progress, which every mode takes); a field of another mode that is not at
    its default is an error naming the modes it applies to, so no option is ignored in
    silence.
    """

    mode: str = "direct"
    width: int = 256
    height: int = 256
    spp: int = 16
    seed: int = 0
    shadows: bool = False
    shading: str = "phong"
    viewer: str = "local"
    half_vector: bool = False
    ambient: tuple[float, float, float] | None = None
    max_depth: int = -1
    rr_depth: int = RR_DEPTH
    hide_emitters: bool = False
    patch_size: float | None = None
    form_factor_samples: int = DEFAULT_RAYS
    chunk_samples: int = CHUNK_SAMPLES
    progress: bool = False

    def __post_init__(self):
        if self.mode not in MODES:
            raise ValueError(f"mode {self.mode!r} is not one of {tuple(MODES)}")
        defaults = {f.name: f.default for f in dataclasses.fields(RenderOptions)}
        for name in sorted({n for fields in MODE_FIELDS.values() for n in fields}):
            if name not in MODE_FIELDS.get(self.mode, ()) and getattr(self, name) != defaults[name]:
                modes = [m for m, fields in MODE_FIELDS.items() if name in fields]
                raise ValueError(f"{name} = {getattr(self, name)!r} applies to mode "
                                 f"{' and '.join(modes)}; mode {self.mode} has no such option")
        if self.shading not in SHADINGS:
            raise ValueError(f"shading {self.shading!r} is not one of {SHADINGS}")
        if self.viewer not in VIEWERS:
            raise ValueError(f"viewer {self.viewer!r} is not one of {VIEWERS}")
        if self.max_depth == 0 or self.max_depth < -1:
            raise ValueError(f"max_depth must be -1 or a positive integer, got {self.max_depth}")
        for name in ("width", "height", "spp", "chunk_samples", "rr_depth",
                     "form_factor_samples"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if self.patch_size is not None and not (math.isfinite(self.patch_size)
                                                and self.patch_size > 0):
            raise ValueError(f"patch_size must be a positive length in metres, got "
                             f"{self.patch_size!r}")
        if self.ambient is not None and not (len(self.ambient) == 3 and all(
                math.isfinite(a) and a >= 0 for a in self.ambient)):
            raise ValueError(f"ambient must be 3 finite numbers >= 0, got {self.ambient!r}")


@dataclasses.dataclass(frozen=True)
class RenderResult:
    """A rendered image and what it cost.

    - `image (H, W, 3)` float32; `aovs`: `depth (H, W)`, `normal`, `albedo (H, W, 3)`.
    - `spp`: samples per pixel in the image (`options.spp` unless interrupted early).
    - `build_s` (BVH), `compile_s` (the kernel; near 0 when cached), `render_s` (all
      chunks), seconds; `chunks`: how many; `compiles`: kernels compiled for this render
      (0 when the process had compiled this mode, layout and shape before).
    - `nonfinite`: camera samples dropped for a NaN or inf radiance.
    - `warnings`: what the mode rendered otherwise than the scene says
      (`AbstractIntegrator.warnings`).
    """

    image: np.ndarray
    aovs: dict
    options: RenderOptions
    spp: int
    build_s: float
    compile_s: float
    render_s: float
    chunks: int
    nonfinite: int
    compiles: int = 0
    warnings: tuple[str, ...] = ()

    def summary(self, scene: Scene) -> str:
        """One line: the scene, the render and its times."""
        o = self.options
        line = (
            f"{scene.summary()}; {o.mode} {o.width}x{o.height} {self.spp} spp; "
            f"compile {self.compile_s:.2f} s, render {self.render_s:.2f} s"
        )
        if self.spp < o.spp:
            line += f"; interrupted after {self.spp} of {o.spp} spp"
        if self.nonfinite:
            line += f"; {self.nonfinite} non-finite samples dropped"
        return line


def _opengl(scene: Scene, options: RenderOptions, tree) -> AbstractIntegrator:
    eye, backward = camera_axes(scene.camera.to_world)
    textures = gl_textures(scene, half_vector=options.half_vector)
    return OpenGLIntegrator(
        with_cutouts(tree, scene.geometry, None if textures is None else textures.textures,
                     scene.materials),
        scene.geometry,
        *gl_scene(scene, half_vector=options.half_vector, ambient=options.ambient),
        jnp.asarray(eye),
        jnp.asarray(backward),
        options.shading,
        options.viewer,
        options.half_vector,
        textures,
    )


def _direct(scene: Scene, options: RenderOptions, tree) -> AbstractIntegrator:
    return DirectIntegrator.from_scene(scene, tree, shadows=options.shadows)


def _path(scene: Scene, options: RenderOptions, tree) -> AbstractIntegrator:
    return PathIntegrator.from_scene(scene, tree, max_depth=options.max_depth,
                                     rr_depth=options.rr_depth,
                                     hide_emitters=options.hide_emitters)


def _radiosity(scene: Scene, options: RenderOptions, tree) -> AbstractIntegrator:
    if scene.geometry.instances is not None:  # patches are world triangles: copy instances out
        scene = dataclasses.replace(scene, geometry=scene.geometry.flattened())
        tree = trace.build(scene.geometry)
    solution = solve_scene(
        scene, tree, max_edge=options.patch_size, rays=options.form_factor_samples,
        bounces=None if options.max_depth < 0 else options.max_depth - 1, seed=options.seed,
        progress=options.progress)
    return RadiosityIntegrator.from_solution(
        scene, tree, solution.patches, solution.radiance, warnings=solution.warnings,
        shading="flat" if options.shading == "flat" else "gouraud")


MODES: dict[str, Callable] = {"opengl": _opengl, "direct": _direct, "path": _path,
                              "radiosity": _radiosity}


def band_camera(camera: Camera, width: int, height: int, first_row: int, rows: int) -> Camera:
    """The camera whose `width × rows` image is rows `[first_row, first_row + rows)` of
    `camera`'s `width × height` image (same pixels, same rays; rows past the bottom
    continue the film)."""
    half_x, half_y, off_x, off_y = (float(v) for v in film_window(camera, width, height))
    f = float(camera.focal_length)
    band_half_y = half_y * rows / height
    band_off_y = off_y + half_y * (1.0 - (2.0 * first_row + rows) / height)
    aperture = jnp.asarray([2.0 * f * half_x, 2.0 * f * band_half_y], jnp.float32)
    offset = jnp.asarray([f * off_x, f * band_off_y], jnp.float32)
    return eqx.tree_at(lambda c: (c.aperture, c.aperture_offset), camera, (aperture, offset))


def chunking(width: int, height: int, spp: int, budget: int) -> tuple[int, int]:
    """`(rows, samples)` per chunk: all rows and the largest divisor of `spp` that fits in
    `budget` samples, or bands of `budget // width` rows (at least 1) at one sample."""
    pixels = width * height
    if pixels <= budget:
        fit = max(budget // pixels, 1)
        samples = max(d for d in range(1, min(spp, fit) + 1) if spp % d == 0)
        return height, samples
    return max(min(budget // width, height), 1), 1


def sample_sums(integrator: AbstractIntegrator, camera: Camera, key, width: int, rows: int,
                spp: int):
    """One chunk: the sums over each pixel's `spp` camera samples of a `width × rows` image
    through `camera` (traceable; `width`, `rows`, `spp` static).

    **Returns:** `(radiance (rows, width, 3), depth (rows, width), normal, albedo
    (rows, width, 3), nonfinite)`: the sums of the module docstring's quantities, non-finite
    radiance samples counted as black, and how many there were. `render` compiles this per
    chunk shape; `renderer.inverse` differentiates it in the material parameters."""
    key_camera, key_shade = jax.random.split(key)
    o, d, tmin, tmax = generate_rays(camera, width, rows, key_camera, spp=spp)
    rays = Rays(o.reshape(-1, 3), d.reshape(-1, 3), tmin.reshape(-1), tmax.reshape(-1))
    s = integrator.li(rays, key_shade)
    finite = jnp.all(jnp.isfinite(s.radiance), axis=-1)
    forward = -camera.to_world[:3, 2] / jnp.linalg.norm(camera.to_world[:3, 2])
    depth = s.distance * (rays.directions @ forward)

    def pixel_sum(x):
        return x.reshape(rows, width, spp, *x.shape[1:]).sum(axis=2)

    return (
        pixel_sum(jnp.where(finite[:, None], s.radiance, 0.0)),
        pixel_sum(depth),
        pixel_sum(s.normal),
        pixel_sum(s.albedo),
        jnp.sum(~finite),
    )


def chunk_key(base, band: int, pass_index: int):
    """The PRNG key of chunk `(band, pass_index)` of an image seeded `base = PRNGKey(seed)`
    (module docstring, determinism)."""
    return jax.random.fold_in(jax.random.fold_in(base, band), pass_index)


def _kernel(static, dyn, camera, base, chunk, width, rows, spp):
    """`sample_sums` of chunk `chunk = (band, pass_index)` (int32), its key derived here, in
    the compiled kernel, so that the host compiles no key arithmetic of its own."""
    key = chunk_key(base, chunk[0], chunk[1])
    return sample_sums(eqx.combine(dyn, static), camera, key, width, rows, spp)


_KERNELS = {kind: AotCache(kind) for kind in ("render", "lookup", "lookup_short")}
SHORT_LOOKUP_SAMPLES = 1 << 18
"""Camera samples of an image up to which a `"lookup"` kernel compiles as `"lookup_short"`
(`common.compiler_options`: about 0.9 s less compile, 1-3 µs more per sample)."""


def kernel_kind(integrator: AbstractIntegrator, samples: int) -> str:
    """The compiler options' kind for rendering `samples` camera samples in all with
    `integrator`: its `kernel_kind`, `"lookup_short"` for a lookup of few samples."""
    kind = integrator.kernel_kind
    return "lookup_short" if kind == "lookup" and samples <= SHORT_LOOKUP_SAMPLES else kind


def _compiled(integrator, camera, base, chunk, width, rows, spp, kind):
    """The kernel compiled for this integrator structure and shape (kept per process) with
    the compiler options of `kind`, and the seconds its compilation took (0 when it was
    kept)."""
    dyn, static = eqx.partition(integrator, eqx.is_array)
    signature = (AotCache.signature(integrator), width, rows, spp)

    def make():
        return jax.jit(lambda dy, cam, b, c: _kernel(static, dy, cam, b, c, width, rows, spp))

    return _KERNELS[kind].compiled(signature, make, dyn, camera, base, chunk)


def render(scene: Scene, options: RenderOptions, *, tree=None) -> RenderResult:
    """Render `scene` as `options` say (module docstring).

    **Arguments:**

    - `scene`: a loaded `Scene`.
    - `options`: `RenderOptions`.
    - `tree`: a BVH of the scene's triangles to reuse (default: built here).

    **Returns:** a `RenderResult`. Raises `common.memory.MemoryLimitError` before any work
    when `render_bytes` exceeds the memory limit.
    """
    memory.check(render_bytes(scene, options),
                 f"rendering {options.width} x {options.height} pixels in mode {options.mode}"
                 + (f" with {patch_count(scene, options.patch_size):.3g} radiosity patches"
                    if options.mode == "radiosity" else ""))
    start = time.perf_counter()
    if tree is None:
        tree = jax.block_until_ready(trace.build(scene.geometry))
    build_s = time.perf_counter() - start
    integrator = MODES[options.mode](scene, options, tree)
    w, h, spp = options.width, options.height, options.spp
    rows, samples = chunking(w, h, spp, options.chunk_samples)
    bands, passes = math.ceil(h / rows), spp // samples
    base = jax.random.PRNGKey(options.seed)
    dyn = eqx.filter(integrator, eqx.is_array)
    shapes = ((h, w, 3), (h, w), (h, w, 3), (h, w, 3))
    sums = [np.zeros(shape) for shape in shapes]
    cameras = [band_camera(scene.camera, w, h, b * rows, rows) for b in range(bands)]
    nonfinite, compile_s, compiles, done = 0, 0.0, 0, 0
    kind = kernel_kind(integrator, w * h * spp)
    start = time.perf_counter()
    with progress_bar(total=bands * passes, desc=options.mode, unit="chunks",
                      enabled=options.progress) as bar:
        try:
            for k in range(passes):
                pass_sums = [np.zeros(shape) for shape in shapes]
                for b, camera in enumerate(cameras):
                    valid = min(rows, h - b * rows)
                    chunk = np.array([b, k], np.int32)
                    fn, seconds = _compiled(integrator, camera, base, chunk, w, rows, samples,
                                            kind)
                    compile_s += seconds
                    compiles += seconds > 0
                    *parts, bad = fn(dyn, camera, base, chunk)
                    for total, part in zip(pass_sums, parts, strict=True):
                        total[b * rows : b * rows + valid] += np.asarray(part)[:valid]
                    nonfinite += int(bad)
                    bar.update()
                for total, part in zip(sums, pass_sums, strict=True):
                    total += part
                done += 1
        except KeyboardInterrupt:
            if done == 0:
                raise
    render_s = time.perf_counter() - start - compile_s
    image, depth, normal, albedo = (s / (done * samples) for s in sums)
    return RenderResult(
        image=image.astype(np.float32),
        aovs={"depth": depth.astype(np.float32), "normal": normal.astype(np.float32),
              "albedo": albedo.astype(np.float32)},
        options=options,
        spp=done * samples,
        build_s=build_s,
        compile_s=compile_s,
        render_s=render_s,
        chunks=bands * passes,
        nonfinite=nonfinite,
        compiles=compiles,
        warnings=integrator.warnings,
    )
