"""The main job: which model each material needs, and what local against global
illumination costs, in a scene.

`pipeline` runs the steps; `material_fits` measures and fits the ground truths,
`scene_pairs` finds where the scene's paths meet each material, `paired` renders model
sets in batches of common seeds (sharing the truth's sampled directions) with one compiled
kernel per mode, `units` makes each render batch a unit of work (in this process or on a
Dask cluster), `regions` finds which pixels each material covers and which see a light,
`selection` decides per material from the paired errors of `renderer.statistics`,
`local_global` says per material what each local mode misses, `cost` measures what each model
costs to shade, `cache` keeps results under keys of the whole composed stage, `report`
writes the HTML report and `demo` is the small run of `./run.sh demo`. It may import everything below it:
`brdf`, `fitting`, and the rest of `renderer`.
"""

from renderer.compare.pipeline import (
    CompareOptions,
    Comparison,
    SceneResult,
    compare_scene,
    compare_scenes,
)

__all__ = ["CompareOptions", "Comparison", "SceneResult", "compare_scene", "compare_scenes"]
