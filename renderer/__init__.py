"""The renderer: USD stages as flat scene arrays, rendered by a JAX ray caster in local and
global illumination, with Mitsuba 3 as the reference and the comparison that decides which
model each material needs.

| sub-package | owns |
| --- | --- |
| `renderer.usd` | USD stages to `Scene` arrays |
| `renderer.trace` | camera rays, the BVH and its hits, random numbers |
| `renderer.lights` | light sampling, emitters, the environment |
| `renderer.integrators` | the shading modes (`opengl`, `direct`, `path`, `radiosity`) and the material table |
| `renderer.reference` | the same scene rendered by Mitsuba |
| `renderer.textures` | texture images from files and their evaluation at shading points |
| `renderer.compare` | the main job: paired comparisons, selection, report, demo |
| `renderer.inverse` | fitting materials to images |
| `renderer.statistics` | paired errors with confidence bounds, image metrics (shared by `compare` and `inverse`) |

`renderer.scene` holds the arrays, `renderer.rendering` the image loop (images are written
by `common.exr` and `common.image`), `renderer.workflow` and `renderer.cli` the `brdf-scene`
command.

```python
from renderer import RenderOptions, load_stage, render
scene = load_stage("scenes/cornell-glossy.usda").scene
result = render(scene, RenderOptions(mode="path", spp=64, width=128, height=128))
```

World frame: Y up, metres; radiance in W·sr⁻¹·m⁻², linear RGB (see `renderer.scene`).

The public names below are imported on first use (`common.lazy`), so that the command-line
module `renderer.cli` starts without importing JAX or USD.
"""

from common.lazy import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(
    __name__,
    {
        "LIGHT_TYPES": ".scene",
        "Camera": ".scene",
        "Geometry": ".scene",
        "Lights": ".scene",
        "LoadResult": ".usd",
        "MaterialRecord": ".scene",
        "RenderOptions": ".rendering",
        "RenderResult": ".rendering",
        "Scene": ".scene",
        "StageError": ".usd",
        "StageInfo": ".scene",
        "load_stage": ".usd",
        "open_stage": ".usd",
        "render": ".rendering",
    },
)
