"""RGB images as OpenEXR files (float32, ZIP compression), through the OpenEXR package."""

from __future__ import annotations

import os

import numpy as np
import OpenEXR


def write_exr(path: str | os.PathLike, rgb: np.ndarray, attributes: dict | None = None) -> None:
    """Write an `(H, W, 3)` linear RGB image as float32; `attributes` (str -> str) go into the
    header."""
    rgb = np.ascontiguousarray(rgb, dtype=np.float32)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"{path}: expected an (H, W, 3) image, got shape {rgb.shape}")
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    header.update({str(k): str(v) for k, v in (attributes or {}).items()})
    with OpenEXR.File(header, {"RGB": rgb}) as f:
        f.write(str(path))


def read_exr(path: str | os.PathLike) -> tuple[np.ndarray, dict]:
    """`(rgb (H, W, 3) float32, header)` of an RGB OpenEXR file."""
    with OpenEXR.File(str(path)) as f:
        channels = f.channels()
        if "RGB" not in channels:
            raise ValueError(f"{path}: no RGB channels (has {', '.join(channels)})")
        return np.array(channels["RGB"].pixels, dtype=np.float32), dict(f.header())
