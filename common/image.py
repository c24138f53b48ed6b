"""The PNG preview of a linear image (EXR files are `common.exr`'s), and the sRGB transfer
function both ways (`srgb_decode` reads 8-bit images back as linear values).

`clip(2^exposure · x, 0, 1)` through the sRGB transfer function (IEC 61966-2-1), 8 bits per
channel, written with Pillow, all-or-nothing (`common.atomic.atomic_path`); a non-finite
value raises `common.exr.NonFiniteError` and nothing is written.
"""

from __future__ import annotations

import os

import numpy as np
from PIL import Image

from common.atomic import atomic_path
from common.exr import FILE_MODE, checked_image


def srgb_encode(linear) -> np.ndarray:
    """The sRGB transfer function of linear values in [0, 1]."""
    x = np.clip(np.asarray(linear, np.float64), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1.0 / 2.4) - 0.055)


def srgb_decode(encoded) -> np.ndarray:
    """The inverse of `srgb_encode`: linear values of sRGB-encoded ones in [0, 1]."""
    v = np.clip(np.asarray(encoded, np.float64), 0.0, 1.0)
    return np.where(v <= 0.04045, v / 12.92, ((v + 0.055) / 1.055) ** 2.4)


def preview(image, exposure: float = 0.0) -> np.ndarray:
    """The 8-bit sRGB preview `(H, W, 3)` uint8 of a linear image at `exposure` stops."""
    rgb = checked_image("image", image, 3)
    return np.round(srgb_encode(rgb * 2.0**exposure) * 255.0).astype(np.uint8)


def write_png(path: str | os.PathLike, image, exposure: float = 0.0) -> None:
    """Write the sRGB preview of a linear image (module docstring)."""
    pixels = preview(image, exposure)
    with atomic_path(path) as tmp:
        Image.fromarray(pixels).save(tmp, format="PNG")
        os.chmod(tmp, FILE_MODE)
