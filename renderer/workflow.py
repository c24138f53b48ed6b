"""What the `brdf-scene` commands do, as plain functions (the command line only parses).

- `describe(load_result) -> str`: what a stage loaded into, and what it could not.
- `render_file(path, options, output, ...) -> RenderReport`: load a stage, render it, write
  the EXR (and the PNG preview), optionally render the Mitsuba reference of the same scene
  and compare.
- `output_paths(output, ...)`: the files `render_file` writes, which it checks first
  (`common.outputs.check_outputs`): none may be the stage or a file it is made of (a layer,
  a texture: `renderer.usd.stage_files`), nor another of them (`-o x.png` and its
  preview), nor a directory, nor in a missing directory.

JAX, usd-core and Mitsuba are imported by the functions that use them (Mitsuba only for a
reference), so importing this module, as the command line does, costs nothing.

```python
from renderer.rendering import RenderOptions
from renderer.workflow import render_file
report = render_file("scene.usda", RenderOptions(mode="direct", shadows=True), "out.exr",
                     reference=True)
print("\\n".join(report.lines))
```
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import TYPE_CHECKING

from common.outputs import check_outputs

if TYPE_CHECKING:
    from renderer.rendering import RenderOptions, RenderResult

    from .usd import LoadResult

REFERENCE_INTEGRATOR = {"direct": "direct", "opengl": "direct", "path": "path",
                        "radiosity": "path"}
"""The Mitsuba integrator that `--reference` uses for each mode (`opengl` is compared with the
physically based `direct`: the difference is what the lighting model costs; `path` and
`radiosity` with Mitsuba's `path` at the same `max_depth`, `radiosity` on the diffuse scene it
solves, `renderer.integrators.radiosity.diffuse_scene`)."""


def describe(loaded: LoadResult) -> str:
    """A readable account of a loaded stage: geometry, lights (with prim paths), materials
    (with where they came from), the camera, the sublayers and references USD could not
    load, and every other warning (what was not supported)."""
    scene = loaded.scene
    info = scene.info
    lines = [
        f"stage: {info.path}" + (f" at time {info.time:g}" if info.time is not None else ""),
        f"  up axis {info.up_axis}, {info.meters_per_unit:g} m per unit",
        f"geometry: {scene.geometry.num_triangles} triangles from {len(scene.prim_names)} prims",
        f"camera: {info.camera_path or 'default framing camera'}",
        f"lights: {', '.join(f'{scene.lights.count(k)} {k}' for k in scene.light_types) or 'none'}",
    ]
    for kind in scene.light_types:
        for path in dict.fromkeys(scene.light_names.get(kind, ())):
            lines.append(f"  {kind}: {path}")
    lines.append(f"materials: {len(scene.materials)}")
    for record in scene.materials:
        truth = ", Mitsuba ground truth" if record.mitsuba is not None else ""
        emits = ", emissive" if record.emissive else ""
        lines.append(f"  {record.name}: {record.source} -> {_model_name(record.model)}"
                     f"{truth}{emits}")
    unloaded = info.unloaded
    lines.append(f"not loaded: {len(unloaded) or 'nothing'}")
    lines.extend(f"  {u}" for u in unloaded)
    others = [w for w in loaded.warnings if w.removeprefix("not loaded: ") not in unloaded]
    lines.append(f"not supported: {len(others) or 'nothing'}")
    lines.extend(f"  {w}" for w in others)
    return "\n".join(lines)


def _model_name(model) -> str:
    lobes = getattr(model, "lobes", None)
    return " + ".join(type(m).__name__ for m in lobes) if lobes else type(model).__name__


@dataclasses.dataclass(frozen=True)
class RenderReport:
    """What `render_file` did: the render, the files written and the lines to print (the
    summary line first, then warnings and the reference comparison)."""

    result: RenderResult
    files: tuple[Path, ...]
    lines: tuple[str, ...]


def output_paths(output: str | os.PathLike, *, preview: bool = True,
                 reference: bool = False) -> dict[str, Path]:
    """The files `render_file` writes, by what they are: the EXR (`-o`), the PNG preview
    (same stem) and the Mitsuba reference (`<stem>.mitsuba.exr`)."""
    output = Path(output)
    paths = {"-o": output}
    if not output.name:  # "." or "/": a directory, which check_outputs refuses
        return paths
    if preview:
        paths["PNG preview"] = output.with_suffix(".png")
    if reference:
        paths["Mitsuba reference"] = output.with_name(f"{output.stem}.mitsuba.exr")
    return paths


def render_file(
    path: str | os.PathLike,
    options: RenderOptions,
    output: str | os.PathLike,
    *,
    time: float | None = None,
    camera: str | None = None,
    aovs: tuple[str, ...] = (),
    preview: bool = True,
    exposure: float = 0.0,
    reference: bool = False,
) -> RenderReport:
    """Load `path`, render it with `options` and write `output` (OpenEXR).

    **Arguments:**

    - `path`: the USD stage; `time`, `camera`: as for `renderer.usd.load_stage`.
    - `options`: the `RenderOptions`.
    - `output`: the `.exr` to write; with `preview`, a `.png` beside it (same stem, at
      `exposure` stops).
    - `aovs`: AOVs to add to the EXR (`depth`, `normal`, `albedo`).
    - `reference`: also render the scene with Mitsuba (`REFERENCE_INTEGRATOR`, same size and
      spp, seed `options.seed`; for `radiosity` its diffuse scene), write it as
      `<stem>.mitsuba.exr` and report the relative MSE of the render against it.

    **Returns:** a `RenderReport`.

    **Raises:** `common.exr.NonFiniteError`, and writes nothing, when any camera sample of
    the render had a NaN or infinite radiance (`RenderResult.nonfinite`: `render` drops them
    from their pixels, so the image would be biased without a trace). Before any work,
    `output_paths` are checked (`common.outputs.OutputPathError`).
    """
    from common.exr import NonFiniteError, write_exr
    from common.image import write_png
    from renderer.rendering import render

    from .usd import load_stage, stage_files

    files_out = output_paths(output, preview=preview, reference=reference)
    check_outputs(files_out, inputs=stage_files(path))
    loaded = load_stage(path, time=time, camera=camera)
    scene = loaded.scene
    result = render(scene, options)
    if result.nonfinite:
        raise NonFiniteError(
            f"{path}: {result.nonfinite} of {options.width * options.height * result.spp} "
            "camera samples have a NaN or infinite radiance, so the image is not finite; "
            "nothing written")
    output = Path(output)
    attributes = {"scene": str(path), "mode": options.mode, "spp": str(options.spp),
                  "seed": str(options.seed)}
    write_exr(output, result.image, {a: result.aovs[a] for a in aovs}, attributes)
    files = [output]
    if preview:
        png = files_out["PNG preview"]
        write_png(png, result.image, exposure)
        files.append(png)
    lines = [result.summary(scene)]
    lines.extend(f"warning: {w}" for w in loaded.warnings + result.warnings)
    if reference:
        from renderer.integrators.radiosity import diffuse_scene
        from renderer.reference.scene import render_reference
        from renderer.statistics.metrics import rel_mse

        integrator = REFERENCE_INTEGRATOR[options.mode]
        solved = diffuse_scene(scene)[0] if options.mode == "radiosity" else scene
        ref = render_reference(solved, options.width, options.height, options.spp,
                               integrator=integrator, seed=options.seed,
                               max_depth=options.max_depth if integrator == "path" else None)
        ref_path = files_out["Mitsuba reference"]
        write_exr(ref_path, ref.image, None, {**attributes, "renderer": "mitsuba"})
        files.append(ref_path)
        lines.extend(f"reference warning: {w}" for w in ref.warnings)
        lines.append(f"Mitsuba {REFERENCE_INTEGRATOR[options.mode]}: {ref.render_s:.2f} s; "
                     f"relative MSE of the render against it: {rel_mse(result.image, ref.image):.3g}")
    lines.append("wrote " + ", ".join(str(f) for f in files))
    return RenderReport(result, tuple(files), tuple(lines))
