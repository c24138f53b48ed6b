"""Targets and masks of an image fit: what the fit compares against, and where.

**Targets** (`Target`: linear RGB radiance `(H, W, 3)`, W·sr⁻¹·m⁻², and which pixels
measure something):

- OpenEXR (`.exr`): linear radiance as it is (`common.exr.read_exr`). A pixel with a
  negative channel measures no radiance: it is left out of the fit (`valid`).
- PNG and JPEG (`.png`, `.jpg`, `.jpeg`): sRGB at the file's own bit depth (8 or 16 bits,
  grey or colour; read by `renderer.textures.images.read_texture`, which refuses an image
  whose decoded size exceeds the memory limit before decoding it), decoded by the sRGB
  transfer function (`common.image.srgb_decode`) and divided by `2^exposure`, the inverse
  of the previews `brdf-scene render` writes at `--exposure`. A pixel with a channel at full
  scale (255, 65535) was clipped and says only "at least this bright": it is left out of
  the fit (`valid`). An exposure that takes the values outside float32's range is refused.

**Signal** (`check_signal`): a fit needs some pixel inside the mask that is valid and
brighter than black; a target without one (all negative, all black, all clipped, or masked
out) is refused with what its pixels are, since any "fit" to it would be meaningless.
- Mitsuba's render of the scene with its ground truths (`mitsuba_target`): a different
  renderer, with its own noise (`renderer.reference.scene.render_reference`; mode `direct`
  maps to Mitsuba's `direct`, which always traces shadows, `path` to `path` at the same
  `max_depth`).

**Size.** A target must have the camera's aspect: USD's film is conformed to the image
(`renderer.trace.camera`), so a target of another aspect would be compared with a render
of a different field of view; `check_target` says so, and names a requested size the
target does not have.

**Masks** (weights `(H, W)` in `[0, 1]`, 0 leaves a pixel out):

- `read_mask(path)`: an image (PNG, JPEG or EXR) of the target's size; a pixel is in where
  its brightest channel exceeds half of full scale (0.5).
- `material_mask(scene, materials)`: the pixels where more than half of the camera samples
  first hit a triangle of one of the named materials.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence
from pathlib import Path

import jax
import numpy as np

from common import memory
from common.exr import read_exr
from common.image import srgb_decode
from renderer import trace
from renderer.inverse.problem import find_material
from renderer.scene import Camera, Scene
from renderer.textures.images import (
    TextureFileError,
    decode_bytes,
    image_header,
    read_texture,
)
from renderer.trace.camera import generate_rays

SRGB_SUFFIXES = (".png", ".jpg", ".jpeg")
_TINY = float(np.finfo(np.float32).tiny)
TARGET_SUFFIXES = (".exr", *SRGB_SUFFIXES)


@dataclasses.dataclass(frozen=True)
class Target:
    """A fit's target: `image (H, W, 3)` float32 linear radiance, `valid (H, W)` bool (the
    pixels that measure something), and `source` (where it came from, for reports)."""

    image: np.ndarray
    valid: np.ndarray
    source: str

    @property
    def width(self) -> int:
        return int(self.image.shape[1])

    @property
    def height(self) -> int:
        return int(self.image.shape[0])


def _read_rgb(path: Path, role: str) -> np.ndarray:
    """`(H, W, 3)` float32 values of an image file as stored (PNG, JPEG: in [0, 1] of full
    scale at the file's bit depth; grey as three equal channels; alpha dropped); `role`:
    target or mask, for the messages."""
    return read_texture(path, "raw", role=f"{role} image").texels[..., :3]


def _image_file(path: str | os.PathLike, role: str) -> tuple[Path, str]:
    """`(path, lower-case suffix)` of an existing image file of a known format;
    `FileNotFoundError` or `ValueError` naming the file and its `role` (target, mask). An
    OpenEXR file whose decoded size exceeds the memory limit is refused from its header
    (`common.memory.MemoryLimitError`; PNG and JPEG files are, by `read_texture`)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{role} image {path} does not exist")
    suffix = path.suffix.lower()
    if suffix not in TARGET_SUFFIXES:
        raise ValueError(f"{path}: {role} images are {', '.join(TARGET_SUFFIXES)} files")
    if suffix == ".exr":
        try:
            width, height, channels = image_header(str(path))
        except TextureFileError as exc:
            raise ValueError(f"{path}: cannot read the {role} image ({exc})") from None
        memory.check(decode_bytes(width, height, channels),
                     f"the {role} image {path} ({width}×{height} pixels, {channels} channels)")
    return path, suffix


def read_target(path: str | os.PathLike, *, exposure: float = 0.0) -> Target:
    """The target in the image file `path` (module docstring); `exposure` in stops applies
    to PNG and JPEG files. `FileNotFoundError`, or `ValueError` naming the file for an
    unknown format, an unreadable file or a non-finite pixel."""
    path, suffix = _image_file(path, "target")
    try:
        if suffix == ".exr":
            image = read_exr(path).rgb
            valid = np.all(image >= 0, axis=-1)
        else:
            pixels = _read_rgb(path, "target")
            with np.errstate(all="ignore"):  # refused below, naming the exposure
                image = srgb_decode(pixels) / np.exp2(np.float64(exposure))
            valid = np.all(pixels < 1.0, axis=-1)
    except (OSError, KeyError, TextureFileError) as exc:
        raise ValueError(f"{path}: cannot read the target image ({exc})") from None
    if suffix != ".exr" and not np.all(np.abs(image) <= np.finfo(np.float32).max):
        raise ValueError(f"{path}: exposure {exposure:g} stops takes the target's values "
                         "past float32's range")
    if suffix != ".exr" and np.any(pixels > 0) and not np.any(image >= _TINY):
        raise ValueError(f"{path}: exposure {exposure:g} stops takes every value of the "
                         "target below float32's range")
    image = np.asarray(image, np.float32)
    bad = ~np.isfinite(image)
    if bad.any():
        row, col = (int(i) for i in np.argwhere(bad)[0][:2])
        raise ValueError(f"{path}: {int(bad.sum())} non-finite values in the target (first "
                         f"at row {row}, column {col})")
    return Target(image, valid, str(path))


def check_signal(target: Target, weight) -> None:
    """`ValueError` naming the target when no pixel of positive `weight` (the mask) is valid
    and brighter than black (module docstring), with what its pixels are."""
    inside = np.asarray(weight) > 0
    bright = np.any(target.image > 0, axis=-1)
    if np.any(inside & target.valid & bright):
        return
    n = int(inside.sum())
    raise ValueError(
        f"{target.source}: the target carries no usable signal: of the {n} pixels inside the "
        f"mask, {int((inside & ~target.valid).sum())} are not valid (clipped, or negative "
        f"radiance) and {int((inside & target.valid & ~bright).sum())} are black; a fit to "
        "it would be meaningless")


def camera_aspect(camera: Camera) -> float:
    """The aspect `width / height` of the camera's film (its aperture)."""
    aperture = np.asarray(camera.aperture, np.float64)
    return float(aperture[0] / aperture[1])


def check_target(target: Target, camera: Camera, *, width: int | None = None,
                 height: int | None = None) -> None:
    """`ValueError` when the target's size differs from a requested `width`, `height`, or
    its aspect from the camera's by more than a pixel (module docstring)."""
    w, h = target.width, target.height
    if (width is not None and width != w) or (height is not None and height != h):
        raise ValueError(f"{target.source}: the target is {w}×{h} pixels, not the "
                         f"{width or w}×{height or h} asked for")
    aspect = camera_aspect(camera)
    if abs(w - h * aspect) > 1.0:
        raise ValueError(
            f"{target.source}: the target's aspect {w}×{h} ({w / h:.4g}) differs from the "
            f"camera's {aspect:.4g}; a {round(h * aspect)}×{h} or {w}×{round(w / aspect)} "
            "target of the same view is needed")


def mitsuba_target(scene: Scene, width: int, height: int, *, spp: int, mode: str,
                   max_depth: int, seed: int = 0) -> Target:
    """Mitsuba's render of `scene` with its ground truths (module docstring)."""
    from renderer.reference.scene import render_reference

    integrator = "path" if mode == "path" else "direct"
    ref = render_reference(scene, width, height, spp, integrator=integrator, seed=seed,
                           max_depth=max_depth if integrator == "path" else None)
    source = f"Mitsuba {integrator} {width}×{height} {spp} spp (seed {seed})"
    return Target(ref.image, np.ones((height, width), bool), source)


def read_mask(path: str | os.PathLike, target: Target) -> np.ndarray:
    """The mask in the image file `path` as weights `(H, W)` (module docstring);
    `ValueError` when its size differs from the target's."""
    path, suffix = _image_file(path, "mask")
    try:
        values = read_exr(path).rgb if suffix == ".exr" else _read_rgb(path, "mask")
    except (OSError, KeyError, TextureFileError) as exc:
        raise ValueError(f"{path}: cannot read the mask image ({exc})") from None
    if values.shape[:2] != target.image.shape[:2]:
        raise ValueError(f"{path}: the mask is {values.shape[1]}×{values.shape[0]} pixels, "
                         f"the target {target.width}×{target.height}")
    return (np.max(values, axis=-1) > 0.5).astype(np.float32)


def material_mask(scene: Scene, materials: Sequence[str], width: int, height: int, *,
                  spp: int = 16, seed: int = 0, tree=None) -> np.ndarray:
    """Weights `(H, W)`: 1 where more than half of `spp` jittered camera samples per pixel
    first hit a triangle of one of `materials` (prim paths; `ValueError` for an unknown
    one), else 0."""
    rows = {find_material(scene, m) for m in materials}
    if tree is None:
        tree = trace.build(scene.geometry)
    o, d, tmin, tmax = generate_rays(scene.camera, width, height, jax.random.PRNGKey(seed),
                                     spp=spp)
    hit = trace.intersect(tree, o.reshape(-1, 3), d.reshape(-1, 3), tmin=tmin.reshape(-1),
                          tmax=tmax.reshape(-1))
    material = np.asarray(scene.geometry.material)[np.maximum(np.asarray(hit.triangle), 0)]
    inside = (np.asarray(hit.triangle) >= 0) & np.isin(material, sorted(rows))
    share = inside.reshape(height, width, spp).mean(axis=-1)
    return (share > 0.5).astype(np.float32)
