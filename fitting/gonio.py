"""The virtual gonioreflectometer: measurement samples of any Mitsuba BSDF.

Two modes:

- **`eval`**: Mitsuba's `BSDF.eval` on a plan's direction pairs (`fitting.plans`), one
  vectorised call through `brdf.mitsuba.interop.eval_bsdf`, which divides Mitsuba's cosine out.
  Exact and noise-free; the weights are the plan's.
- **`image`**: an image-based measurement (`fitting.sphere`): for each of K light directions,
  Mitsuba's path tracer renders a sphere of the material at `spp` samples per pixel, and every
  pixel wholly on the lit sphere gives one pair, `value = radiance / (irradiance · ⟨cos θi⟩)`.
  The samples carry the render's Monte Carlo noise; the images are kept (`Measurement.images`)
  and written as OpenEXR beside the samples.

**Sizes checked first.** `measure` estimates the memory a measurement needs from the sizes
it is asked for (`measurement_bytes`: pairs of the plan, or pixels, sub-pixel rays, samples
per pixel and lights) and refuses, before allocating anything, what cannot fit
(`common.memory.MemoryLimitError`, naming the estimate and the limit).

```python
from fitting import gonio

m = gonio.measure({"type": "roughconductor", "alpha": 0.1, "material": "Au"}, plan="uniform")
gonio.save_measurement(m, "gold.npz")
```
"""

from __future__ import annotations

import contextlib
import dataclasses
import numbers
import os
import time
from pathlib import Path

import numpy as np

from brdf.mitsuba.interop import eval_bsdf
from brdf.mitsuba.runtime import mitsuba
from common import memory
from common.atomic import atomic_path
from common.exr import write_exr
from common.progress import progress_bar

from . import formats, halfdiff, plans
from .samples import Samples, now
from .source import Source, load_source
from .sphere import IRRADIANCE, build_rig, light_directions, lit_pixels

MODES = ("eval", "image")
EVAL_BYTES_PER_PAIR = 512  # plan arrays, Mitsuba's evaluation, the float64 samples (about 250 measured)
PIXEL_BYTES = 128  # image mode, per pixel: the pixel frame and view, the pairs it gives
SUBPIXEL_BYTES = 32  # per sub-pixel ray of the footprint tests: normal, hit flag, cosine
LIGHT_PIXEL_BYTES = 96  # per light and pixel: the image (float32 RGB) and the pairs kept
MAX_RENDER_SAMPLES = 2**32  # camera samples of one render: the limit of Mitsuba's JIT variants
SUBPIXELS = 8  # sub-pixel rays per axis of `measure_image`


@dataclasses.dataclass(frozen=True)
class Measurement:
    """The result of `measure`: the samples, and in mode `image` the rendered radiance images
    `(K, H, W, 3)` float32 (one per light direction, in the order of `meta["plan"]["lights"]`)."""

    samples: Samples
    images: np.ndarray | None = None


def _meta(source: Source, plan: dict, mode: str, spp, seed, dropped: dict, seconds: float) -> dict:
    mi = mitsuba()
    return {
        "source": source.description,
        "plan": plan,
        "mode": mode,
        "spp": spp,
        "seed": seed,
        "created": now(),
        "dropped": dropped,
        "seconds": round(seconds, 6),
        "mitsuba": {"version": mi.__version__, "variant": mi.variant()},
    }


def measure_eval(source, plan: plans.Plan) -> Samples:
    """Mode `eval`: the BSDF's exact values on the pairs of `plan`.

    **Arguments:**

    - `source`: the BSDF (anything `fitting.source.load_source` takes).
    - `plan`: the direction pairs and weights.
    """
    start = time.perf_counter()
    source = load_source(source)
    value, _ = eval_bsdf(source.bsdf, plan.wi, plan.wo)
    meta = _meta(
        source,
        plan.meta,
        "eval",
        None,
        plan.meta.get("seed"),
        dict(plan.dropped),
        time.perf_counter() - start,
    )
    return Samples(plan.wi, plan.wo, value, plan.weight, meta)


def measure_image(
    source,
    lights: int = 8,
    resolution: int = 128,
    spp: int = 16,
    seed: int = 0,
    subpixels: int = SUBPIXELS,
    progress: bool = True,
) -> Measurement:
    """Mode `image`: render a sphere of the material for each light, pixels to samples.

    **Arguments:**

    - `source`: the BSDF (anything `fitting.source.load_source` takes).
    - `lights`: number K of light directions, `γk = (k + 1/2) π / K` from the view direction.
    - `resolution`: image width and height in pixels.
    - `spp`: samples per pixel of the path tracer.
    - `seed`: the render of light `k` uses Mitsuba's seed `seed · K + k`.
    - `subpixels`: sub-pixel rays per axis for the footprint tests and averages.
    - `progress`: show a progress bar over the light directions.

    Weights assume an isotropic BRDF (see `fitting.sphere`).
    """
    start = time.perf_counter()
    source = load_source(source)
    rig = build_rig(source, resolution, spp, subpixels)
    directions, d_cos = light_directions(lights)
    images, parts = [], []
    dropped = {"silhouette": lights * rig.geometry.silhouette, "terminator": 0}
    with progress_bar(total=lights, desc="light directions", unit="lights",
                      enabled=progress) as bar:
        for k in range(lights):
            image = rig.render(directions[k], seed * lights + k)
            pixels = lit_pixels(rig.geometry, directions[k])
            radiance = image.reshape(-1, 3)[pixels.index].astype(np.float64)
            value = radiance / (IRRADIANCE * pixels.cos_i)[:, None]
            weight = 2.0 * np.pi * d_cos[k] * rig.geometry.solid_angle[pixels.index]
            images.append(image)
            parts.append((pixels.wi, pixels.wo, value, weight))
            dropped["terminator"] += pixels.terminator
            bar.update()
    wi, wo, value, weight = (np.concatenate(a) for a in zip(*parts, strict=True))
    plan = {
        "name": "sphere",
        "lights": directions.tolist(),
        "resolution": resolution,
        "subpixels": subpixels,
        "camera": "orthographic, from +z",
        "weights": "isotropic",
        "pairs_per_light": [len(p[0]) for p in parts],
    }
    meta = _meta(source, plan, "image", spp, seed, dropped, time.perf_counter() - start)
    return Measurement(Samples(wi, wo, value, weight, meta), np.stack(images))


def measure(
    source,
    *,
    mode: str = "eval",
    plan: str = "uniform",
    count: int = 20000,
    steps: tuple[float, float, float, float] = (5.0, 30.0, 5.0, 30.0),
    cells: tuple[int, int, int] = halfdiff.MERL_CELLS,
    spp: int = 16,
    lights: int = 8,
    resolution: int = 128,
    seed: int = 0,
    progress: bool = True,
) -> Measurement:
    """Measure `source` in `mode` `"eval"` (with `plan`, see `fitting.plans.make`) or
    `"image"` (with `spp`, `lights`, `resolution`); the other mode's arguments are ignored.
    Work that cannot fit in memory is refused first (`measurement_bytes`)."""
    check_measurement(mode=mode, plan=plan, count=count, steps=steps, cells=cells, spp=spp,
                      lights=lights, resolution=resolution)
    source = load_source(source)
    if mode == "image":
        return measure_image(source, lights, resolution, spp, seed, progress=progress)
    the_plan = plans.make(plan, count=count, seed=seed, steps=steps, cells=cells, bsdf=source.bsdf)
    return Measurement(measure_eval(source, the_plan))


def check_measurement(*, mode: str, plan: str, count: int, steps, cells, spp: int,
                      lights: int, resolution: int) -> None:
    """Refuse, before anything is allocated or named, a measurement whose arguments are
    invalid (`ValueError`), whose memory estimate (`measurement_bytes`) exceeds the limit
    (`common.memory.MemoryLimitError`), or whose image-mode render is too large
    (`check_render_samples`)."""
    if mode not in MODES:
        raise ValueError(f"mode: unknown mode {mode!r}; known modes: {', '.join(MODES)}")
    nbytes, what = measurement_bytes(mode=mode, plan=plan, count=count, steps=steps,
                                     cells=cells, spp=spp, lights=lights,
                                     resolution=resolution)
    memory.check(nbytes, what)
    if mode == "image":
        check_render_samples(resolution, spp)


def _positive(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
        raise ValueError(f"{name}: must be a positive integer, got {value!r}")
    return int(value)


def measurement_bytes(*, mode: str = "eval", plan: str = "uniform", count: int = 20000,
                      steps=(5.0, 30.0, 5.0, 30.0), cells=halfdiff.MERL_CELLS, spp: int = 16,
                      lights: int = 8, resolution: int = 128) -> tuple[float, str]:
    """The estimated peak memory of `measure` with these arguments, in bytes, and the work
    named for a message; the arguments are validated (`ValueError`) on the way.

    Mode `eval`: `EVAL_BYTES_PER_PAIR` per pair of the plan (`fitting.plans.pair_count`).
    Mode `image`, with `P = resolution²` pixels: `P · (PIXEL_BYTES + SUBPIXELS² ·
    SUBPIXEL_BYTES + lights · LIGHT_PIXEL_BYTES)` (Mitsuba's render loops over its samples
    without storing them: `spp` costs time, not memory; see `check_render_samples`).
    """
    if mode == "image":
        resolution, spp = _positive("resolution", resolution), _positive("spp", spp)
        lights = _positive("lights", lights)
        pixels = float(resolution) ** 2
        nbytes = pixels * (PIXEL_BYTES + SUBPIXELS**2 * SUBPIXEL_BYTES
                           + lights * LIGHT_PIXEL_BYTES)
        return nbytes, (f"the image-mode measurement ({lights} lights, {resolution} x "
                        f"{resolution} pixels)")
    pairs = plans.pair_count(plan, count=count, steps=steps, cells=cells)
    return float(pairs) * EVAL_BYTES_PER_PAIR, f"the {plan} plan of {pairs:.4g} pairs"


def check_render_samples(resolution: int, spp: int) -> None:
    """Raise `ValueError` when one image-mode render would take more than
    `MAX_RENDER_SAMPLES` camera samples (`resolution² · spp`), more than Mitsuba's JIT
    variants take in one pass (it would fail, or run for hours, after the set-up)."""
    samples = float(resolution) ** 2 * spp
    if samples > MAX_RENDER_SAMPLES:
        raise ValueError(
            f"spp: {resolution} x {resolution} pixels at {spp} spp are {samples:.3g} camera "
            f"samples per light, more than one render takes ({MAX_RENDER_SAMPLES:.3g}); "
            "lower --spp or --resolution")


def image_paths(path: str | os.PathLike, count: int) -> list[Path]:
    """The OpenEXR files beside the samples file `path`: `STEM_light00.exr`, ..."""
    path = Path(path)
    return [path.with_name(f"{path.stem}_light{k:02d}.exr") for k in range(count)]


def save_measurement(measurement: Measurement, path: str | os.PathLike) -> list[Path]:
    """Write the samples to `path` (format by extension, `fitting.formats`: `.npz`, `.csv`,
    `.binary`) and any images beside it, all or nothing.

    The image file names are recorded in the samples' `meta["images"]`. Returns the paths
    written, the samples file first.
    """
    path = Path(path)
    samples, images = measurement.samples, measurement.images
    exr = [] if images is None else image_paths(path, len(images))
    if exr:
        meta = {**samples.meta, "images": [p.name for p in exr]}
        samples = dataclasses.replace(samples, meta=meta)
    lights = samples.meta["plan"].get("lights", [])
    with contextlib.ExitStack() as stack:
        for k, target in enumerate(exr):
            tmp = stack.enter_context(atomic_path(target))
            attributes = {"brdf_light_direction": lights[k], "brdf_samples": path.name}
            write_exr(tmp, images[k], attributes=attributes)
        formats.write(samples, path)  # atomic; on failure the stack removes the images
    return [path, *exr]
