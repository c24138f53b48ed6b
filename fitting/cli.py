"""The `brdf-fit` command: one typer app; each command parses its arguments and calls the
library (`fitting.gonio`, `fitting.formats`, `fitting.batch`, `fitting.summary`,
`fitting.plot`), which is importable on its own.

```
brdf-fit measure --bsdf '{"type": "roughconductor", "alpha": 0.1, "material": "Au"}' \\
    --plan uniform --count 20000 --mode eval --seed 0 -o gold.npz
brdf-fit inspect gold.npz --plot gold.png
brdf-fit convert gold.npz gold.csv
brdf-fit fit gold.npz --model ggx --model blinn-phong --loss log --solver lm --starts 16 \
    -o fits.json --report report/ --select --usd fitted.usda
```

**Start-up.** The module imports only typer and the standard library; each command imports
what it needs (JAX, Mitsuba, usd-core) when it runs, so `brdf-fit --help` and every
`--help` start at once (`benchmarks/bench_startup.py`).

**Exit status** (`docs/errors.md`): 0 when everything asked for was done; 1 when some work
failed or was refused (a file that cannot be read, a failed fit, an estimate over the memory
limit), with every failure printed and the rest done; 2 for a malformed command line (an
unknown name, an option value out of range, an output that would overwrite an input),
before any work.
"""

from __future__ import annotations

import time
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
    memory_limit,
    mtlx_surfaces,
    non_negative_finite,
    usage_error,
)
from common.cluster import DEFAULT_TIMEOUT_S

PLAN_NAMES = ("uniform", "gonio", "halfdiff", "specular")  # fitting.plans.PLANS
MODE_NAMES = ("eval", "image")  # fitting.gonio.MODES
LOSS_NAMES = ("l2cos", "log", "rel", "cbrt")  # fitting.losses.LOSSES
FORMAT_NAMES = ("npz", "csv", "merl")  # fitting.formats.FORMATS

app = typer.Typer(help="BRDF measurement and fitting workbench.", no_args_is_help=True)


@app.callback()
def _main():
    """BRDF measurement and fitting workbench (JAX's compilation cache is kept on disk)."""
    compilation_cache.enable()


_ERRORS = (ValueError, OSError, RuntimeError)  # reported as `error: ...`, exit status 1


def _fail(exc: Exception):
    typer.echo(f"error: {exc}", err=True)
    raise typer.Exit(1)


def _numbers(text: str, count: int, kind, option: str) -> tuple:
    parts = [p for p in text.replace(",", " ").split() if p]
    try:
        values = tuple(kind(p) for p in parts)
    except ValueError:
        raise typer.BadParameter(
            f"expected {count} numbers, got {text!r}", param_hint=option
        ) from None
    if len(values) != count:
        raise typer.BadParameter(f"expected {count} numbers, got {text!r}", param_hint=option)
    return values


def _source(bsdf: str | None, model: str | None, params: str):
    """The measurement source of the options: a plugin dict, XML text or an XML file path.
    `--model` and `--params` are checked here (the model is built once), so that their
    errors are plain usage errors, not a traceback from inside Mitsuba's plugin loader."""
    import json

    if (bsdf is None) == (model is None):
        raise typer.BadParameter("give exactly one of --bsdf and --model", param_hint="--bsdf")
    if model is not None:
        from brdf import get_model

        try:
            spec = get_model(model)
        except ValueError as exc:
            raise usage_error(exc, "--model") from None
        try:
            spec.from_json(params)
        except ValueError as exc:
            raise usage_error(exc, "--params") from None
        return {"type": "jax_brdf", "model": model, "params": params}
    text = bsdf.strip()
    if text.startswith("{"):
        try:
            return json.loads(text)
        except json.JSONDecodeError as exc:
            raise typer.BadParameter(
                f"not a JSON plugin dict: {exc}", param_hint="--bsdf"
            ) from None
    return text if text.startswith("<") else Path(text)


def _check_outputs(outputs: dict, inputs=(), directories=None, owned=None) -> None:
    """`common.outputs.check_outputs`, its refusals as usage errors of the option named."""
    from common.outputs import OutputPathError, check_outputs

    try:
        check_outputs(outputs, inputs, directories, owned)
    except OutputPathError as exc:
        option = next((name for name in (*outputs, *(directories or {}), *(owned or {}))
                       if str(exc).startswith(name)), None)
        raise usage_error(exc, option or "--output") from None


def _format_of_name(path: Path, option: str) -> str:
    from .formats import format_of_name

    try:
        return format_of_name(path)
    except ValueError as exc:
        raise usage_error(exc, option) from None


Opt = typer.Option
MaxMemory = Annotated[str | None, Opt("--max-memory", help=MAX_MEMORY_HELP,
                                      callback=memory_limit)]


@app.command()
def measure(
    output: Annotated[Path, Opt("-o", "--output", help="samples file to write (.npz, .csv or "
                                                       ".binary)")],
    bsdf: Annotated[
        str | None, Opt(help="Mitsuba BSDF: a JSON plugin dict, an XML snippet, or an XML file")
    ] = None,
    model: Annotated[str | None, Opt(help="one of our models instead, e.g. 'ggx+lambert'")] = None,
    params: Annotated[str, Opt(help="JSON parameters of --model (defaults for the rest)")] = "{}",
    mode: Annotated[str, Opt(help="eval (exact BSDF values) or image (rendered sphere)")] = "eval",
    plan: Annotated[str, Opt(help=f"eval-mode plan: {', '.join(PLAN_NAMES)}")] = "uniform",
    count: Annotated[int, Opt(min=1, help="pairs, for the uniform and specular plans")] = 20000,
    steps: Annotated[
        str, Opt(help="gonio plan steps theta_i,phi_i,theta_o,phi_o in degrees")
    ] = "5,30,5,30",
    cells: Annotated[str, Opt(help="halfdiff plan cells theta_h,theta_d,phi_d")] = "90,90,180",
    spp: Annotated[int, Opt(min=1, help="image mode: samples per pixel")] = 16,
    lights: Annotated[int, Opt(min=1, help="image mode: number of light directions")] = 8,
    resolution: Annotated[int, Opt(min=1, help="image mode: image width and height")] = 128,
    seed: Annotated[int, Opt(help="random seed")] = 0,
    progress: Annotated[bool, Opt(help="progress bar over light directions (image mode)")] = True,
    max_memory: MaxMemory = None,
):
    """Measure a BSDF and write a samples file (in image mode also one EXR per light)."""
    from common import memory

    if mode not in MODE_NAMES:
        raise typer.BadParameter(f"unknown mode {mode!r}; known modes: {', '.join(MODE_NAMES)}",
                                 param_hint="--mode")
    if plan not in PLAN_NAMES:
        raise typer.BadParameter(f"unknown plan {plan!r}; known plans: {', '.join(PLAN_NAMES)}",
                                 param_hint="--plan")
    _format_of_name(output, "--output")
    steps_deg = _numbers(steps, 4, float, "--steps")
    grid = _numbers(cells, 3, int, "--cells")
    source = _source(bsdf, model, params)
    from . import gonio, summary

    try:  # the size first: the image names below are as many as the lights
        with memory.limited(max_memory):
            gonio.check_measurement(mode=mode, plan=plan, count=count, steps=steps_deg,
                                    cells=grid, spp=spp, lights=lights, resolution=resolution)
    except _ERRORS as exc:
        _fail(exc)
    images = gonio.image_paths(output, lights) if mode == "image" else []
    _check_outputs({"--output": output, **{f"--output (image of light {k})": p
                                           for k, p in enumerate(images)}},
                   [source] if isinstance(source, Path) else [])

    start = time.perf_counter()
    try:
        with memory.limited(max_memory):
            result = gonio.measure(source, mode=mode, plan=plan, count=count, steps=steps_deg,
                                   cells=grid, spp=spp, lights=lights, resolution=resolution,
                                   seed=seed, progress=progress)
        written = gonio.save_measurement(result, output)
    except _ERRORS as exc:
        _fail(exc)
    typer.echo(summary.one_line(result.samples, time.perf_counter() - start, written))


@app.command()
def inspect(
    file: Annotated[Path, typer.Argument(help="samples file (.npz, .csv or MERL .binary; "
                                              "by extension, else by content)")],
    plot: Annotated[
        Path | None, Opt(help="write a plot of values in the plane of incidence")
    ] = None,
    max_memory: MaxMemory = None,
):
    """Print a samples file's metadata and statistics, and optionally plot it."""
    from common import memory

    _check_outputs({"--plot": plot}, [file])
    from . import formats, summary

    try:
        with memory.limited(max_memory):
            samples = formats.read(file)
        typer.echo(summary.describe(samples))
        if plot is not None:
            from .plot import plot_incidence_plane

            shown = plot_incidence_plane(samples, plot)
            typer.echo(f"plot: {shown} samples near the plane of incidence -> {plot}")
    except _ERRORS as exc:
        _fail(exc)


@app.command()
def convert(
    source: Annotated[Path, typer.Argument(help="samples file to read (.npz, .csv, .binary; "
                                                "by extension, else by content)")],
    target: Annotated[Path, typer.Argument(help="samples file to write (format by extension "
                                                "or --to)")],
    from_format: Annotated[str | None, Opt("--from", help=f"format of SOURCE: "
                                                          f"{', '.join(FORMAT_NAMES)}")] = None,
    to_format: Annotated[str | None, Opt("--to", help=f"format of TARGET: "
                                                      f"{', '.join(FORMAT_NAMES)}")] = None,
    drop_below_horizon: Annotated[bool, Opt(help="drop (and count) pairs at or below the "
                                                 "horizon instead of failing")] = False,
    max_memory: MaxMemory = None,
):
    """Convert a samples file between the formats (npz, CSV, MERL), with the round trips of
    fitting.formats: npz exact, CSV exact but for directions (about 1e-15), MERL binned into
    its cells."""
    from common import memory

    for name, option in ((from_format, "--from"), (to_format, "--to")):
        if name is not None and name not in FORMAT_NAMES:
            raise typer.BadParameter(f"{name!r} is not one of {', '.join(FORMAT_NAMES)}",
                                     param_hint=option)
    target_format = to_format or _format_of_name(target, "--to")
    _check_outputs({"TARGET": target}, [source])
    from . import formats

    try:
        with memory.limited(max_memory):
            samples = formats.convert(source, target, source_format=from_format,
                                      target_format=target_format,
                                      drop_below_horizon=drop_below_horizon)
    except _ERRORS as exc:
        _fail(exc)
    source_format = from_format or formats.detect(source)
    note = "; binned into MERL's cells" if target_format == "merl" else ""
    typer.echo(f"converted {len(samples)} samples: {source} ({source_format}) -> {target} "
               f"({target_format}){note}")


@app.command()
def fit(
    files: Annotated[list[Path], typer.Argument(help="samples files (.npz, .csv or MERL "
                                                     ".binary; by extension, else content)")],
    model: Annotated[list[str], Opt("--model", "-m", help="model to fit (repeatable)")] = None,
    solver: Annotated[list[str], Opt("--solver", "-s", help="solver (repeatable)")] = None,
    loss: Annotated[str, Opt(help=f"optimised loss: {', '.join(LOSS_NAMES)}")] = "log",
    starts: Annotated[int, Opt(min=1, help="starting points per fit")] = 8,
    seed: Annotated[int, Opt(help="seed of the random starts")] = 0,
    output: Annotated[Path | None, Opt("-o", "--output", help="results JSON")] = None,
    report: Annotated[Path | None, Opt(help="directory for a Markdown report with plots")] = None,
    select: Annotated[bool, Opt(help="choose the simplest good-enough model per file")] = False,
    tolerance: Annotated[float, Opt(help="selection: relative slack on the best loss (>= 0)",
                                    callback=non_negative_finite)] = 0.1,
    usd: Annotated[Path | None, Opt(help="write the fitted materials as a USD layer")] = None,
    mtlx_surface: MtlxSurface = "both",
    progress: Annotated[bool, Opt(help="progress bar (fit groups done, running, failed)")] = True,
    max_memory: MaxMemory = None,
    cache: Annotated[Path | None, Opt(help="keep each fit group's fits here as it finishes "
                                           "and reuse them (resumes an interrupted "
                                           "batch)")] = None,
    workers: Workers = None,
    cluster: Cluster = None,
    cluster_timeout: ClusterTimeout = DEFAULT_TIMEOUT_S,
):
    """Fit every file with every model (and solver); print a table, write JSON, a report
    and a USD material layer. Exit status 1 when any file or fit failed (the others are
    still fitted and written); failed fits are never exported."""
    from common import memory

    check_cluster(workers, cluster)
    surfaces = mtlx_surfaces(mtlx_surface)
    from .report import report_files

    reported = {} if report is None else {
        f"--report ({name})": report / name for name in report_files(files)}
    _check_outputs({"--output": output, "--usd": usd, **reported}, files,
                   {"--report": report}, owned={"--cache": cache})
    from .batch import UnusableName, check_names, exportable, fit_files
    from .report import results_table, write_report
    from .result import save_results

    models = model or ["ggx"]
    solvers = solver or ["lm"]
    try:
        check_names(models, solvers, loss)
    except UnusableName as exc:  # a bad model, solver or loss name: nothing can run
        raise usage_error(exc, f"--{exc.what}") from None
    try:
        with memory.limited(max_memory), \
                cluster_session(workers, cluster, cluster_timeout) as client:
            fitted = fit_files(files, models, solvers=solvers, loss=loss, starts=starts,
                               seed=seed, select=select, tolerance=tolerance,
                               progress=progress, client=client, cache_dir=cache)
    except _ERRORS as exc:  # a cluster that cannot be reached or used, a cache unwritable
        _fail(exc)
    typer.echo(results_table(fitted, quote=str))
    results = [r for f in fitted for r in f.results]
    problems = []
    try:
        if output is not None:
            save_results(results, output)
            typer.echo(f"results: {len(results)} fits -> {output}")
        if report is not None:
            typer.echo(f"report: {write_report(fitted, report)}")
        if select:
            for f in fitted:
                if f.selection is not None:
                    typer.echo(f"selected for {f.path.name}: {f.selection.best.model}")
        if usd is not None:
            chosen, skipped = exportable(fitted)
            problems += [f"not exported: {why}" for why in skipped]
            if chosen:
                from .usd_export import write_material_layer

                write_material_layer(chosen, usd, {f.path.stem: f.samples for f in fitted
                                                    if f.path.stem in chosen},
                                     surfaces=surfaces)
            typer.echo(f"usd: {len(chosen)} materials -> {usd}" if chosen else
                       f"usd: nothing to export, {usd} not written")
    except _ERRORS as exc:
        problems.append(f"writing the outputs: {exc}")
    for f in fitted:
        if f.error is not None:
            problems.append(f"failed: {f.error}")
        problems += [f"failed: {f.path}: {r.model} / {r.solver}: {r.status} "
                     f"({'; '.join(r.flags) or 'no finite loss'})"
                     for r in f.results if r.failed]
    for line in problems:
        typer.echo(line, err=True)
    if problems:
        raise typer.Exit(1)


def main() -> None:
    """The console command: `app`, ended by `common.entry.run` (no interpreter teardown)."""
    from common.entry import run

    run(app)
