"""Image error metrics against a reference, for whole images and per material region.

Images are linear RGB `(H, W, 3)` float arrays (radiance). With `x` the test image, `r` the
reference and means over pixels and channels:

| metric | formula | notes |
| --- | --- | --- |
| `rel_mse` | `mean((x - r)² / (r² + ε))`, `ε = 1e-2 · Y²` | relative MSE as in Rousselle et al. 2011 and Mitsuba's tests; robust in dark pixels |
| `smape` | `mean(2 |x - r| / (|x| + |r| + ε))`, `ε = 1e-4 · Y` | symmetric mean absolute percentage error, in [0, 2] |
| `psnr` | `10 log10(peak² / mean((x - r)²))`, `peak = max(r)` | decibels, on linear values |
| `flip` | mean of the HDR-FLIP error map (Andersson et al. 2021, `flip-evaluator`) | perceptual, in [0, 1]; per region: the map's mean over the region's pixels |

**Any brightness.** `Y` is the reference's mean luminance (Rec. 709 weights), so the
epsilons scale with the image: a scene under a dim light (pixel values of 1e-5) scores as
the same scene under a bright one, and every metric of `x / s` against `r / s` equals that
of `x` against `r`. HDR-FLIP's exposure range is computed from the reference by FLIP
itself (its `startExposure`, `stopExposure`), which makes it scale-invariant too. An
all-black reference has `Y = 0`; the epsilons then fall back to `1e-2` and `1e-4` of 1.

A region is a boolean mask `(H, W)` (e.g. the pixels whose primary hit has material `k`).
"""

from __future__ import annotations

import numpy as np

from common.colour import LUMINANCE

REL_MSE_EPS = 1e-2
SMAPE_EPS = 1e-4
"""Rec. 709 luminance weights of linear RGB."""
METRICS = ("rel_mse", "smape", "psnr", "flip")


def _check(test, reference):
    test = np.asarray(test, dtype=np.float64)
    reference = np.asarray(reference, dtype=np.float64)
    if test.shape != reference.shape:
        raise ValueError(f"image shapes differ: {test.shape} against reference {reference.shape}")
    for name, img in (("test", test), ("reference", reference)):
        if not np.isfinite(img).all():
            bad = np.argwhere(~np.isfinite(img))[0]
            raise ValueError(f"{name} image has a non-finite value at pixel {tuple(bad[:2])}")
    return test, reference


def _mean(values, mask):
    if mask is None:
        return float(np.mean(values))
    if not mask.any():
        return float("nan")
    return float(np.mean(values[mask]))


def brightness(reference) -> float:
    """`Y`, the reference's mean luminance (1 for an all-black reference)."""
    y = float(np.mean(np.asarray(reference, np.float64) @ LUMINANCE))
    return y if y > 0 else 1.0


def rel_mse(test, reference, mask=None, *, epsilon: float | None = None) -> float:
    """Relative MSE (module docstring); `epsilon` replaces `ε = 1e-2 · Y²` by an absolute
    value (for criteria calibrated on images of known brightness)."""
    x, r = _check(test, reference)
    eps = REL_MSE_EPS * brightness(r) ** 2 if epsilon is None else epsilon
    return _mean((x - r) ** 2 / (r**2 + eps), mask)


def smape(test, reference, mask=None) -> float:
    """Symmetric mean absolute percentage error (module docstring)."""
    x, r = _check(test, reference)
    eps = SMAPE_EPS * brightness(r)
    return _mean(2.0 * np.abs(x - r) / (np.abs(x) + np.abs(r) + eps), mask)


def psnr(test, reference, mask=None) -> float:
    """Peak signal-to-noise ratio in dB (module docstring)."""
    x, r = _check(test, reference)
    mse = _mean((x - r) ** 2, mask)
    peak = float(np.max(r if mask is None else r[mask])) if (mask is None or mask.any()) else 0.0
    if mse == 0.0:
        return float("inf")
    return float(10.0 * np.log10(max(peak, 1e-30) ** 2 / mse))


def flip_map(test, reference) -> np.ndarray:
    """The HDR-FLIP error map `(H, W)` in [0, 1]."""
    import flip_evaluator as flip

    x, r = _check(test, reference)
    error_map, _, _ = flip.evaluate(r.astype(np.float32), x.astype(np.float32), "HDR",
                                    applyMagma=False)
    return np.asarray(error_map, dtype=np.float64).reshape(r.shape[:2])


def all_metrics(test, reference, regions: dict[str, np.ndarray] | None = None) -> dict:
    """Every metric for the whole image, and under `"regions"` for each named mask."""
    fmap = flip_map(test, reference)
    out = {"rel_mse": rel_mse(test, reference), "smape": smape(test, reference),
           "psnr": psnr(test, reference), "flip": float(np.mean(fmap))}
    if regions:
        out["regions"] = {
            name: {"rel_mse": rel_mse(test, reference, m), "smape": smape(test, reference, m),
                   "psnr": psnr(test, reference, m), "flip": _mean(fmap, m),
                   "pixels": int(m.sum())}
            for name, m in regions.items()
        }
    return out
