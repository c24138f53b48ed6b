"""`direct` mode with shadows against Mitsuba's `direct` integrator on the same scenes
(`renderer.reference.scene`): the Cornell box, the luxtest stages at several frames, every
UsdLux light type (a spot light among them) and a textured dome.

**Criterion.** Each side renders twice with different seeds, `a`, `a'` (ours) and `b`, `b'`
(Mitsuba, four times our samples per pixel). With `ā`, `b̄` the means of the two renders,
the relative MSE (`renderer.statistics.metrics.rel_mse`, with the absolute `ε = 1e-2` these
limits were set with: the images have mean values of order 0.1 to 1) of `ā` against `b̄`
must be below 1e-3, or
within twice the noise both carry: `rel_mse(a, a') / 4 + rel_mse(b, b') / 4` (two
independent renders differ by twice one's variance; a mean of two has half of it). The noise
itself must stay below 1e-3, so that the comparison can fail.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import ROOT, rel_mse, shared_file
from test_render_local import look_at

from brdf import Lambertian
from renderer.reference.scene import load_scene, render_reference
from renderer.rendering import RenderOptions, render
from renderer.scene import PointLights, Shaping
from renderer.usd import load_stage

pytestmark = pytest.mark.mitsuba

SIZE = 32
LIMIT = 1e-3



def agreement(scene, spp: int, *, ours_seeds=(0, 1), mitsuba_spp_factor: int = 4,
              size: int = SIZE) -> dict:
    """The module's comparison of `scene`: relative MSE and noise figures."""
    options = RenderOptions(mode="direct", shadows=True, width=size, height=size, spp=spp)
    a, a2 = (render(scene, dataclasses.replace(options, seed=s)).image for s in ours_seeds)
    b, b2 = (render_reference(scene, size, size, mitsuba_spp_factor * spp, seed=s).image
             for s in (0, 1000))
    noise = rel_mse(a, a2) / 4 + rel_mse(b, b2) / 4
    return {"rel_mse": rel_mse(0.5 * (a + a2), 0.5 * (b + b2)), "noise": noise,
            "mean_ours": float(np.mean(a + a2) / 2), "mean_mitsuba": float(np.mean(b + b2) / 2)}


def assert_agrees(figures: dict, what: str):
    assert figures["mean_mitsuba"] > 0, f"{what}: Mitsuba's image is black"
    assert figures["noise"] < LIMIT, f"{what}: too noisy to compare: {figures}"
    assert figures["rel_mse"] < max(LIMIT, 2 * figures["noise"]), f"{what}: {figures}"


def lambertian(scene):
    """`scene` with every material replaced by its diffuse part (Mitsuba's `diffuse`), for
    comparisons that test lights and geometry, not BSDFs."""
    def diffuse(model):
        lobes = [m for m in getattr(model, "lobes", (model,)) if isinstance(m, Lambertian)]
        return lobes[0] if lobes else Lambertian(jnp.full(3, 0.5))

    materials = tuple(dataclasses.replace(m, model=diffuse(m.model), mitsuba=None)
                      for m in scene.materials)
    return dataclasses.replace(scene, materials=materials)


def test_cornell_box():
    """UsdPreviewSurface materials (Lambertian + GGX, our model wrapped in Mitsuba), one
    emissive quad."""
    scene = load_stage(shared_file("usd/cornell-box.usda")).scene
    assert_agrees(agreement(scene, 256), "cornell-box")


LUXTEST = [
    ("sphere", 1), ("sphere", 4), ("sphere", 8), ("sphere", 16),  # rotated, radius, temperature
    ("rect", 1), ("rect", 4), ("rect", 10), ("rect", 13),  # rotated, width, normalized
    ("disk", 1), ("disk", 7), ("disk", 17),  # radius, temperature
    ("distant", 1), ("distant", 4), ("distant", 15), ("distant", 31),  # tilt, angle, 2000 K
]


@pytest.mark.parametrize("name,frame", LUXTEST)
def test_luxtest(name, frame):
    scene = load_stage(shared_file(f"usd/luxtest-{name}.usda"), time=frame).scene
    assert_agrees(agreement(scene, 64), f"luxtest-{name} frame {frame}")


def with_spot(scene):
    """`scene` plus a point light with a hard 35° cone pointing down at (-1, 0, 1): Mitsuba's
    `spot` with `beam_width = cutoff_angle`, an exact mapping."""
    shaping = Shaping(np.array([np.radians(35.0)]), np.zeros(1), np.zeros(1), np.zeros((1, 3)))
    spot = PointLights(position=np.array([[-1.0, 2.5, 1.0]]), axis=np.array([[0.0, -1.0, 0.0]]),
                       intensity=np.array([[4.0, 3.0, 2.0]]), diffuse=np.ones(1),
                       specular=np.ones(1), to_world=np.eye(4)[None], shaping=shaping)
    lights = eqx.tree_at(lambda lt: lt.point, scene.lights, spot)
    names = {**scene.light_names, "point": ("/test/Spot",)}
    return dataclasses.replace(scene, lights=lights, light_names=names)


def test_every_light_type():
    """Point (a spot), sphere, rect, disk, cylinder, distant and dome lights at once (diffuse
    materials), seen by a camera that looks down on the floor and the spheres with every
    emitter out of view (the box filter's coverage of the thin, bright cylinder's edges would
    otherwise be most of the noise, on both sides)."""
    scene = with_spot(lambertian(load_stage(ROOT / "scenes" / "light-types.usda").scene))
    assert set(scene.light_types) >= {"point", "sphere", "rect", "disk", "cylinder", "distant",
                                      "dome"}
    scene = dataclasses.replace(scene, camera=look_at(scene.camera, [0, 1.2, 3.5], [0, 0, 0]))
    assert load_scene(scene, SIZE, SIZE).warnings == ()
    assert_agrees(agreement(scene, 128), "light-types")


def test_textured_dome_uses_the_same_latlong_mapping():
    """A smooth gradient texture on a rotated dome, seen by a wide camera: the same radiance
    in every direction (Mitsuba's `envmap`, bilinear, against ours)."""
    scene = load_stage(shared_file("usd/luxtest-dome.usda")).scene
    h, w = 16, 32
    u, v = np.meshgrid(np.linspace(0, 1, w), np.linspace(0, 1, h))
    texture = np.stack([u, v, 0.2 + 0 * u], axis=-1).astype(np.float32)
    rotation = np.array([[[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]], np.float32)
    dome = eqx.tree_at(lambda d: (d.texture, d.rotation), scene.lights.dome,
                       (jnp.asarray(texture), jnp.asarray(rotation)))
    camera = eqx.tree_at(lambda c: c.aperture, scene.camera, scene.camera.aperture * 8)
    scene = dataclasses.replace(scene, camera=camera,
                                lights=eqx.tree_at(lambda lt: lt.dome, scene.lights, dome))
    ours = render(scene, RenderOptions(mode="direct", width=SIZE, height=SIZE, spp=16)).image
    reference = render_reference(scene, SIZE, SIZE, 64)
    assert reference.warnings == ()
    assert np.ptp(reference.image[..., 0]) > 0.2  # the view spans much of the gradient
    assert rel_mse(ours, reference.image) < 1e-4


def test_conversion_warns_what_mitsuba_cannot_represent():
    shaped = load_stage(shared_file("usd/luxtest-rect.usda"), time=41).scene  # cone + tint
    assert any("ShapingAPI on area light /lights/rect_light" in w
               for w in load_scene(shaped, 8, 8).warnings)
    soft = load_stage(ROOT / "scenes" / "shading-demo.usda").scene  # softness 0.2
    assert any("cone softness" in w for w in load_scene(soft, 8, 8).warnings)
