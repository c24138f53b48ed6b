"""The comparison report: one self-contained HTML page (images inlined as PNG data URIs).

Per scene:

- which pixels the figures cover: the emitters in view are left out of every one (their
  count, and each light's), so that a light the camera sees cannot hide an error;
- the **selection**: per material, the chosen model and whether the choice is decided, and
  for every candidate tried its paired error `E` against the truth (image and region, with
  the confidence interval), the samples per pixel it took and the pairing's variance gain;
  with `--fit-weighting scene`, the uniform fits' selection beside it;
- **speed against error** per material: each candidate's measured shading cost (median of
  interleaved rounds, with its spread) against its error with its interval (the Pareto
  front: no other candidate is both cheaper and more accurate), and the BRDF time per path
  vertex of the truth and the selected mix;
- **local against global**: per material region, each local mode's verdict, next to the
  share of the region's light it misses, its error `E` against `path` and its FLIP against
  the reference;
- the **scene-weighted BRDF losses** of each candidate (where the scene's paths meet it);
- the image grid (the Mitsuba reference; every mode × model set with its FLIP map) and the
  table of metrics against the reference, with the compile count and seconds per mode.
"""

from __future__ import annotations

import base64
import html
import io
import math

import numpy as np

from common.atomic import atomic_path
from common.image import preview
from renderer.statistics.metrics import flip_map


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _png(array: np.ndarray, cmap: str | None = None) -> str:
    plt = _pyplot()
    buf = io.BytesIO()
    if cmap:
        plt.imsave(buf, array, cmap=cmap, vmin=0.0, vmax=1.0, format="png")
    else:
        plt.imsave(buf, preview(array), format="png")
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode()


def _figure_png(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    _pyplot().close(fig)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode()


def _fmt(v) -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        return f"{v:.4g}" if math.isfinite(v) else str(v)
    return html.escape(str(v))


def _interval(e: dict | None) -> str:
    if not e:
        return "–"
    return f"{_fmt(e['value'])} [{_fmt(e['lower'])}, {_fmt(e['upper'])}]"


def _region(e: dict | None) -> str:
    """A candidate's error on its material's own pixels; a material with none (out of view,
    or hidden) is judged by the image alone, and the cell says so."""
    return _interval(e) if e else "not in view: judged by its effect on the image"


def pareto_front(points: list[tuple[float, float]]) -> list[int]:
    """Indices of the points `(cost, error)` that no other point beats in both."""
    return [i for i, (c, e) in enumerate(points)
            if not any((c2 <= c and e2 <= e) and (c2 < c or e2 < e) for c2, e2 in points)]


def _pareto_plots(scene: dict) -> str:
    materials = scene.get("selection", {}).get("materials", {})
    costs = scene.get("cost", {})
    if not materials:
        return ""
    plt = _pyplot()
    n = len(materials)
    fig, axes = plt.subplots(1, n, figsize=(3.2 * n, 3.0), squeeze=False)
    for ax, (material, choice) in zip(axes[0], materials.items(), strict=True):
        points, labels = [], []
        for c in choice["candidates"]:
            e = c["region"] or c["image"]
            cost = (costs.get("models") or {}).get(c["model"])
            if cost is None or cost["ns"] is None or e["value"] is None:
                continue
            x = cost["ns"]
            ax.errorbar(x, e["value"], xerr=[[cost["spread_ns"] / 2], [cost["spread_ns"] / 2]],
                        yerr=[[e["value"] - e["lower"]], [e["upper"] - e["value"]]],
                        fmt="o", ms=4)
            ax.annotate(c["model"], (x, e["value"]), fontsize=7)
            points.append((x, e["value"]))
            labels.append(c["model"])
        front = sorted((points[i] for i in pareto_front(points)), key=lambda p: p[0])
        if front:
            ax.plot(*zip(*front, strict=True), "k--", lw=0.8)
        truth = ((costs.get("truth") or {}).get(material) or {}).get("ns")
        if truth is not None:
            ax.axvline(truth, color="grey", lw=0.8, ls=":")
            ax.annotate("truth", (truth, 0), fontsize=7, color="grey")
        ax.axhline(scene["selection"]["tolerance"], color="red", lw=0.8)
        ax.set_title(material.rsplit("/", 1)[-1], fontsize=9)
        ax.set_xlabel("shading cost (ns / sample; bar: spread)", fontsize=8)
        ax.set_ylabel(f"error E ({scene['selection']['error']}) against the truth", fontsize=8)
        ax.grid(True, alpha=0.3)
    fig.tight_layout()
    return f"<img src='{_figure_png(fig)}'>"


def _table(title: str, headers: list[str], rows: list[list[str]]) -> str:
    """An `<h3>` title and a table of already formatted cells."""
    head = "".join(f"<th>{h}</th>" for h in headers)
    body = "".join("<tr>" + "".join(rows_cells) + "</tr>" for rows_cells in rows)
    return f"<h3>{html.escape(title)}</h3><table><tr>{head}</tr>{body}</table>"


def _selection_html(sel: dict, title: str) -> str:
    rows = []
    for material, c in sel["materials"].items():
        tried = c["candidates"] or [None]
        for k, cand in enumerate(tried):
            head = [f"<td rowspan={len(tried)}>{v}</td>" for v in
                    (_fmt(material), f"<b>{_fmt(c['model'])}</b>", _fmt(c["status"]))] if k == 0 else []
            body = (["<td colspan=6>no candidate</td>"] if cand is None else
                    [f"<td>{v}</td>" for v in (_fmt(cand["model"]), _fmt(cand["decision"]),
                                               _interval(cand["image"]), _region(cand["region"]),
                                               _fmt(cand["spp"]), _fmt(cand["pair_gain"]))])
            rows.append(head + body)
    return _table(f"{title} ({sel['mode']}, tolerance {_fmt(sel['tolerance'])} on E weighted "
                  f"by {_fmt(sel['error'])}, confidence {_fmt(sel['confidence'])})",
                  ["material", "selected", "status", "candidate", "decision",
                   "E image [bounds]", "E region [bounds]", "spp",
                   "pairing gain (variance of independent / paired)"], rows)


def _local_global_html(lvg: dict, error: str) -> str:
    rows = [[f"<td>{_fmt(mode)}</td>", f"<td>{_fmt(name)}</td>", f"<td>{_fmt(v['pixels'])}</td>",
             f"<td><b>{_fmt(v['verdict'])}</b></td>", f"<td>{_interval(v['missed'])}</td>",
             f"<td>{_interval(v['error'])}</td>", f"<td>{_fmt(v['flip'])}</td>",
             f"<td>{_fmt(v['spp'])}</td>"]
            for mode, lg in lvg.items()
            for name, v in [("whole image (no emitters)", lg["image"]), *lg["regions"].items()]]
    return _table(f"Local against global illumination (truth materials; each local mode "
                  f"against path, E weighted by {error})",
                  ["mode", "region", "pixels", "verdict", "light missed 1 − Σlocal/Σpath "
                   "[bounds]", "E [bounds]", "FLIP vs reference", "spp"],
                  rows) if lvg else ""


def _image_flip(metrics: dict):
    """The FLIP of the image without its emitters in view."""
    return metrics["regions"]["image"]["flip"]


def _regions_html(regions: dict | None) -> str:
    if not regions:
        return ""
    lights = "; ".join(f"{_fmt(n)}: {c}" for n, c in regions["lights"].items()) or "none"
    return (f"<p>Pixels that see an emitter: {regions['emitters']} (lights in view: {lights}),"
            " left out of every figure: each light is its own region, never a material's.</p>")


def _scene_pairs_html(pairs: dict) -> str:
    rows = []
    for material, p in pairs.items():
        span = len(p["losses"])
        for k, (model, losses) in enumerate(p["losses"].items()):
            head = [f"<td rowspan={span}>{_fmt(v)}</td>"
                    for v in (material, p["share"], p["visits"])] if k == 0 else []
            rows.append(head + [f"<td>{_fmt(model)}</td>", f"<td>{_fmt(losses.get('log'))}</td>",
                                f"<td>{_fmt(losses.get('rel'))}</td>"])
    return _table("BRDF error where the scene meets each material (scene-weighted losses)",
                  ["material", "share of light", "share of vertices", "model", "log", "rel"],
                  rows) if pairs else ""


def _renders_html(scene: dict, memory) -> str:
    parts = []
    if memory is not None and memory.reference_image is not None:
        ref = memory.reference_image
        cells = [f"<figure><img src='{_png(ref)}'><figcaption>reference (Mitsuba path, "
                 f"{scene['reference']['spp']} spp)</figcaption></figure>"]
        for (mode, model_set), image in memory.images.items():
            cells.append(
                f"<figure><img src='{_png(image)}'><img src='{_png(flip_map(image, ref), 'magma')}'>"
                f"<figcaption>{html.escape(mode)} / {html.escape(model_set)} (image, FLIP)"
                f"</figcaption></figure>")
        parts.append("<div class='grid'>" + "".join(cells) + "</div>")
    head = ("<tr><th>mode</th><th>model set</th><th colspan=4>against the reference, "
            "emitters left out</th><th></th><th></th></tr>"
            "<tr><th></th><th></th><th>rel MSE</th><th>SMAPE</th><th>PSNR dB</th>"
            "<th>FLIP</th><th>E vs truth (truth sets: vs reference) [bounds]</th><th>render s</th>"
            "</tr>")
    rows = []
    for it in scene.get("renders", []):
        m = ((it["metrics"] or {}).get("regions") or {}).get("image", {})
        err = (it["error"] or {}).get("image") or it["reference_error"]
        rows.append(f"<tr><td>{_fmt(it['mode'])}</td><td>{_fmt(it['model_set'])}</td>"
                    + "".join(f"<td>{_fmt(m.get(k))}</td>" for k in
                              ("rel_mse", "smape", "psnr", "flip"))
                    + f"<td>{_interval(err)}</td><td>{_fmt(it['render_s'])}</td></tr>"
                    + (f"<tr><td colspan=8 class='err'>{_fmt(it['error_message'])}</td></tr>"
                       if it["error_message"] else ""))
    parts.append(f"<table>{head}{''.join(rows)}</table>")
    compiles = scene.get("compiles", {})
    if compiles:
        parts.append("<p>Kernels per mode: " + "; ".join(
            f"{_fmt(mode)}: {c['compiles']} compile(s), {_fmt(c['compile_s'])} s, "
            f"{c['renders']} renders in {_fmt(c['render_s'])} s" for mode, c in compiles.items())
            + ".</p>")
    return "".join(parts)


def _scene_html(scene: dict, memory) -> str:
    parts = [f"<h2>{html.escape(scene['scene'])}</h2>"]
    if scene.get("summary"):
        parts.append(f"<p>{html.escape(scene['summary'])}</p>")
    for error in scene.get("errors", []):
        parts.append(f"<p class='err'>failed: {html.escape(error)}</p>")
    for name, why in scene.get("skipped", {}).items():
        parts.append(f"<p>not fitted: {_fmt(name)}: {_fmt(why)}</p>")
    parts.append(_regions_html(scene.get("regions")))
    sel = scene.get("selection") or {}
    if sel.get("materials"):
        parts.append(_selection_html(sel, "Model selection"))
        cost = scene.get("cost", {})
        if "mix_selected_ns" in cost:
            parts.append(f"<p>BRDF time per path vertex: {_fmt(cost['mix_selected_ns'])} ns "
                         f"with the selected mix against {_fmt(cost['mix_truth_ns'])} ns with "
                         "the ground truths (each model's measured shading cost, weighted by "
                         "its materials' share of path vertices).</p>")
        mix = sel.get("mix")
        if mix:
            parts.append(f"<p>Selected mix against the truth: E {_interval(mix['error']['image'])};"
                         f" FLIP against the reference {_fmt(_image_flip(mix['metrics']))} "
                         f"(truth: {_fmt(_image_flip(mix['truth_metrics']))}).</p>")
        parts.append(_pareto_plots(scene))
    if scene.get("uniform_selection"):
        parts.append(_selection_html(scene["uniform_selection"], "Selection with uniform fits"))
    parts.append(_local_global_html(scene.get("local_vs_global", {}),
                                    (sel or {}).get("error", "pixel")))
    parts.append(_scene_pairs_html(scene.get("scene_pairs", {})))
    parts.append(_renders_html(scene, memory))
    return "\n".join(parts)


STYLE = """body{font-family:sans-serif;margin:2em;max-width:1400px}
.grid{display:flex;flex-wrap:wrap;gap:8px}figure{margin:0}figure img{width:160px;
image-rendering:pixelated}figcaption{font-size:11px;max-width:320px}table{border-collapse:
collapse;font-size:12px;margin:1em 0}td,th{border:1px solid #ccc;padding:2px 6px}
.err{color:#b00}"""


def write_html_report(results: dict, memory: list, path) -> None:
    """Write the report of `compare_scenes`' JSON `results`, with the in-memory images of
    each scene's `SceneResult` in `memory` (same order; None where a scene has none)."""
    body = "\n".join(_scene_html(s, m) for s, m in zip(results["scenes"], memory, strict=True))
    page = (f"<!doctype html><html><head><meta charset='utf-8'><title>BRDF workbench: model "
            f"selection</title><style>{STYLE}</style></head><body><h1>Which model each material"
            f" needs, and local against global illumination</h1>{body}</body></html>")
    with atomic_path(path) as tmp:
        tmp.write_text(page)
