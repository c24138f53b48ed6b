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

Steps: load the stage; check the unknowns (`renderer.inverse.problem.Unknowns.of`) before
anything slow; read the target (an image file, or `"mitsuba"`: Mitsuba's render of the
scene's ground truths at `target_spp`, size `width × height`, default 128 pixels wide at the
camera's aspect) and check its size; build the mask (an image, material regions, or both:
their product); fit (`renderer.inverse.solve.fit_image`); write the `FitResult`s as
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

from common.exr import write_exr
from common.units import Runner
from fitting.result import save_results
from renderer import trace
from renderer.inverse.problem import Unknowns
from renderer.inverse.solve import ImageFit, ImageFitOptions, fit_image
from renderer.inverse.targets import (
    camera_aspect,
    check_target,
    material_mask,
    mitsuba_target,
    read_mask,
    read_target,
)
from renderer.usd import load_stage

MITSUBA_TARGET = "mitsuba"
DEFAULT_WIDTH = 128


@dataclasses.dataclass(frozen=True, kw_only=True)
class FitImageReport:
    """What `fit_image_file` did: the `ImageFit`, the files written and the lines to print."""

    fit: ImageFit
    files: tuple[Path, ...]
    lines: tuple[str, ...]


def _target(target, scene, options: ImageFitOptions, *, exposure, width, height, target_spp):
    if str(target) != MITSUBA_TARGET:
        return read_target(target, exposure=exposure)
    aspect = camera_aspect(scene.camera)
    width = width or (round(height * aspect) if height else DEFAULT_WIDTH)
    height = height or max(round(width / aspect), 1)
    return mitsuba_target(scene, width, height, spp=target_spp, mode=options.mode,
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
    options = options or ImageFitOptions()
    runner = Runner(client)
    loaded = load_stage(scene_path, time=time_code, camera=camera)
    scene = loaded.scene
    Unknowns.of(scene, materials, models, lights)  # bad unknowns fail before the target
    tgt = _target(target, scene, options, exposure=exposure, width=width, height=height,
                  target_spp=target_spp)
    check_target(tgt, scene.camera, width=width, height=height)
    tree = jax.block_until_ready(trace.build(scene.geometry))
    weight = np.ones((tgt.height, tgt.width), np.float32)
    if mask is not None:
        weight = weight * read_mask(mask, tgt)
    if mask_materials:
        weight = weight * material_mask(scene, mask_materials, tgt.width, tgt.height,
                                        seed=options.seed, tree=tree)
    fit = fit_image(scene, tgt, materials, models, lights=lights, mask=weight,
                    options=options, tree=tree, progress=progress, runner=runner)
    output = Path(output)
    output.parent.mkdir(parents=True, exist_ok=True)
    save_results(list(fit.results.values()), output)
    fitted_path = output.with_name(f"{output.stem}.fitted.exr")
    difference_path = output.with_name(f"{output.stem}.difference.exr")
    write_exr(fitted_path, fit.check.image, None, {"scene": str(scene_path),
                                                   "spp": str(fit.check.spp)})
    write_exr(difference_path, fit.check.image - tgt.image)
    files = [output, fitted_path, difference_path]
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
    from renderer.inverse.report import write_report
    from renderer.rendering import render

    comparison = None
    if gonio and any(scene.materials[r].mitsuba is not None for r in fit.unknowns.rows):
        comparison = compare_fits(fit, target, cache_dir=directory / "cache", tree=tree,
                                  runner=runner)
    y0 = fit.unknowns.initial()
    start = with_unknowns(scene, fit.unknowns, fit.unknowns.models(y0))
    options = fit.options.render(target.width, target.height, spp=fit.options.spp_check,
                                 seed=fit.options.seed, chunk_samples=fit.chunk_samples)
    start_image = render(start, options, tree=tree).image
    write_report(fit, target, directory, comparison=comparison, start_image=start_image)
    return directory
