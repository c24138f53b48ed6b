"""Which pixels a comparison's figures are about: material regions and the emitters in view.

Each pixel is classified by the camera rays through a grid of `(SUBPIXELS + 1)²` positions
that spans it, edges and corners included (the renders' jittered camera rays land anywhere
in the pixel, so a light whose edge crosses the pixel must be found), each ray as the
renderer sees it:

- **an emitter** when any of its rays meets an analytic light shape (sphere, rect, disk, cylinder)
  before any surface, a triangle whose material emits, or nothing but a light at infinity
  that is bright there (a visible dome, a distant light's disc). The pixel belongs to that
  light's own region (`PixelRegions.lights`, by the light's prim path, or the emitting
  material's), never to a material's: a light in view is the same in every render of a
  comparison, and would otherwise fill a material's error with pixels it does not shade.
- **a material's** when the first surface of every one of its rays is a triangle of that
  material, after the rays have passed through the cut-away parts of materials with
  cut-outs (`renderer.trace.cutouts`, as every render traces them): a region counts only
  the pixels that the material really covers, whole. A pixel on the edge between two
  materials belongs to neither region (it stays in the whole image).
- **nothing** when its rays leave the scene and no light shows there.

The whole-image figures (`PixelRegions.image`) leave the emitters out; `emitters` counts
them for the report.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from renderer import lights as lights_mod
from renderer import trace
from renderer.integrators.materials import MaterialDispatch
from renderer.lights import SHAPE_KINDS, LightSet
from renderer.scene import Scene
from renderer.trace.camera import generate_rays

MIN_REGION_PIXELS = 4
"""A material covering fewer pixels than this is judged on the whole image alone."""
SUBPIXELS = 4
"""Steps of the grid of rays per pixel side that classify a pixel (module docstring)."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class PixelRegions:
    """The pixel masks `(H, W)` of one view (module docstring).

    - `materials`: by material name, the pixels whose first surface is the material
      (materials that cover no pixel are left out).
    - `lights`: by light (prim path, or emitting material name), the pixels that see it.
    - `image`: every pixel that sees no emitter (what whole-image figures cover).
    """

    materials: dict[str, np.ndarray]
    lights: dict[str, np.ndarray]
    image: np.ndarray

    @property
    def emitters(self) -> int:
        """How many pixels see an emitter (left out of every figure)."""
        return int(self.image.size - self.image.sum())

    def judged(self, material: str) -> np.ndarray | None:
        """The region `material` is judged on besides the image: its pixels, or None when
        it covers fewer than `MIN_REGION_PIXELS`."""
        mask = self.materials.get(material)
        return mask if mask is not None and mask.sum() >= MIN_REGION_PIXELS else None


def _grid_rays(scene: Scene, width: int, height: int):
    """The rays of every pixel's grid (module docstring), flat over `(height, width, n)`."""
    steps = np.linspace(0.0, 1.0, SUBPIXELS + 1)
    grid = np.stack(np.meshgrid(steps, steps, indexing="xy"), axis=-1).reshape(-1, 2)
    o, d, tmin, tmax = generate_rays(scene.camera, width, height, spp=len(grid),
                                     jitter=False, positions=grid)
    return o.reshape(-1, 3), d.reshape(-1, 3), tmin.reshape(-1), tmax.reshape(-1), len(grid)


def _infinite_light(lights: LightSet, scene: Scene, d) -> tuple[np.ndarray, np.ndarray]:
    """`(seen (N,), name index (N,))` of the lights at infinity along `d`: the dome where it
    is bright, else the first distant light whose disc holds `d` (indices into `names`)."""
    radiance = np.asarray(lights_mod.environment(lights, d))
    seen = np.any(radiance > 0, axis=-1)
    which = np.zeros(len(seen), np.int64)
    if "dome" not in lights.kinds and "distant" in lights.kinds:
        t = scene.lights.distant
        cos = np.asarray(d) @ np.asarray(t.direction).T
        inside = (np.asarray(t.half_angle) > 0) & (cos >= np.cos(np.asarray(t.half_angle)))
        which = np.argmax(inside, axis=-1)
    return seen, which


def pixel_regions(scene: Scene, tree, width: int, height: int) -> PixelRegions:
    """The regions of `scene`'s view at `width × height` (module docstring); `tree`: its BVH."""
    o, d, tmin, tmax, n = _grid_rays(scene, width, height)
    traced = MaterialDispatch.from_scene(scene).traced(tree, scene)
    hit = trace.intersect(traced, o, d, tmin=tmin, tmax=tmax)
    tri = np.asarray(hit.triangle)
    surface = tri >= 0
    material = np.where(surface, np.asarray(scene.geometry.material)[np.maximum(tri, 0)], -1)
    light_of = np.full(tri.shape, "", object)
    emissive = {k for k, r in enumerate(scene.materials) if r.emissive}
    for k in emissive:
        light_of[material == k] = scene.materials[k].name
    lights = LightSet.from_scene(scene)
    if lights.shape_kinds:
        t_surface = np.where(surface, np.asarray(hit.t), np.inf)
        em = lights_mod.intersect(lights, o, d, tmin, np.minimum(t_surface, np.asarray(tmax)))
        shape = np.isfinite(np.asarray(em.t))
        kinds, rows = np.asarray(em.kind), np.asarray(em.row)
        for p in np.flatnonzero(shape):
            light_of[p] = scene.light_names[SHAPE_KINDS[kinds[p]]][rows[p]]
        surface &= ~shape
        material = np.where(shape, -1, material)
    if lights.environment_kinds:
        seen, which = _infinite_light(lights, scene, d)
        kind = "dome" if "dome" in lights.kinds else "distant"
        for p in np.flatnonzero(seen & ~surface & (light_of == "")):
            light_of[p] = scene.light_names[kind][which[p]]
    material = np.where(np.isin(material, list(emissive)), -1, material)
    rays_light = light_of.reshape(height, width, n)
    rays_material = material.reshape(height, width, n)
    # a pixel that sees an emitter with any ray is that emitter's (the first one it sees)
    seen = rays_light != ""
    light = np.where(seen.any(axis=-1), rays_light[np.arange(height)[:, None],
                                                   np.arange(width)[None, :],
                                                   np.argmax(seen, axis=-1)], "")
    image = light == ""
    covered = {r.name: image & np.all(rays_material == k, axis=-1)
               for k, r in enumerate(scene.materials)}
    return PixelRegions(
        materials={name: m for name, m in covered.items() if m.any()},
        lights={name: light == name for name in dict.fromkeys(light[~image])},
        image=image)
