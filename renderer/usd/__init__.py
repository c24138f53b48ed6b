"""USD stages to `renderer.scene.Scene` arrays (usd-core).

Owns everything that reads USD: the stage traversal and its warnings (`stage`), meshes and
implicit shapes as triangles (`geometry`, `shapes`), materials (`materials`), UsdLux lights
(`lights`, `blackbody`), cameras (`camera`) and the small attribute and transform helpers
(`util`). It may import `brdf`, `common` and `renderer.scene`, never the integrators.
"""

from renderer.usd.stage import LoadResult, StageError, load_stage, open_stage, stage_files

__all__ = ["LoadResult", "StageError", "load_stage", "open_stage", "stage_files"]
