"""Texture images from files, decoded to linear float32 RGBA as `UsdUVTexture` defines them.

**Readers.** OpenEXR files (`.exr`) through `common.exr` (linear by definition; an `RGB`/`RGBA`
layer or a `Y` channel); every other format (PNG, JPEG, TIFF, ...) through OpenImageIO,
which reports the file's own colour space (`oiio:ColorSpace`) and keeps alpha unassociated
(`oiio:UnassociatedAlpha`), as UsdUVTexture reads it. No decoder is written here.

**Colour** (`sourceColorSpace`): `raw` keeps the stored values; `sRGB` decodes the colour
channels (not alpha) from sRGB to linear Rec.709 with OpenImageIO's colour management
(`ImageBufAlgo.colorconvert` from `srgb_rec709_scene` to `lin_rec709_scene`); `auto` decodes
when the file is tagged sRGB (8- and 16-bit PNG and JPEG are) and has three or four channels
(a one- or two-channel image is data, as Hydra and the UsdUVTexture text have it).

**Channels** (UsdUVTexture): one channel `c` gives `rgb = c, a = 1`; two give `rgb = c0,
a = c1`; three give `rgb, a = 1`; four are `rgba`.

**Memory.** Before a file is decoded, its header (OpenImageIO's `ImageInput.spec`: size and
channels) gives the bytes decoding will take (`decode_bytes`), and `read_texture` refuses
(`common.memory.MemoryLimitError`, naming the file, its size and the limit: the memory
available, or `--max-memory`) a texture that does not fit beside the textures already held
(`held`). Texels are decoded to float32, the precision the renderer uses, strip by strip of
rows (`STRIP_TEXELS`), so that only the result grows with the image.

**Layout**: `texels (H, W, 4)` with row 0 at the top of the image, which is `t = 1` of the
texture coordinates (`renderer.textures` does the flip); `wrap` holds the file's own wrap
modes where it states them (OpenImageIO's `wrapmodes`, e.g. in TIFF and `.tx` files), for
`wrapS`/`wrapT = useMetadata`.
"""

from __future__ import annotations

import dataclasses
import os

import numpy as np

from common import memory
from common.exr import read_exr

COLOR_SPACES = ("auto", "raw", "sRGB")
FILE_CHANNEL_BYTES = 8
"""Per texel and channel of the file while it decodes: the reader's own buffer of the stored
values (OpenImageIO keeps a PNG's whole image; OpenEXR gives float32 channels) and, for an
OpenEXR file, the float32 RGB image stacked from them."""
TEXEL_BYTES = 16
"""Per texel of the decoded texture: the float32 RGBA result, written strip by strip."""
STRIP_TEXELS = 1 << 20
"""Texels decoded at a time: each strip of rows is read as float32, expanded to RGBA and
converted from sRGB on its own (a per-texel operation), so the conversion's buffers stay this
small whatever the image's size."""
STRIP_BYTES = STRIP_TEXELS * (16 + 16 + 36)
"""A strip's buffers: the float32 read (up to 4 channels), its RGBA expansion, and the
float32 RGB buffers of OpenImageIO's colour conversion (its source, result and copy back)."""
HELD_COPIES = 3
"""Copies of a decoded texture a scene holds until it renders, at most: the decoded image,
the concatenation of the scene's images (`renderer.textures.evaluation`; none for a single
image) and its copy on the device."""
_FILE_WRAPS = {"black": "black", "clamp": "clamp", "periodic": "repeat", "mirror": "mirror"}


class TextureFileError(ValueError):
    """A texture file that cannot be read (missing, unreadable, or of an unsupported
    layout); the message names the file and the reason."""


@dataclasses.dataclass(frozen=True)
class TextureImage:
    """A decoded texture: `texels (H, W, 4)` float32 linear RGBA (module docstring),
    `channels` in the file, whether it was decoded from sRGB, and the file's
    `wrap (s, t)` modes (None where it states none)."""

    texels: np.ndarray
    channels: int
    srgb: bool
    wrap: tuple[str | None, str | None]


def expand_channels(pixels: np.ndarray) -> np.ndarray:
    """`(H, W, C)` pixels of 1 to 4 channels as `(H, W, 4)` RGBA (module docstring)."""
    h, w, c = pixels.shape
    one = np.ones((h, w, 1), np.float32)
    if c == 1:
        return np.concatenate([pixels, pixels, pixels, one], axis=-1)
    if c == 2:
        return np.concatenate([pixels[..., :1]] * 3 + [pixels[..., 1:2]], axis=-1)
    if c == 3:
        return np.concatenate([pixels, one], axis=-1)
    return pixels[..., :4]


def _srgb_to_linear(oiio, rgb: np.ndarray) -> np.ndarray:
    """OpenImageIO's sRGB-to-linear conversion of `(H, W, 3)` float32 values."""
    h, w, _ = rgb.shape
    src = oiio.ImageBuf(oiio.ImageSpec(w, h, 3, oiio.FLOAT))
    src.set_pixels(oiio.ROI(), np.ascontiguousarray(rgb))
    out = oiio.ImageBufAlgo.colorconvert(src, "srgb_rec709_scene", "lin_rec709_scene",
                                         unpremult=False)
    if out.has_error:
        raise TextureFileError(f"sRGB conversion failed: {out.geterror()}")
    return np.asarray(out.get_pixels(oiio.FLOAT), np.float32).reshape(h, w, 3)


def _strips(height: int, width: int):
    """The `(first, end)` rows of the strips of `STRIP_TEXELS` texels (at least one row)."""
    rows = max(1, STRIP_TEXELS // max(width, 1))
    return [(y, min(y + rows, height)) for y in range(0, height, rows)]


def _oiio_pixels(path: str):
    """`(height, width, channels, rows(first, end) -> (rows, W, C) float32, file is tagged
    sRGB, wrap modes, close)` of a file through OpenImageIO, decoded strip by strip."""
    import OpenImageIO as oiio

    config = oiio.ImageSpec()
    config.attribute("oiio:UnassociatedAlpha", 1)
    inp = oiio.ImageInput.open(path, config)
    if inp is None:
        raise TextureFileError(f"{path}: {oiio.geterror().strip() or 'cannot be opened'}")
    spec = inp.spec()

    def rows(first: int, end: int) -> np.ndarray:
        pixels = inp.read_scanlines(0, 0, spec.y + first, spec.y + end, 0, 0, spec.nchannels,
                                    oiio.FLOAT)
        if pixels is None:
            raise TextureFileError(f"{path}: {inp.geterror().strip() or 'cannot be decoded'}")
        return np.asarray(pixels, np.float32).reshape(end - first, spec.width, spec.nchannels)

    tagged = "srgb" in spec.get_string_attribute("oiio:ColorSpace").lower()
    wraps = [_FILE_WRAPS.get(m.strip()) for m in spec.get_string_attribute("wrapmodes").split(",")]
    wrap = (wraps + [None, None])[:2] if any(wraps) else [None, None]
    return (spec.height, spec.width, spec.nchannels, rows, tagged,
            (wrap[0], wrap[1] if wrap[1] else wrap[0]), inp.close)


def image_header(path: str) -> tuple[int, int, int]:
    """`(width, height, channels)` of an image file, from its header alone (OpenImageIO);
    `TextureFileError` naming the file when it cannot be opened."""
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(path)
    if inp is None:
        raise TextureFileError(f"{path}: {oiio.geterror().strip() or 'cannot be opened'}")
    try:
        spec = inp.spec()
        return spec.width, spec.height, spec.nchannels
    finally:
        inp.close()


def decode_bytes(width: int, height: int, channels: int) -> float:
    """Estimated peak bytes of decoding a `width × height` file of `channels` channels (the
    constants above)."""
    return float(width) * height * (FILE_CHANNEL_BYTES * channels + TEXEL_BYTES) + STRIP_BYTES


def read_texture(path, color_space: str = "auto", *, held: float = 0.0,
                 role: str = "texture") -> TextureImage:
    """Read and decode one texture file (module docstring); `held`: bytes already held by
    other textures, which this one must fit beside; `role`: what the file is, as a refusal
    names it (`texture`, `target image`).

    **Raises:** `TextureFileError` naming the file for a missing, unreadable or empty file
    or a file of more than four channels; `common.memory.MemoryLimitError` naming it when
    decoding it would exceed the memory limit; `ValueError` for an unknown `color_space`.
    """
    if color_space not in COLOR_SPACES:
        raise ValueError(f"sourceColorSpace {color_space!r} is not one of {COLOR_SPACES}")
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise TextureFileError(f"{path}: no such file")
    width, height, channels = image_header(path)
    already = f", beside {memory.format_size(held)} of textures read before" if held else ""
    memory.check(held + decode_bytes(width, height, channels),
                 f"the {role} {path} ({width}×{height} pixels, {channels} channels{already})")
    if path.lower().endswith(".exr"):
        try:
            rgb = read_exr(path).rgb
        except Exception as exc:  # noqa: BLE001 - any reader failure names the file
            raise TextureFileError(f"{path}: {exc}") from None
        height, width, channels, tagged, wrap = *rgb.shape, False, (None, None)
        rows, close = (lambda first, end: rgb[first:end]), (lambda: None)
    else:
        height, width, channels, rows, tagged, wrap, close = _oiio_pixels(path)
    try:
        if height * width == 0 or not 1 <= channels <= 4:
            raise TextureFileError(f"{path}: {channels} channels; 1 to 4 are supported"
                                   if height * width else f"{path}: the image is empty")
        srgb = color_space == "sRGB" or (color_space == "auto" and tagged and channels >= 3)
        texels = np.empty((height, width, 4), np.float32)
        for first, end in _strips(height, width):
            texels[first:end] = expand_channels(rows(first, end))
            if srgb:
                import OpenImageIO as oiio

                texels[first:end, :, :3] = _srgb_to_linear(oiio, texels[first:end, :, :3])
    finally:
        close()
    return TextureImage(texels, channels, srgb, wrap)
