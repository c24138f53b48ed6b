"""What `brdf-scene fit-image` does, as one plain function: load, fit, write.

```python
from renderer.inverse import ImageFitOptions
from renderer.inverse.workflow import fit_image_file
done = fit_image_file("scenes/sphere-trio.usda", "mitsuba",
                      ["/World/Looks/Floor", "/World/Looks/Gold"], ["lambert", "ggx-conductor"],
                      "fits.json", options=ImageFitOptions(mode="path", spp=8), width=96,
                      report="report/")
print("\\n".join(done.lines))
```

Steps: check every output path against every input (`check_fit_image_paths`: the derived
`<stem>.fitted.exr`, `<stem>.difference.exr` and the report's files included) before
anything is read; load the stage; check the unknowns (`renderer.inverse.problem.Unknowns.of`)
before anything slow; refuse an image target on a stage without a usable camera (the
framing camera a render falls back to is not the one the image was taken through); refuse a
fit whose memory estimate (`fit_bytes`) exceeds the limit (`common.memory`, `--max-memory`);
read the target (an image file, or `"mitsuba"`: Mitsuba's render of the scene's ground
truths at `target_spp`, size `width × height`, default 128 pixels wide at the camera's
aspect) and check its size; build the mask (an image, material regions, or both: their
product) and refuse a target without usable signal inside it
(`renderer.inverse.targets.check_signal`); fit (`renderer.inverse.solve.fit_image`); write the `FitResult`s as
`fitting.save_results` does (`output`), the fitted render at fresh seeds beside it
(`<stem>.fitted.exr`) and its difference from the target (`<stem>.difference.exr`, fitted
minus target); optionally the fitted scene as a USD layer (`usd`,
`renderer.inverse.layer`) and the report (`report`, `renderer.inverse.report`, with the
comparison against the gonioreflectometer fits and the ground truths when `gonio` and the
materials have them, `renderer.inverse.comparison`).
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable, Sequence
from pathlib import Path

import jax
import numpy as np

from common import memory
from common.exr import write_exr
from common.outputs import check_outputs
from common.units import Runner
from fitting.result import save_results
from renderer import trace
from renderer.inverse.problem import Unknowns
from renderer.inverse.solve import ImageFit, ImageFitOptions, fit_image
from renderer.inverse.targets import (
    camera_aspect,
    check_signal,
    check_target,
    material_mask,
    mitsuba_target,
    read_mask,
    read_target,
)
from renderer.usd import load_stage, stage_files

MITSUBA_TARGET = "mitsuba"
DEFAULT_WIDTH = 128


@dataclasses.dataclass(frozen=True, kw_only=True)
class FitImageReport:
    """What `fit_image_file` did: the `ImageFit`, the files written and the lines to print."""

    fit: ImageFit
    files: tuple[Path, ...]
    lines: tuple[str, ...]


def output_paths(output: str | os.PathLike, *, usd: str | os.PathLike | None = None,
                 report: str | os.PathLike | None = None) -> dict[str, Path]:
    """Every file `fit_image_file` writes, by the option it comes from: the results
    (`--output`), the fitted render and the difference beside them, the USD layer (`--usd`)
    and each file of the report directory (`--report`, `renderer.inverse.report.REPORT_FILES`),
    for `common.outputs.check_outputs`."""
    from renderer.inverse.report import REPORT_FILES

    output = Path(output)
    paths = {"--output": output}
    if output.name:  # "." or "/": a directory, which check_outputs refuses
        paths["--output (fitted render)"] = fitted_path(output)
        paths["--output (difference)"] = difference_path(output)
    if usd is not None:
        paths["--usd"] = Path(usd)
    if report is not None:
        paths.update({f"--report ({name})": Path(report) / name for name in REPORT_FILES})
    return paths


def check_fit_image_paths(scene_path, target, output, *, mask=None, usd=None,
                          report=None) -> None:
    """`common.outputs.check_outputs` of every file `fit_image_file` writes (`output_paths`,
    and the report's cache folder, which no input may lie in) against every file it reads
    (the stage and every file it is made of, `renderer.usd.stage_files`; the target unless
    it is `"mitsuba"`; the mask): `OutputPathError`."""
    from renderer.inverse.report import CACHE_DIRECTORY

    inputs = [*stage_files(scene_path), mask] + ([] if str(target) == MITSUBA_TARGET
                                                 else [target])
    owned = {"--report (cache)": Path(report) / CACHE_DIRECTORY} if report is not None else {}
    check_outputs(output_paths(output, usd=usd, report=report),
                  [p for p in inputs if p is not None],
                  directories={"--report": report}, owned=owned)


def fitted_path(output: Path) -> Path:
    """The fitted render beside the results file `output`: `<stem>.fitted.exr`."""
    return output.with_name(f"{output.stem}.fitted.exr")


def difference_path(output: Path) -> Path:
    """The difference image beside the results file `output`: `<stem>.difference.exr`."""
    return output.with_name(f"{output.stem}.difference.exr")


FIT_PIXEL_BYTES = 64
"""Memory of an image fit per pixel besides its renders (`fit_bytes`): the target, its
valid pixels and weights, the fitted render and its difference (float32 RGB each)."""
CHECK_PIXEL_BYTES = 12
"""Per pixel and check batch: the batch's float32 RGB image, kept until they are scored."""
TANGENT_PIXEL_BYTES = 24
"""Per pixel and unknown: the forward-mode tangent of the pixel's radiance and the residual
rows of the Jacobian (float32 RGB each)."""
MITSUBA_PIXEL_BYTES = 64
"""Per pixel of a Mitsuba target: its film (RGBA and weight, float32), the float64 sum of
the passes and the float32 result."""


def fit_bytes(scene, width: int, height: int, unknowns: int, options: ImageFitOptions) -> float:
    """Estimated peak memory of an image fit of `width × height` pixels and `unknowns`
    parameters (the constants above, and `renderer.rendering.render_bytes` of one of its
    renders): coarse, to refuse hopeless sizes before any work (`common.memory`)."""
    from renderer.rendering import render_bytes

    pixels = float(width) * height
    per_pixel = (FIT_PIXEL_BYTES + CHECK_PIXEL_BYTES * options.check_batches
                 + TANGENT_PIXEL_BYTES * (unknowns + 1))
    render = options.render(width, height, spp=options.spp, seed=options.seed,
                            chunk_samples=options.chunk_samples)
    return pixels * per_pixel + render_bytes(scene, render)


def _mitsuba_size(scene, width: int | None, height: int | None) -> tuple[int, int]:
    """The size of a Mitsuba target: as asked, else at the camera's aspect, 128 wide."""
    aspect = camera_aspect(scene.camera)
    width = width or (round(height * aspect) if height else DEFAULT_WIDTH)
    return width, height or max(round(width / aspect), 1)


def _target(target, scene, options: ImageFitOptions, *, size, target_spp, exposure):
    if size is None:
        return read_target(target, exposure=exposure)
    return mitsuba_target(scene, *size, spp=target_spp, mode=options.mode,
                          max_depth=options.max_depth, seed=options.seed)


def fit_image_file(
    scene_path: str | os.PathLike,
    target: str | os.PathLike,
    materials: Sequence[str],
    models: Sequence[str],
    output: str | os.PathLike,
    *,
    lights: Sequence[str] = (),
    options: ImageFitOptions | None = None,
    exposure: float = 0.0,
    width: int | None = None,
    height: int | None = None,
    target_spp: int = 1024,
    mask: str | os.PathLike | None = None,
    mask_materials: Sequence[str] = (),
    usd: str | os.PathLike | None = None,
    report: str | os.PathLike | None = None,
    gonio: bool = True,
    time_code: float | None = None,
    camera: str | None = None,
    progress: Callable[[], None] | None = None,
    client=None,
) -> FitImageReport:
    """Fit `models` of `materials` in the stage `scene_path` to `target` and write the
    results (module docstring). `ValueError`/`FileNotFoundError`/`renderer.usd.StageError`
    for bad input, before anything is written. `options` default: `ImageFitOptions()`.
    `client`: a `distributed.Client` on which the units of work run (the check renders, the
    report's gonioreflectometer fits and check renders; the solve itself is one joint
    program and runs here); None: this process."""
    check_fit_image_paths(scene_path, target, output, mask=mask, usd=usd, report=report)
    options = options or ImageFitOptions()
    runner = Runner(client)
    loaded = load_stage(scene_path, time=time_code, camera=camera)
    scene = loaded.scene
    unknowns = Unknowns.of(scene, materials, models, lights)  # bad ones fail before the target
    if str(target) != MITSUBA_TARGET and scene.info.camera_path is None:
        raise ValueError(
            f"{scene_path}: no camera could be used ({'; '.join(loaded.warnings) or 'none'}); "
            "a target image was taken through a camera, and the fit must render the same "
            "view: add a UsdGeom.Camera to the stage or name one with --camera")
    size = _mitsuba_size(scene, width, height) if str(target) == MITSUBA_TARGET else None
    if size is not None:
        memory.check(fit_bytes(scene, *size, unknowns.size, options)
                     + float(size[0]) * size[1] * MITSUBA_PIXEL_BYTES,
                     f"the image fit of {size[0]}×{size[1]} pixels")
    tgt = _target(target, scene, options, size=size, target_spp=target_spp,
                  exposure=exposure)
    check_target(tgt, scene.camera, width=width, height=height)
    memory.check(fit_bytes(scene, tgt.width, tgt.height, unknowns.size, options),
                 f"the image fit of {tgt.width}×{tgt.height} pixels")
    tree = jax.block_until_ready(trace.build(scene.geometry))
    weight = np.ones((tgt.height, tgt.width), np.float32)
    if mask is not None:
        weight = weight * read_mask(mask, tgt)
    if mask_materials:
        weight = weight * material_mask(scene, mask_materials, tgt.width, tgt.height,
                                        seed=options.seed, tree=tree)
    check_signal(tgt, weight)
    fit = fit_image(scene, tgt, materials, models, lights=lights, mask=weight,
                    options=options, tree=tree, progress=progress, runner=runner)
    output = Path(output)
    output.parent.mkdir(parents=True, exist_ok=True)
    save_results(list(fit.results.values()), output)
    fitted, difference = fitted_path(output), difference_path(output)
    write_exr(fitted, fit.check.image, None, {"scene": str(scene_path),
                                              "spp": str(fit.check.spp)})
    write_exr(difference, fit.check.image - tgt.image)
    files = [output, fitted, difference]
    if usd is not None:
        from renderer.inverse.layer import write_fitted_layer

        files.append(write_fitted_layer(scene_path, fit.results,
                                        {p: v["scale"] for p, v in fit.lights.items()}, usd))
    if report is not None:
        files.append(_write_report(fit, tgt, scene, Path(report), gonio=gonio, tree=tree,
                                   runner=runner))
    error = fit.check.error
    lines = [f"{name}: {result.summary()}" for name, result in fit.results.items()]
    lines += [f"{name}: {', '.join(result.flags)}" for name, result in fit.results.items()
              if result.flags]
    lines += [f"light {p}: intensity scale {v['scale']:.4g} ± {v['uncertainty']:.2g}"
              for p, v in fit.lights.items()]
    lines += [f"warning: {w}" for w in loaded.warnings]
    lines.append(f"solve: {fit.steps} steps ({fit.status}), compile {fit.compile_s:.1f} s, run "
                 f"{fit.run_s:.1f} s; {options.loss} {fit.losses[options.loss]:.4g} at the "
                 f"solve's seed")
    lines.append(f"check at fresh seeds ({fit.check.batches} × {fit.check.spp} spp): relative "
                 f"RMS error {error.value:.4f} [{error.lower:.4f}, {error.upper:.4f}]")
    lines.append("wrote " + ", ".join(str(f) for f in files))
    return FitImageReport(fit=fit, files=tuple(files), lines=tuple(lines))


def _write_report(fit: ImageFit, target, scene, directory: Path, *, gonio: bool, tree,
                  runner: Runner) -> Path:
    """The report directory, with the comparison when `gonio` and the fitted materials
    carry ground truths, and the scene at the fit's start."""
    from renderer.inverse.comparison import compare_fits
    from renderer.inverse.problem import with_unknowns
    from renderer.inverse.report import CACHE_DIRECTORY, write_report
    from renderer.rendering import render

    comparison = None
    if gonio and any(scene.materials[r].mitsuba is not None for r in fit.unknowns.rows):
        comparison = compare_fits(fit, target, cache_dir=directory / CACHE_DIRECTORY, tree=tree,
                                  runner=runner)
    y0 = fit.unknowns.initial()
    start = with_unknowns(scene, fit.unknowns, fit.unknowns.models(y0))
    options = fit.options.render(target.width, target.height, spp=fit.options.spp_check,
                                 seed=fit.options.seed, chunk_samples=fit.chunk_samples)
    start_image = render(start, options, tree=tree).image
    write_report(fit, target, directory, comparison=comparison, start_image=start_image)
    return directory
