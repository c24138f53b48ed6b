"""The `brdf-fit` command: one typer app; each command parses its arguments and calls the
library (`fitting.gonio`, `fitting.summary`, `fitting.plot`), which is importable on its own.

```
brdf-fit measure --bsdf '{"type": "roughconductor", "alpha": 0.1, "material": "Au"}' \\
    --plan uniform --count 20000 --mode eval --seed 0 -o gold.npz
brdf-fit inspect gold.npz --plot gold.png
```
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Annotated

import typer

from . import gonio, plans, summary
from .plot import plot_incidence_plane
from .samples import load

app = typer.Typer(help="BRDF measurement and fitting workbench.", no_args_is_help=True)

_ERRORS = (ValueError, FileNotFoundError, RuntimeError)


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
    """The measurement source of the options: a plugin dict, XML text or an XML file path."""
    if (bsdf is None) == (model is None):
        raise typer.BadParameter("give exactly one of --bsdf and --model", param_hint="--bsdf")
    if model is not None:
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


Opt = typer.Option


@app.command()
def measure(
    output: Annotated[Path, Opt("-o", "--output", help="samples file to write (.npz)")],
    bsdf: Annotated[
        str | None, Opt(help="Mitsuba BSDF: a JSON plugin dict, an XML snippet, or an XML file")
    ] = None,
    model: Annotated[str | None, Opt(help="one of our models instead, e.g. 'ggx+lambert'")] = None,
    params: Annotated[str, Opt(help="JSON parameters of --model (defaults for the rest)")] = "{}",
    mode: Annotated[str, Opt(help="eval (exact BSDF values) or image (rendered sphere)")] = "eval",
    plan: Annotated[str, Opt(help=f"eval-mode plan: {', '.join(plans.PLANS)}")] = "uniform",
    count: Annotated[int, Opt(help="pairs, for the uniform and specular plans")] = 20000,
    steps: Annotated[
        str, Opt(help="gonio plan steps theta_i,phi_i,theta_o,phi_o in degrees")
    ] = "5,30,5,30",
    cells: Annotated[str, Opt(help="halfdiff plan cells theta_h,theta_d,phi_d")] = "90,90,180",
    spp: Annotated[int, Opt(help="image mode: samples per pixel")] = 16,
    lights: Annotated[int, Opt(help="image mode: number of light directions")] = 8,
    resolution: Annotated[int, Opt(help="image mode: image width and height")] = 128,
    seed: Annotated[int, Opt(help="random seed")] = 0,
    progress: Annotated[bool, Opt(help="progress bar over light directions (image mode)")] = True,
):
    """Measure a BSDF and write a samples file (in image mode also one EXR per light)."""
    source = _source(bsdf, model, params)
    steps_deg = _numbers(steps, 4, float, "--steps")
    grid = _numbers(cells, 3, int, "--cells")
    start = time.perf_counter()
    try:
        result = gonio.measure(
            source,
            mode=mode,
            plan=plan,
            count=count,
            steps=steps_deg,
            cells=grid,
            spp=spp,
            lights=lights,
            resolution=resolution,
            seed=seed,
            progress=progress,
        )
        written = gonio.save_measurement(result, output)
    except _ERRORS as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(1) from None
    typer.echo(summary.one_line(result.samples, time.perf_counter() - start, written))


@app.command()
def inspect(
    file: Annotated[Path, typer.Argument(help="samples file (.npz)")],
    plot: Annotated[
        Path | None, Opt(help="write a plot of values in the plane of incidence")
    ] = None,
):
    """Print a samples file's metadata and statistics, and optionally plot it."""
    try:
        samples = load(file)
        typer.echo(summary.describe(samples))
        if plot is not None:
            shown = plot_incidence_plane(samples, plot)
            typer.echo(f"plot: {shown} samples near the plane of incidence -> {plot}")
    except _ERRORS as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(1) from None
