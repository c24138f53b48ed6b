"""The report of an image fit: images, tables and every number, in one directory.

`write_report(fit, target, directory, comparison=...)` writes:

| file | what |
| --- | --- |
| `target.exr`, `target.png` | the target (linear; the preview at the report's exposure) |
| `start.png` | the scene at the fit's starting point, when given |
| `fitted.exr`, `fitted.png` | the fitted scene at the check's fresh seeds (mean of its batches) |
| `difference.exr`, `difference.png` | fitted minus target; the PNG maps the signed difference to blue (darker than the target), white, red (brighter), at ±25 % of the target's 99th percentile luminance, grey outside the mask |
| `mask.png` | the pixel weights the fit used (white: in) |
| `report.json` | the fits (`FitResult` dicts), light scales, losses, the check, the trajectory, the comparison with the gonioreflectometer and the truth, the options |
| `report.md` | the same as tables, with the pictures |

Every text of `report.md` that came from the user's files (the target's path, prim paths,
flags, notes) is escaped (`common.markdown.escape`): no Markdown viewer renders it as HTML.

Every PNG of the scene shares one exposure (`exposure` stops; default the one that puts the
target's 99th percentile luminance at 0.8), so that they compare by eye.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from pathlib import Path

import numpy as np
from PIL import Image

from common.atomic import atomic_path
from common.colour import LUMINANCE
from common.exr import FILE_MODE, write_exr
from common.image import srgb_encode, write_png
from common.markdown import escape
from renderer.inverse.comparison import MaterialComparison
from renderer.inverse.solve import ImageFit
from renderer.inverse.targets import Target

REPORT_FILES = ("target.exr", "target.png", "start.png", "fitted.exr", "fitted.png",
                "difference.exr", "difference.png", "mask.png", "report.json", "report.md")
"""Every file `write_report` may write into its directory (the table above)."""
CACHE_DIRECTORY = "cache"
"""The report directory's folder of cached gonioreflectometer fits (`renderer.inverse.comparison`)."""

DIFFERENCE_RANGE = 0.25
"""The difference image saturates at this fraction of the target's 99th percentile."""


def auto_exposure(image) -> float:
    """Stops that put the 99th percentile luminance of `image` at 0.8 (0 for a black one)."""
    p99 = float(np.percentile(np.asarray(image) @ LUMINANCE, 99))
    return math.log2(0.8 / p99) if p99 > 0 else 0.0


def difference_picture(fitted, target, weight) -> np.ndarray:
    """The signed difference as 8-bit RGB (module docstring)."""
    scale = DIFFERENCE_RANGE * max(float(np.percentile(np.asarray(target) @ LUMINANCE, 99)), 1e-12)
    d = np.clip(((np.asarray(fitted) - np.asarray(target)) @ LUMINANCE) / scale, -1.0, 1.0)
    white = np.ones(d.shape + (3,))
    red, blue = np.array([0.85, 0.1, 0.1]), np.array([0.1, 0.25, 0.85])
    rgb = np.where(d[..., None] > 0, white + d[..., None] * (red - 1.0),
                   white - d[..., None] * (blue - 1.0))
    rgb = np.where((np.asarray(weight) > 0)[..., None], rgb, 0.5)
    return np.round(srgb_encode(rgb) * 255.0).astype(np.uint8)


def _write_picture(path: Path, pixels: np.ndarray) -> None:
    with atomic_path(path) as tmp:
        Image.fromarray(pixels).save(tmp, format="PNG")
        os.chmod(tmp, FILE_MODE)


def report_data(fit: ImageFit, target: Target,
                comparison: list[MaterialComparison] | None = None) -> dict:
    """Everything the report states, as JSON-ready data."""
    error = fit.check.error
    return {
        "target": target.source,
        "size": [target.width, target.height],
        "options": dataclasses.asdict(fit.options),
        "pixels": int(np.count_nonzero(fit.weight > 0)),
        "fits": {name: r.to_dict() for name, r in fit.results.items()},
        "lights": fit.lights,
        "losses": fit.losses,
        "check": {"spp": fit.check.spp, "batches": fit.check.batches,
                  "error": error.to_dict(), "losses": fit.check.losses},
        "solve": {"steps": fit.steps, "status": fit.status, "compile_s": fit.compile_s,
                  "run_s": fit.run_s},
        "trajectory": [{"seconds": t, "cost": c} for t, _, c in fit.trajectory],
        "comparison": [dataclasses.asdict(row) for row in comparison or []],
    }


def _fmt(value) -> str:
    """A number to 4 digits, a list as a tuple; an undetermined uncertainty (infinite, or
    None as strict JSON stores it) as `undetermined`."""
    if isinstance(value, list):
        return "(" + ", ".join(_fmt(v) for v in value) + ")"
    if value is None or (isinstance(value, float) and math.isinf(value)):
        return "undetermined"
    return f"{value:.4g}" if isinstance(value, float) and math.isfinite(value) else str(value)


def _with_sigma(params: dict, sigma: dict) -> str:
    parts = []
    for k, v in params.items():
        s = sigma.get(k)
        parts.append(f"{k} = {_fmt(v)} ± {_fmt(s)}" if s is not None else f"{k} = {_fmt(v)}")
    return "<br>".join(parts)


def _error(e: dict) -> str:
    return f"{e['value']:.4f} [{e['lower']:.4f}, {e['upper']:.4f}]"


def report_markdown(data: dict, pictures: list[str]) -> str:
    """The Markdown page of `report_data`'s `data` with the named `pictures`."""
    o, check = data["options"], data["check"]
    lines = [
        "# Image fit",
        "",
        f"Target: {escape(data['target'])} ({data['size'][0]}×{data['size'][1]}, "
        f"{data['pixels']} pixels fitted). Mode `{o['mode']}`, {o['spp']} spp, seed "
        f"{o['seed']}, max depth {o['max_depth']}, loss `{o['loss']}`.",
        "",
        f"Solve: {data['solve']['steps']} steps ({data['solve']['status']}), compile "
        f"{data['solve']['compile_s']:.1f} s, run {data['solve']['run_s']:.1f} s. Losses at "
        "the solve's random numbers: " + ", ".join(f"{k} {v:.4g}"
                                                    for k, v in data["losses"].items()) + ".",
        "",
        f"Check at fresh seeds ({check['batches']} batches of {check['spp']} spp): relative "
        f"RMS error {_error(check['error'])} ({check['error']['confidence']:.0%} bounds); "
        + ", ".join(f"{k} {v:.4g}" for k, v in check["losses"].items()) + ".",
        "",
        "| material | model | parameters ± one standard deviation | flags |",
        "| --- | --- | --- | --- |",
    ]
    for name, r in data["fits"].items():
        lines.append(f"| {escape(name)} | {escape(r['model'])} | "
                     f"{_with_sigma(r['params'], r['uncertainty'])} "
                     f"| {escape('; '.join(r['flags']))} |")
    if data["lights"]:
        lines += ["", "| light | intensity scale |", "| --- | --- |"]
        lines += [f"| {escape(p)} | {v['scale']:.4g} ± {v['uncertainty']:.2g} |"
                  for p, v in data["lights"].items()]
    if data["comparison"]:
        lines += ["", "## Against the gonioreflectometer and the truth", "",
                  "Image error: relative RMS error of a render with the candidate against the "
                  "target (fresh seeds, bounds as above).", "",
                  "| material | candidate | parameters | time s | image error |",
                  "| --- | --- | --- | --- | --- |"]
        for row in data["comparison"]:
            for label in ("image", "gonio", "truth"):
                if label not in row["params"]:
                    continue
                time_s = row["times"].get(label)
                lines.append(
                    f"| {escape(row['material'])} | {label} | "
                    f"{_with_sigma(row['params'][label], {})} "
                    f"| {'' if time_s is None else f'{time_s:.2f}'} | "
                    f"{_error(row['errors'][label]) if label in row['errors'] else ''} |")
            for note in row["notes"]:
                lines.append(f"| {escape(row['material'])} | note | {escape(note)} | | |")
    lines += ["", *(f"![{p}]({p})" for p in pictures), ""]
    return "\n".join(lines)


def write_report(fit: ImageFit, target: Target, directory: str | os.PathLike, *,
                 comparison: list[MaterialComparison] | None = None, start_image=None,
                 exposure: float | None = None) -> dict:
    """Write the report (module docstring) into `directory` and return its data."""
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    stops = auto_exposure(target.image) if exposure is None else exposure
    fitted = fit.check.image
    write_exr(out / "target.exr", target.image, None, {"source": target.source})
    write_exr(out / "fitted.exr", fitted, None, {"spp": str(fit.check.spp)})
    write_exr(out / "difference.exr", fitted - target.image)
    pictures = ["target.png"]
    write_png(out / "target.png", target.image, stops)
    if start_image is not None:
        write_png(out / "start.png", start_image, stops)
        pictures.append("start.png")
    write_png(out / "fitted.png", fitted, stops)
    _write_picture(out / "difference.png", difference_picture(fitted, target.image, fit.weight))
    _write_picture(out / "mask.png", np.round(np.clip(fit.weight, 0, 1) * 255).astype(np.uint8))
    pictures += ["fitted.png", "difference.png", "mask.png"]
    data = report_data(fit, target, comparison)
    with atomic_path(out / "report.json") as tmp:
        tmp.write_text(json.dumps(data, indent=1, allow_nan=True))
    with atomic_path(out / "report.md") as tmp:
        tmp.write_text(report_markdown(data, pictures))
    return data
