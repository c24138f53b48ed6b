"""Primary rays of the scene camera, matching Mitsuba 3's `perspective` sensor.

**Film window.** USD's film back is `aperture = (h, v)` with offsets `(oh, ov)` behind a lens
of focal length `f`. The window is conformed to the image aspect `a = W / H` by USD's
default policy `expandAperture` (the aperture grows in one direction until it has the image's
aspect; nothing of the authored aperture is cut off):

- `h' = max(h, v · a)`, `v' = h' / a`;
- in the camera frame (looking along -Z, +Y up, +X right) the film spans
  `x ∈ [-h'/2f, h'/2f] + oh/f`, `y ∈ [-v'/2f, v'/2f] + ov/f` on the plane `z = -1`.

**Pixels.** Pixel `(row i, column j)` with row 0 at the top; a sample at
`s = ((j + ux) / W, (i + uy) / H)`, `u` uniform in `[0, 1)²` per pixel and sample (a box
filter of one pixel; `jitter=False` uses the pixel centres `u = (0.5, 0.5)`), goes through
`x = (2 s_x - 1) h'/2f + oh/f`, `y = (1 - 2 s_y) v'/2f + ov/f`. Directions are unit length,
in the world frame; origins are the camera position.

**Clipping** is by planes along the view axis, as in Mitsuba: a ray leaving at angle `θ` to
the axis is valid for `t ∈ [near / cos θ, far / cos θ]`.

The same camera in Mitsuba: `renderer.reference.camera`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from renderer.scene import Camera


def film_window(camera: Camera, width: int, height: int):
    """`(half_x, half_y, offset_x, offset_y)` of the conformed film on the plane `z = -1`:
    JAX scalars of a traced camera inside `jit`, NumPy scalars of a concrete one (so that
    the host's arithmetic compiles no JAX operation)."""
    fields = (camera.focal_length, camera.aperture, camera.aperture_offset)
    xp = jnp if any(isinstance(x, jax.core.Tracer) for x in fields) else np
    f = xp.asarray(camera.focal_length)
    aperture, aperture_offset = xp.asarray(camera.aperture), xp.asarray(camera.aperture_offset)
    aspect = width / height
    h_eff = xp.maximum(aperture[0], aperture[1] * aspect)
    v_eff = h_eff / aspect
    return (
        h_eff / (2 * f),
        v_eff / (2 * f),
        aperture_offset[0] / f,
        aperture_offset[1] / f,
    )


def generate_rays(
    camera: Camera, width: int, height: int, key=None, *, spp: int = 1, jitter: bool = True,
    positions=None,
):
    """Primary rays for a `height × width` image, `spp` per pixel.

    **Arguments:**

    - `camera`: the scene's `Camera`.
    - `width`, `height`: image size in pixels.
    - `key`: a `jax.random` key for the per-pixel jitter (required when `jitter`).
    - `spp`: samples per pixel.
    - `jitter`: uniform sub-pixel positions (box filter); False gives pixel centres.
    - `positions`: the same `spp` sub-pixel positions `(spp, 2)` in `[0, 1]²` (x right, y
      down) for every pixel, instead of `jitter` (e.g. a grid that reaches the pixel's
      edges).

    Works inside `jit` with a traced `camera` and `key` (`width`, `height`, `spp`, `jitter`
    static).

    **Returns:** `(origins, directions, tmin, tmax)` with shapes `(height, width, spp, 3)`
    for the first two (unit directions, world frame) and `(height, width, spp)` for the
    clipping interval.
    """
    half_x, half_y, off_x, off_y = film_window(camera, width, height)
    if positions is not None:
        positions = jnp.asarray(positions, jnp.float32)
        u = jnp.broadcast_to(positions, (height, width, *positions.shape))
    elif jitter:
        if key is None:
            raise ValueError("generate_rays needs a PRNG key when jitter=True")
        u = jax.random.uniform(key, (height, width, spp, 2), dtype=jnp.float32)
    else:
        u = jnp.full((height, width, spp, 2), 0.5, dtype=jnp.float32)
    rows = jnp.arange(height, dtype=jnp.float32)[:, None, None]
    cols = jnp.arange(width, dtype=jnp.float32)[None, :, None]
    sx = (cols + u[..., 0]) / width
    sy = (rows + u[..., 1]) / height
    x = (2.0 * sx - 1.0) * half_x + off_x
    y = (1.0 - 2.0 * sy) * half_y + off_y
    local = jnp.stack([x, y, -jnp.ones_like(x)], axis=-1)
    norm = jnp.linalg.norm(local, axis=-1)
    local = local / norm[..., None]
    to_world = jnp.asarray(camera.to_world)
    directions = local @ to_world[:3, :3].T
    origins = jnp.broadcast_to(to_world[:3, 3], directions.shape)
    near, far = camera.clip[0], camera.clip[1]
    return origins, directions, near * norm, far * norm
