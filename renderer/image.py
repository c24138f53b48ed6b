"""Image files: OpenEXR (linear RGB float32 with optional AOVs) and a PNG preview.

**OpenEXR** (through the `OpenEXR` package, ZIP compression, scanlines). Channels:

| AOV | channels | meaning |
| --- | --- | --- |
| (image) | `R`, `G`, `B` | linear RGB radiance, W·sr⁻¹·m⁻² |
| `depth` | `Z` | distance along the camera's view axis, metres (0: nothing hit) |
| `normal` | `normal.X`, `normal.Y`, `normal.Z` | shading normal, world frame |
| `albedo` | `albedo.R`, `albedo.G`, `albedo.B` | reflectance |

String `attributes` go into the header (e.g. the scene, mode and spp).

**PNG preview**: `clip(2^exposure · x, 0, 1)` through the sRGB transfer function
(IEC 61966-2-1), 8 bits per channel, written with Pillow.

Both writers are all-or-nothing (`fitting.atomic.atomic_path`: a temporary file renamed on
success) and refuse non-finite values: `NonFiniteError` names the array, how many values are
not finite and the first pixel, and nothing is written.
"""

from __future__ import annotations

import os
from collections.abc import Mapping

import numpy as np
import OpenEXR
from PIL import Image

from fitting.atomic import atomic_path

AOV_SHAPES = {"depth": 2, "normal": 3, "albedo": 3}
FILE_MODE = 0o644
"""Permissions of written images (the temporary file of `atomic_path` is private)."""


class NonFiniteError(ValueError):
    """An image to be written holds NaN or infinite values."""


def check_finite(name: str, array: np.ndarray) -> None:
    """Raise `NonFiniteError` if `array` (an image `(H, W, ...)`) has a non-finite value."""
    bad = ~np.isfinite(array)
    if bad.any():
        first = tuple(int(i) for i in np.argwhere(bad)[0][:2])
        raise NonFiniteError(
            f"{name}: {int(bad.sum())} non-finite values (first at pixel row, column {first}); "
            "nothing written"
        )


def _image(name: str, array, channels: int) -> np.ndarray:
    a = np.ascontiguousarray(array, dtype=np.float32)
    expected = 2 if channels == 2 else 3
    if a.ndim != expected or (channels == 3 and a.shape[2] != 3):
        shape = "(H, W)" if channels == 2 else "(H, W, 3)"
        raise ValueError(f"{name}: expected an {shape} array, got shape {a.shape}")
    check_finite(name, a)
    return a


def exr_channels(image, aovs: Mapping[str, np.ndarray] | None = None) -> dict:
    """The `OpenEXR.File` channel dictionary of an image and its AOVs (module docstring)."""
    rgb = _image("image", image, 3)
    channels = {"RGB": rgb}
    for name, array in (aovs or {}).items():
        if name not in AOV_SHAPES:
            raise ValueError(f"unknown AOV {name!r}; known: {', '.join(AOV_SHAPES)}")
        a = _image(name, array, AOV_SHAPES[name])
        if a.shape[:2] != rgb.shape[:2]:
            raise ValueError(f"{name}: size {a.shape[:2]} differs from the image's {rgb.shape[:2]}")
        if name == "depth":
            channels["Z"] = a
        elif name == "normal":
            for i, axis in enumerate("XYZ"):
                channels[f"normal.{axis}"] = np.ascontiguousarray(a[..., i])
        else:
            channels[name] = a
    return channels


def write_exr(path: str | os.PathLike, image, aovs: Mapping[str, np.ndarray] | None = None,
              attributes: Mapping[str, str] | None = None) -> None:
    """Write `image (H, W, 3)` and the `aovs` (`depth`, `normal`, `albedo`) to `path`."""
    channels = exr_channels(image, aovs)
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    header.update({str(k): str(v) for k, v in (attributes or {}).items()})
    with atomic_path(path) as tmp, OpenEXR.File(header, channels) as f:
        f.write(str(tmp))
        os.chmod(tmp, FILE_MODE)


def read_exr(path: str | os.PathLike) -> tuple[np.ndarray, dict]:
    """`(image (H, W, 3), aovs)` of a file written by `write_exr`."""
    with OpenEXR.File(str(path), separate_channels=True) as f:
        ch = {name: np.asarray(c.pixels, np.float32) for name, c in f.channels().items()}
    missing = [c for c in "RGB" if c not in ch]
    if missing:
        raise ValueError(f"{path}: no {', '.join(missing)} channel (has {', '.join(ch)})")
    image = np.stack([ch[c] for c in "RGB"], axis=-1)
    aovs = {}
    if "Z" in ch:
        aovs["depth"] = ch["Z"]
    if all(f"normal.{a}" in ch for a in "XYZ"):
        aovs["normal"] = np.stack([ch[f"normal.{a}"] for a in "XYZ"], axis=-1)
    if all(f"albedo.{c}" in ch for c in "RGB"):
        aovs["albedo"] = np.stack([ch[f"albedo.{c}"] for c in "RGB"], axis=-1)
    return image, aovs


def srgb_encode(linear) -> np.ndarray:
    """The sRGB transfer function of linear values in [0, 1]."""
    x = np.clip(np.asarray(linear, np.float64), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1.0 / 2.4) - 0.055)


def preview(image, exposure: float = 0.0) -> np.ndarray:
    """The 8-bit sRGB preview `(H, W, 3)` uint8 of a linear image at `exposure` stops."""
    rgb = _image("image", image, 3)
    return np.round(srgb_encode(rgb * 2.0**exposure) * 255.0).astype(np.uint8)


def write_png(path: str | os.PathLike, image, exposure: float = 0.0) -> None:
    """Write the sRGB preview of a linear image (module docstring)."""
    pixels = preview(image, exposure)
    with atomic_path(path) as tmp:
        Image.fromarray(pixels).save(tmp, format="PNG")
        os.chmod(tmp, FILE_MODE)
