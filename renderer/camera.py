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

**The same camera in Mitsuba** (`mitsuba_perspective` gives the numbers, no Mitsuba needed):

- `fov = 2 atan(h' / 2f)` in degrees with `fov_axis = "x"` (exact, since `h'` is already
  conformed to the image aspect);
- `principal_point_offset_x = oh / h'`, `principal_point_offset_y = -ov / v'` (Mitsuba adds
  them to the film sample position, whose y grows downwards);
- `near_clip`, `far_clip` = the clipping range;
- `to_world = camera.to_world · diag(-1, 1, -1, 1)`: Mitsuba's camera looks along +Z with +X
  to the left of the image, ours along -Z with +X to the right (a rotation by 180° about Y);
- the film must use `rfilter = {"type": "box"}` (Mitsuba's default is a Gaussian) for pixel
  values to agree with the box filter here.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from .scene import Camera


def film_window(camera: Camera, width: int, height: int):
    """`(half_x, half_y, offset_x, offset_y)` of the conformed film on the plane `z = -1`
    (JAX scalars; works on a traced camera inside `jit`)."""
    f = camera.focal_length
    aspect = width / height
    h_eff = jnp.maximum(camera.aperture[0], camera.aperture[1] * aspect)
    v_eff = h_eff / aspect
    return (
        h_eff / (2 * f),
        v_eff / (2 * f),
        camera.aperture_offset[0] / f,
        (camera.aperture_offset[1] / f),
    )


def generate_rays(
    camera: Camera, width: int, height: int, key=None, *, spp: int = 1, jitter: bool = True
):
    """Primary rays for a `height × width` image, `spp` per pixel.

    **Arguments:**

    - `camera`: the scene's `Camera`.
    - `width`, `height`: image size in pixels.
    - `key`: a `jax.random` key for the per-pixel jitter (required when `jitter`).
    - `spp`: samples per pixel.
    - `jitter`: uniform sub-pixel positions (box filter); False gives pixel centres.

    Works inside `jit` with a traced `camera` and `key` (`width`, `height`, `spp`, `jitter`
    static).

    **Returns:** `(origins, directions, tmin, tmax)` with shapes `(height, width, spp, 3)`
    for the first two (unit directions, world frame) and `(height, width, spp)` for the
    clipping interval.
    """
    half_x, half_y, off_x, off_y = film_window(camera, width, height)
    if jitter:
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


def mitsuba_perspective(camera: Camera, width: int, height: int) -> dict:
    """The parameters of a Mitsuba `perspective` sensor that sees what `generate_rays` sees
    (see the module docstring), as plain numbers: `fov` (degrees), `fov_axis`,
    `principal_point_offset_x`, `principal_point_offset_y`, `near_clip`, `far_clip` and
    `to_world` (a `(4, 4)` NumPy matrix)."""
    half_x, half_y, off_x, off_y = (float(x) for x in film_window(camera, width, height))
    flip = np.diag([-1.0, 1.0, -1.0, 1.0])
    near, far = (float(c) for c in np.asarray(camera.clip))
    return {
        "fov": math.degrees(2.0 * math.atan(half_x)),
        "fov_axis": "x",
        "principal_point_offset_x": off_x / (2.0 * half_x),
        "principal_point_offset_y": -off_y / (2.0 * half_y),
        "near_clip": near,
        "far_clip": far,
        "to_world": np.asarray(camera.to_world, dtype=np.float64) @ flip,
    }
