"""Text summaries of a `Samples` set: the one-line report of a measurement, and `describe`.

Angles in degrees; `ρ_hh = (1/π) Σ weight · f · cos θi · cos θo` is the bihemispherical
reflectance that the samples estimate (1 for a white Lambertian surface).
"""

from __future__ import annotations

import json

import numpy as np

from .samples import Samples

FOUR_PI2 = (2.0 * np.pi) ** 2


def bihemispherical_reflectance(samples: Samples) -> np.ndarray:
    """RGB `(1/π) ∫∫ f cos θi cos θo dωi dωo`, estimated with the samples' weights."""
    cos = samples.wi[:, 2] * samples.wo[:, 2] * samples.weight
    return (cos[:, None] * samples.value).sum(axis=0) / np.pi


def _dropped(meta: dict) -> tuple[int, str]:
    dropped = {k: v for k, v in (meta.get("dropped") or {}).items() if v}
    detail = ", ".join(f"{k} {v}" for k, v in dropped.items())
    return sum(dropped.values()), f" ({detail})" if detail else ""


def one_line(samples: Samples, seconds: float, written: list) -> str:
    """`kept N samples, dropped M (...), value in [a, b], T s -> FILE (+K images)`."""
    total, detail = _dropped(samples.meta)
    extra = f" (+{len(written) - 1} images)" if len(written) > 1 else ""
    return (
        f"kept {len(samples)} samples, dropped {total}{detail}, value in "
        f"[{samples.value.min():.4g}, {samples.value.max():.4g}] 1/sr, {seconds:.2f} s "
        f"-> {written[0]}{extra}"
    )


def describe(samples: Samples) -> str:
    """The metadata (JSON) and statistics of `samples`, as printed by `brdf-fit inspect`."""
    theta_i = np.degrees(np.arccos(np.clip(samples.wi[:, 2], -1, 1)))
    theta_o = np.degrees(np.arccos(np.clip(samples.wo[:, 2], -1, 1)))
    total, detail = _dropped(samples.meta)
    weight_sum = samples.weight.sum()
    rows = [
        ("samples", f"{len(samples)} (dropped {total}{detail})"),
        ("theta_i", f"[{theta_i.min():.2f}, {theta_i.max():.2f}] deg"),
        ("theta_o", f"[{theta_o.min():.2f}, {theta_o.max():.2f}] deg"),
        ("weight sum", f"{weight_sum:.6g} sr^2 = {weight_sum / FOUR_PI2:.4f} (2pi)^2"),
    ]
    for name, reduce in (("value min", np.min), ("value mean", np.mean), ("value max", np.max)):
        rows.append((name, " ".join(f"{v:.6g}" for v in reduce(samples.value, axis=0)) + " 1/sr"))
    rows.append(("rho_hh", " ".join(f"{v:.6g}" for v in bihemispherical_reflectance(samples))))
    width = max(len(name) for name, _ in rows)
    stats = "\n".join(f"  {name:<{width}}  {text}" for name, text in rows)
    return f"metadata:\n{json.dumps(samples.meta, indent=2)}\nstatistics:\n{stats}"
