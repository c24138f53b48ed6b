"""The shading modes: what a camera ray brings back.

`base` defines the interface (`AbstractIntegrator.li(rays, key) -> PixelSamples`);
`opengl` (with `opengl_mapping`, the scene in the OpenGL lighting model's terms), `direct`,
`path` and `radiosity` implement it; `materials` is the material dispatch table they share
(each material's `brdf` model, evaluated and sampled by row). It may import `brdf`,
`renderer.scene`, `renderer.trace` and `renderer.lights`; `renderer.rendering.render`
drives it.
"""

from renderer.integrators.base import AbstractIntegrator, PixelSamples, Rays

__all__ = ["AbstractIntegrator", "PixelSamples", "Rays"]
