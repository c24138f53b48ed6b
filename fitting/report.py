"""The fitting report: a Markdown page with the results table, the fitted lobes against the
samples in the plane of incidence, and speed against error.

`write_report(files, directory)` writes `report.md`, `speed_vs_error.png` (one point per
model × solver: fit time against the optimised loss, both on log scales) and one
`lobes_<index>_<file>.png` per file (`report_files` names them all before any work, for
`common.outputs.check_outputs`). File names, errors and every other text that came from the
user's files are escaped (`common.markdown.escape`), so that no Markdown viewer renders them
as HTML or Markdown.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

from common.atomic import atomic_path
from common.markdown import escape

from .batch import FileFits
from .plot import plot_incidence_plane


def _fmt(v) -> str:
    if isinstance(v, list):
        return "(" + ", ".join(f"{x:.3g}" for x in v) + ")"
    return f"{v:.4g}" if isinstance(v, float) and math.isfinite(v) else str(v)


def results_table(files: list[FileFits], quote=escape) -> str:
    """Markdown table: file, model, solver, parameters, every loss, time; `quote` turns the
    texts from the user's files into cells (default `escape`, for a Markdown page; `str` for
    a terminal)."""
    losses = sorted({k for f in files for r in f.results for k in r.losses})
    head = ["file", "model", "solver", "parameters", *losses, "compile s", "run s", "status"]
    rows = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for f in files:
        if not f.ok:
            rows.append(f"| {quote(f.path.name)} | **failed** | | {quote(f.error)} |"
                        + " |" * (len(head) - 4))
            continue
        for r in f.results:
            params = ", ".join(f"{k}={_fmt(v)}" for k, v in r.params.items())
            cells = [quote(f.path.name), quote(r.model), r.solver, params,
                     *[f"{r.losses.get(k, math.nan):.3g}" for k in losses],
                     f"{r.time_compile:.2f}", f"{r.time_run:.3f}", r.status]
            rows.append("| " + " | ".join(cells) + " |")
    return "\n".join(rows)


def plot_speed_vs_error(files: list[FileFits], path: Path) -> None:
    """One point per (model, solver) and file: fit time (compile + run) vs optimised loss."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    groups: dict[tuple[str, str], list[tuple[float, float]]] = {}
    for f in files:
        for r in f.results:
            groups.setdefault((r.model, r.solver), []).append((r.time, max(r.value, 1e-30)))
    for (model, solver), pts in sorted(groups.items()):
        xs, ys = zip(*pts, strict=True)
        ax.scatter(xs, ys, s=24, label=f"{model} / {solver}")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("fit time per file, compile + run (s)")
    ax.set_ylabel("optimised loss")
    ax.set_title("speed against error")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=120)
    plt.close(fig)


REPORT_PAGE = "report.md"
SPEED_PLOT = "speed_vs_error.png"


def lobes_name(index: int, path: Path) -> str:
    """The lobe plot's file name of the `index`-th samples file `path` (its stem with every
    character outside `A-Za-z0-9_.-` as `_`)."""
    return f"lobes_{index:02d}_{re.sub(r'[^A-Za-z0-9_.-]', '_', Path(path).stem)}.png"


def report_files(paths: list[Path]) -> list[str]:
    """Every file name `write_report` may write for the samples files `paths`, in order."""
    return [REPORT_PAGE, SPEED_PLOT, *(lobes_name(i, p) for i, p in enumerate(paths))]


def write_report(files: list[FileFits], directory) -> Path:
    """Write the report into `directory` (created if needed); returns the Markdown path."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    parts = ["# Fit report", "", results_table(files), ""]
    if any(f.results for f in files):
        plot_speed_vs_error(files, directory / SPEED_PLOT)
        parts += ["## Speed against error", "", f"![speed against error]({SPEED_PLOT})", ""]
    for i, f in enumerate(files):
        if not f.results:
            continue
        image = lobes_name(i, f.path)
        best = {}
        for r in f.results:  # one curve per model: its lowest-loss solver
            if r.model not in best or r.value < best[r.model].value:
                best[r.model] = r
        plot_incidence_plane(f.samples, directory / image,
                             models={m: r.brdf() for m, r in best.items()})
        parts += [f"## {escape(f.path.name)}", "", f"![fitted lobes]({image})", ""]
        if f.selection is not None:
            s = f.selection
            parts += [f"Selected model: **{escape(s.best.model)}** (simplest within "
                      f"{100 * s.tolerance:g} % of the best {s.loss} loss)", "",
                      "| model | parameters | loss | time s | AIC | BIC |",
                      "| --- | --- | --- | --- | --- | --- |"]
            parts += [f"| {r.model} | {r.num_params} | {r.loss:.4g} | {r.time:.2f} | "
                      f"{r.aic:.1f} | {r.bic:.1f} |" for r in s.rows]
            parts.append("")
    path = directory / REPORT_PAGE
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(parts))
    return path
