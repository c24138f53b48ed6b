"""The `brdf-scene` command: `render`, `info` and `compare`; each command parses its arguments and calls
`renderer.workflow` (or `renderer.compare`), which is importable on its own.

```
brdf-scene render scene.usda --mode direct --shadows --spp 64 --width 512 --height 512 \\
    --time 24 --camera /cameras/main --seed 1 -o out.exr --aov depth --reference
brdf-scene render scene.usda --mode opengl --shading gouraud -o gl.exr
brdf-scene render scene.usda --mode path --max-depth 8 --spp 256 -o gi.exr --reference
brdf-scene render scene.usda --mode radiosity --patch-size 0.5 -o radiosity.exr
brdf-scene info scene.usda
brdf-scene compare scenes/glossy-corner.usda scenes/cornell-glossy.usda \
    --models lambert,ggx,ggx+lambert --modes opengl,direct,direct+shadows,path --spp 64 -o out/
```

**Start-up.** The module imports only typer and the standard library; JAX, usd-core and
Mitsuba are imported inside the commands that use them, so `--help` starts at once. The
names of the choices (`MODE_NAMES`, ...) are spelled here for the help text; a test keeps
them equal to the library's.

**Exit status** (`docs/errors.md`): 0 done; 1 the work failed or was refused (a stage that
cannot be loaded, a non-finite image, an estimate over the memory limit, any failed item
of `compare`); 2 a malformed command line (an unknown name, an option value out of range,
an output that would overwrite an input or another output), before any work.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from common import compilation_cache
from common.cli_options import (
    MAX_MEMORY_HELP,
    Cluster,
    ClusterTimeout,
    MtlxSurface,
    Workers,
    check_cluster,
    cluster_session,
    finite,
    memory_limit,
    mtlx_surfaces,
    positive_finite,
    usage_error,
)
from common.cluster import DEFAULT_TIMEOUT_S

MODE_NAMES = ("opengl", "direct", "path", "radiosity")  # renderer.rendering.MODES
SHADING_NAMES = ("flat", "gouraud", "phong")  # renderer.integrators.opengl.SHADINGS
VIEWER_NAMES = ("local", "infinite")  # renderer.integrators.opengl.VIEWERS
AOV_NAMES = ("depth", "normal", "albedo")  # common.exr.AOV_SHAPES
FIT_MODE_NAMES = ("direct", "direct+shadows", "path")  # renderer.inverse.FIT_MODES
IMAGE_LOSS_NAMES = ("rel", "log", "l2")  # renderer.inverse.IMAGE_LOSSES

app = typer.Typer(help="Render USD scenes with the workbench's JAX ray caster.",
                  no_args_is_help=True)
Opt = typer.Option


@app.callback()
def _main():
    """Render USD scenes (JAX's compilation cache is kept on disk)."""
    compilation_cache.enable()


def _errors() -> tuple:
    """The errors a command reports as `error: ...` with exit status 1."""
    from common.exr import NonFiniteError

    from .usd import StageError

    return (StageError, NonFiniteError, ValueError, OSError, RuntimeError)


def _choice(value: str, allowed, option: str) -> str:
    if value not in allowed:
        raise typer.BadParameter(f"{value!r} is not one of {', '.join(allowed)}",
                                 param_hint=option)
    return value


def _max_depth(value: int) -> int:
    if value == 0 or value < -1:
        raise typer.BadParameter(f"{value}: give -1 (unbounded) or a positive depth")
    return value


def _models(names: list[str]) -> None:
    """A usage error of `--model` for a name the model registry does not know."""
    from brdf import get_model

    for name in names:
        try:
            get_model(name)
        except ValueError as exc:
            raise usage_error(exc, "--model") from None


def _fail(exc: Exception):
    typer.echo(f"error: {exc}", err=True)
    raise typer.Exit(1)


MaxMemory = Annotated[str | None, Opt("--max-memory", help=MAX_MEMORY_HELP,
                                      callback=memory_limit)]


@app.command("render")
def render_command(
    scene: Annotated[Path, typer.Argument(help="USD stage (.usd, .usda, .usdc, .usdz)")],
    output: Annotated[Path, Opt("-o", "--output", help="OpenEXR file to write")],
    mode: Annotated[str, Opt(help=f"one of {', '.join(MODE_NAMES)}")] = "direct",
    shading: Annotated[str, Opt(help="opengl mode: flat, gouraud or phong; radiosity mode: "
                                     "flat shows patches, else smooth (gouraud)")] = "phong",
    shadows: Annotated[bool, Opt(help="direct mode: trace shadow rays")] = False,
    max_depth: Annotated[int, Opt(help="path and radiosity modes: longest light path "
                                       "(-1 unbounded, 2 direct light)",
                                  callback=_max_depth)] = -1,
    rr_depth: Annotated[int, Opt(min=1, help="path mode: depth where Russian roulette "
                                             "starts")] = 5,
    hide_emitters: Annotated[bool, Opt(help="path mode: camera rays do not see emitters")] = False,
    patch_size: Annotated[float | None, Opt(help="radiosity mode: longest patch edge, "
                                                 "metres", callback=positive_finite)] = None,
    spp: Annotated[int, Opt(min=1, help="samples per pixel")] = 16,
    width: Annotated[int, Opt(min=1, help="image width in pixels")] = 256,
    height: Annotated[int, Opt(min=1, help="image height in pixels")] = 256,
    time: Annotated[float | None, Opt(help="USD time code to read the stage at",
                                      callback=finite)] = None,
    camera: Annotated[str | None, Opt(help="prim path of the camera to use")] = None,
    seed: Annotated[int, Opt(help="random seed")] = 0,
    viewer: Annotated[str, Opt(help="opengl mode: local or infinite viewer")] = "local",
    half_vector: Annotated[bool, Opt(help="opengl mode: Blinn-Phong half vector")] = False,
    aov: Annotated[list[str] | None, Opt(help="AOV to add to the EXR: depth, normal, albedo "
                                               "(repeatable)")] = None,
    preview: Annotated[bool, Opt(help="write a PNG preview beside the EXR")] = True,
    exposure: Annotated[float, Opt(help="PNG preview exposure, stops",
                                   callback=finite)] = 0.0,
    reference: Annotated[bool, Opt(help="also render the scene with Mitsuba and compare")] = False,
    progress: Annotated[bool, Opt(help="show a progress bar")] = True,
    max_memory: MaxMemory = None,
):
    """Render a USD stage to OpenEXR (and a PNG preview), printing a summary line."""
    _choice(mode, MODE_NAMES, "--mode")
    _choice(shading, SHADING_NAMES, "--shading")
    _choice(viewer, VIEWER_NAMES, "--viewer")
    aovs = tuple(_choice(a, AOV_NAMES, "--aov") for a in (aov or ()))
    from common import memory
    from common.outputs import OutputPathError, check_outputs

    from .usd import stage_files
    from .workflow import output_paths, render_file

    try:
        check_outputs(output_paths(output, preview=preview, reference=reference),
                      stage_files(scene))
    except OutputPathError as exc:
        raise usage_error(exc, "--output") from None
    from renderer.rendering import RenderOptions

    try:
        options = RenderOptions(mode=mode, width=width, height=height, spp=spp, seed=seed,
                                shadows=shadows, shading=shading, viewer=viewer,
                                half_vector=half_vector, max_depth=max_depth,
                                rr_depth=rr_depth, hide_emitters=hide_emitters,
                                patch_size=patch_size, progress=progress)
    except ValueError as exc:  # an option of another mode
        raise usage_error(exc, "the mode's options") from None
    try:
        with memory.limited(max_memory):
            report = render_file(scene, options, output, time=time, camera=camera, aovs=aovs,
                                 preview=preview, exposure=exposure, reference=reference)
    except _errors() as exc:
        _fail(exc)
    typer.echo("\n".join(report.lines))


@app.command("info")
def info_command(
    scene: Annotated[Path, typer.Argument(help="USD stage")],
    time: Annotated[float | None, Opt(help="USD time code to read the stage at",
                                      callback=finite)] = None,
    camera: Annotated[str | None, Opt(help="prim path of the camera to use")] = None,
):
    """List what a stage loads into (geometry, lights, materials, camera) and what it could
    not load."""
    from .usd import load_stage
    from .workflow import describe

    try:
        loaded = load_stage(scene, time=time, camera=camera)
    except _errors() as exc:
        _fail(exc)
    typer.echo(describe(loaded))


@app.command("compare")
def compare_command(
    scenes: Annotated[list[Path], typer.Argument(help="USD stages to compare")],
    output: Annotated[Path, Opt("-o", "--output", help="output directory")],
    models: Annotated[str, Opt(help="candidate models, comma separated")] = "lambert,ggx,ggx+lambert",
    modes: Annotated[str, Opt(help="modes, comma separated: opengl, direct, "
                                   "direct+shadows, path")] = "opengl,direct,direct+shadows,path",
    spp: Annotated[int, Opt(min=1, help="samples per pixel of each JAX render, made in "
                                        "--batches batches of common seeds")] = 64,
    batches: Annotated[int, Opt(min=3, help="independent batches per render (>= 3): the "
                                            "uncertainty of every error comes from them")] = 4,
    max_spp: Annotated[int, Opt("--max-spp", min=1, help="most samples per pixel an "
                                                         "undecided decision may take")] = 256,
    reference_spp: Annotated[int, Opt(min=1, help="samples per pixel of Mitsuba's "
                                                  "reference")] = 1024,
    width: Annotated[int, Opt(min=1, help="image width")] = 96,
    height: Annotated[int, Opt(min=1, help="image height")] = 96,
    max_depth: Annotated[int, Opt(help="path length limit (Mitsuba's max_depth)",
                                  callback=_max_depth)] = 8,
    tolerance: Annotated[float, Opt(help="selection and local against global: the largest "
                                         "error E that is good enough (with --error pixel: "
                                         "RMS relative error per pixel)",
                                    callback=positive_finite)] = 0.05,
    error: Annotated[str, Opt(help="weighting of the error E: pixel (RMS relative error per "
                                   "pixel) or energy (relative error of the energy)")] = "pixel",
    confidence: Annotated[float, Opt(help="one-sided confidence level of the error bounds "
                                          "the decisions rest on")] = 0.95,
    fit_weighting: Annotated[str, Opt("--fit-weighting", help="fit to the uniform plan "
                                      "(uniform) or to the scene's own direction pairs "
                                      "(scene)")] = "uniform",
    samples: Annotated[int, Opt(min=1, help="measurement pairs per material")] = 6000,
    mtlx_surface: MtlxSurface = "both",
    seed: Annotated[int, Opt(help="render seed")] = 0,
    cache: Annotated[Path | None, Opt(help="cache directory (default OUTPUT/cache); a run "
                                           "again, or after an interruption, reuses what it "
                                           "holds")] = None,
    max_memory: MaxMemory = None,
    workers: Workers = None,
    cluster: Cluster = None,
    cluster_timeout: ClusterTimeout = DEFAULT_TIMEOUT_S,
):
    """Measure and fit every ground-truth material, decide per material which candidate is
    good enough (paired renders with common random numbers, a confidence bound on each
    error), compare local and global modes, and write OUTPUT/report.html and
    OUTPUT/results.json. Exit 1 if anything failed."""
    from common import memory
    from common.outputs import OutputPathError, check_outputs

    check_cluster(workers, cluster)
    from renderer.compare.pipeline import scene_folders
    from renderer.usd import stage_files

    folders = scene_folders(scenes)
    try:
        check_outputs({"--output (report.html)": output / "report.html",
                       "--output (results.json)": output / "results.json"},
                      [f for s in scenes for f in stage_files(s)],
                      directories={"--output": output},
                      owned={"--cache": cache if cache is not None else output / "cache",
                             **{f"--output (folder of {s})": output / f
                                for s, f in zip(scenes, folders, strict=True)}})
    except OutputPathError as exc:
        raise usage_error(exc, "--output / --cache") from None
    for s, f in zip(scenes, folders, strict=True):
        if f != s.stem:
            typer.echo(f"{s}: another scene has the file name {s.name}; this one's files go "
                       f"to {output / f}", err=True)
    from common.progress import progress_bar
    from renderer.compare import CompareOptions, compare_scenes
    from renderer.compare.material_fits import FitSettings

    try:
        options = CompareOptions(
            models=tuple(m.strip() for m in models.split(",") if m.strip()),
            modes=tuple(m.strip() for m in modes.split(",") if m.strip()),
            width=width, height=height, spp=spp, batches=batches, max_spp=max_spp,
            reference_spp=reference_spp, max_depth=max_depth, tolerance=tolerance,
            confidence=confidence, error=error, fit_weighting=fit_weighting, seed=seed,
            mtlx_surfaces=mtlx_surfaces(mtlx_surface), fit=FitSettings(count=samples, seed=seed))
    except ValueError as exc:  # an unknown model or mode name, inconsistent options
        raise usage_error(exc, "--models / --modes / the selection options") from None
    try:
        with (progress_bar(desc="compare", unit="steps") as bar, memory.limited(max_memory),
              cluster_session(workers, cluster, cluster_timeout) as client):
            results = compare_scenes(scenes, options, output, cache_dir=cache,
                                     progress=bar.step, client=client, unit_progress=True)
    except (OSError, RuntimeError) as exc:  # a cluster that cannot be reached or used
        _fail(exc)
    errors = [e for s in results.scenes for e in s.errors]
    for s in results.scenes:
        typer.echo(f"{s.scene}: selected {s.selection.chosen() if s.selection else {}}")
    for e in errors:
        typer.echo(f"failed: {e}", err=True)
    typer.echo(f"report: {output / 'report.html'}")
    if errors:
        raise typer.Exit(1)


@app.command("fit-image")
def fit_image_command(
    scene: Annotated[Path, typer.Argument(help="USD stage: geometry, camera, lights")],
    target: Annotated[str, Opt(help="target image (.exr linear; .png/.jpg sRGB), or 'mitsuba' "
                                    "for Mitsuba's render of the scene's ground truths")],
    material: Annotated[list[str], Opt(help="material prim path to fit (repeatable)")],
    model: Annotated[list[str], Opt(help="registry model: one for every material, or one per "
                                         "--material in order (repeatable)")],
    output: Annotated[Path, Opt("-o", "--output", help="fit results to write (.json)")],
    light: Annotated[list[str] | None, Opt(help="light prim path whose intensity scale is "
                                                "fitted too (repeatable)")] = None,
    mode: Annotated[str, Opt(help="direct, direct+shadows or path")] = "path",
    spp: Annotated[int, Opt(min=1, help="samples per pixel of every evaluation")] = 16,
    max_depth: Annotated[int, Opt(help="path mode: longest light path (-1 unbounded)",
                                  callback=_max_depth)] = 3,
    loss: Annotated[str, Opt(help="rel, log or l2")] = "rel",
    seed: Annotated[int, Opt(help="random seed of the solve (fixed within it)")] = 0,
    max_steps: Annotated[int, Opt(min=1, help="Levenberg-Marquardt steps per round")] = 50,
    rounds: Annotated[int, Opt(min=1, help="most solves, each sampling from the last "
                                           "optimum")] = 3,
    check_spp: Annotated[int | None, Opt(min=1, help="samples per pixel of each check batch at "
                                               "fresh seeds (default 4 x --spp)")] = None,
    mask: Annotated[Path | None, Opt(help="mask image of the target's size: fit where it is "
                                          "brighter than half")] = None,
    mask_material: Annotated[list[str] | None, Opt(help="fit only the pixels of this material "
                                                        "(repeatable)")] = None,
    exposure: Annotated[float, Opt(help="PNG/JPEG target: the stops it was shown at",
                                   callback=finite)] = 0.0,
    width: Annotated[int | None, Opt(min=1, help="image width (the target's; required "
                                                 "size)")] = None,
    height: Annotated[int | None, Opt(min=1, help="image height (the target's)")] = None,
    target_spp: Annotated[int, Opt(min=1, help="--target mitsuba: its samples per "
                                               "pixel")] = 1024,
    usd: Annotated[Path | None, Opt(help="write the fitted scene as a USD layer")] = None,
    report: Annotated[Path | None, Opt(help="report directory (images, tables, JSON)")] = None,
    gonio: Annotated[bool, Opt(help="report: compare with gonioreflectometer fits and the "
                                    "ground truths")] = True,
    time: Annotated[float | None, Opt(help="USD time code to read the stage at",
                                      callback=finite)] = None,
    camera: Annotated[str | None, Opt(help="prim path of the camera to use")] = None,
    progress: Annotated[bool, Opt(help="show a progress bar")] = True,
    max_memory: MaxMemory = None,
    workers: Workers = None,
    cluster: Cluster = None,
    cluster_timeout: ClusterTimeout = DEFAULT_TIMEOUT_S,
):
    """Fit material parameters (and light intensities) so that the scene's render matches a
    target image; write the fits, the fitted render and its difference from the target.
    With --workers or --cluster the check renders and the report's fits and renders run on
    a Dask cluster (the solve is one joint program and runs here)."""
    _choice(mode, FIT_MODE_NAMES, "--mode")
    _choice(loss, IMAGE_LOSS_NAMES, "--loss")
    _models(model)
    check_cluster(workers, cluster)
    from common.outputs import OutputPathError
    from renderer.inverse.workflow import check_fit_image_paths

    try:
        check_fit_image_paths(scene, target, output, mask=mask, usd=usd, report=report)
    except OutputPathError as exc:
        raise usage_error(exc, "--output / --usd / --report") from None
    from common import memory
    from common.progress import progress_bar
    from renderer.inverse.solve import ImageFitOptions
    from renderer.inverse.workflow import fit_image_file

    try:
        options = ImageFitOptions(mode=mode, spp=spp, seed=seed, max_depth=max_depth,
                                  loss=loss, max_steps=max_steps, rounds=rounds,
                                  check_spp=check_spp)
    except ValueError as exc:
        raise usage_error(exc, "the fit options") from None
    try:
        with (progress_bar(desc="fit-image", unit="evaluations", enabled=progress) as bar,
              memory.limited(max_memory),
              cluster_session(workers, cluster, cluster_timeout) as client):
            done = fit_image_file(
                scene, target, material, model, output, lights=light or (), options=options,
                exposure=exposure, width=width, height=height, target_spp=target_spp,
                mask=mask, mask_materials=mask_material or (), usd=usd, report=report,
                gonio=gonio, time_code=time, camera=camera, progress=bar.update,
                client=client)
    except _errors() as exc:
        _fail(exc)
    typer.echo("\n".join(done.lines))


def main() -> None:
    """The console command: `app`, ended by `common.entry.run` (no interpreter teardown)."""
    from common.entry import run

    run(app)
