"""Mode `radiosity`: the finite-element solution of the rendering equation for diffuse scenes.

The classic method (Goral et al. 1984; Cohen & Wallace 1993), in radiance units: a
Lambertian surface of reflectance `ρ` leaving radiosity `B` has radiance `L = B / π` in every
direction, so the radiosity equation `B_i = E_i + ρ_i Σ_j F_ij B_j` divided by `π` reads

    L_i = Le_i + ρ_i Σ_j F_ij L_j            (per colour channel)

with `Le` the emitted radiance (W·sr⁻¹·m⁻²) and `F_ij` the form factor: the fraction of the
power leaving patch `i` that arrives at patch `j`. `solve_scene` runs the steps, each a
module of its own:

1. **Patches** (`patches`): every reflecting or emitting triangle side split into
   sub-triangles on a regular grid, within a patch budget; each has the Lambertian albedo
   of its material (`diffuse_albedo`) and its emitted radiance.
2. **Lights**: emissive triangles are patches; unshaped rect lights become light polygons
   that shoot like patches (`light_polygons`); the radiance `D` each patch reflects of the
   other lights (point, sphere, disk, dome, ...) comes first (`first_shot`).
3. **Progressive refinement** (`shooting`): the patches of most unshot power shoot, a batch
   per pass, until the unshot power is below a fraction `tol` of the sources' (the residual
   is reported); `max_depth` counts bounces as a path tracer does.
4. **Form factors** (`form_factors`): for each pass's shooters that are new, in one batched
   query, the closed-form point-to-polygon factor from every receiver's centroid times a
   visibility fraction from a few shadow rays through the scene's ray engine (Embree on the
   CPU), so that only visibility carries noise.
5. **Image** (`integrator`): at each camera ray's first hit, the vertex values (patch values
   averaged at the vertices they share) interpolated across the patch (`"gouraud"`, the
   default) or the patch's own value (`"flat"`).

Non-Lambertian lobes of materials are dropped (their Lambertian part alone is used;
`diffuse_scene` makes the same scene for the path tracer and Mitsuba), and named in the
integrator's `warnings`. Textured materials (`renderer.textures`) take the mean of each
texture, and their cut-outs are opaque (warned): a patch has one reflectance.

```python
from renderer.integrators.radiosity import RadiosityIntegrator, solve_scene
solution = solve_scene(scene, tree)                 # default patch budget, tol 1e-3
solution.residual, solution.times                   # unshot power left; seconds per stage
integrator = RadiosityIntegrator.from_solution(scene, tree, solution.patches,
                                               solution.radiance)
```
"""

from __future__ import annotations

import os
import time
from typing import NamedTuple

import jax
import numpy as np

from common.progress import progress_bar
from renderer import trace
from renderer.integrators.radiosity.first_shot import LIGHT_SAMPLES, direct_radiance
from renderer.integrators.radiosity.form_factors import (
    DEFAULT_RAYS,
    FINE_FORM_FACTOR,
    RAYS_PER_QUERY,
    FormFactorColumns,
    form_factor_matrix,
)
from renderer.integrators.radiosity.integrator import (
    RADIOSITY_SHADINGS,
    RadiosityIntegrator,
    vertex_radiance,
)
from renderer.integrators.radiosity.patches import (
    DEFAULT_PATCH_BUDGET,
    LightPolygons,
    Patches,
    default_max_edge,
    diffuse_albedo,
    diffuse_scene,
    light_polygons,
    make_patches,
    patch_count,
)
from renderer.integrators.radiosity.shooting import DEFAULT_TOL, Shooting, shoot
from renderer.lights import LightSet
from renderer.scene import Scene
from renderer.trace import embree
from renderer.trace.accel import BACKEND_ENV

__all__ = [
    "DEFAULT_PATCH_BUDGET",
    "DEFAULT_RAYS",
    "DEFAULT_TOL",
    "FINE_FORM_FACTOR",
    "LIGHT_SAMPLES",
    "RADIOSITY_SHADINGS",
    "RAYS_PER_QUERY",
    "FormFactorColumns",
    "LightPolygons",
    "Patches",
    "RadiosityIntegrator",
    "RadiositySolution",
    "Shooting",
    "default_max_edge",
    "diffuse_albedo",
    "diffuse_scene",
    "direct_radiance",
    "form_factor_matrix",
    "light_polygons",
    "make_patches",
    "patch_count",
    "shoot",
    "solve_scene",
    "vertex_radiance",
    "visibility_engine",
]


class RadiositySolution(NamedTuple):
    """What `solve_scene` computes.

    - `patches`, their `radiance (P, 3)` float32.
    - `passes` (shooting passes), `residual` (unshot power over the sources' power at the
      end), `queries` (batched form-factor queries).
    - `warnings`: the lobes and textures radiosity does not represent.
    - `times`: seconds of `patches`, `first_shot` (its compile included), `form_factors`
      (the queries), `compile` (of the form-factor kernel) and `solve` (the shooting
      arithmetic, without the queries).
    """

    patches: Patches
    radiance: np.ndarray
    passes: int
    residual: float
    queries: int
    warnings: tuple[str, ...]
    times: dict


def visibility_engine(scene: Scene, tree):
    """The ray engine of the form factors' and the first shot's shadow rays: `tree`, or
    Embree in its place where `tree` is the all-triangles kernel that `renderer.trace.build`
    chooses for small scenes (right for camera rays, which are coherent; the form factors'
    millions of incoherent shadow rays gain from Embree's hierarchy, `docs/benchmarks.md`)
    and Embree runs here,
    unless `BRDF_TRACE_BACKEND` names the engine."""
    if (tree.backend != "all" or os.environ.get(BACKEND_ENV)
            or jax.default_backend() != "cpu" or not embree.available()):
        return tree
    return trace.build(scene.geometry, backend="embree")


def solve_scene(scene: Scene, tree, *, max_edge: float | None = None,
                rays: int = DEFAULT_RAYS, light_samples: int = LIGHT_SAMPLES,
                bounces: int | None = None, tol: float = DEFAULT_TOL, seed: int = 0,
                progress: bool = False) -> RadiositySolution:
    """Patches, the first shot of the lights that are not patches, and progressive
    refinement with form factors computed as it needs them (module docstring, steps 1-4).

    **Arguments:**

    - `scene`, `tree`: the scene (its materials' Lambertian parts are used) and its ray
      engine (`visibility_engine` may trace the shadow rays with another).
    - `max_edge`: longest patch edge, metres; default: `DEFAULT_PATCH_BUDGET` patches.
    - `rays`: shadow rays per receiver and shooter (a square).
    - `light_samples`: points and light samples per patch and light type (a square).
    - `bounces`: diffuse bounces (`max_depth - 1`); None: shoot until `tol`.
    - `tol`: the stopping rule (fraction of the sources' power left unshot).
    - `seed`: of the shadow rays and light samples; `progress`: the stages' progress.
    """
    if scene.geometry.num_triangles == 0:
        raise ValueError("mode radiosity solves for the light on triangles and the scene has "
                         "none (its lights alone render in mode direct)")
    warnings = diffuse_scene(scene)[1]
    lights = LightSet.from_scene(scene)
    tree = visibility_engine(scene, tree)
    if max_edge is None:
        max_edge = default_max_edge(scene)
    times, start = {}, time.perf_counter()
    patches = make_patches(scene, max_edge)
    times["patches"] = time.perf_counter() - start
    polygons = light_polygons(scene, max_edge)
    start = time.perf_counter()
    direct = direct_radiance(tree, lights, patches, samples=light_samples, seed=seed + 1,
                             shot=polygons.kinds)
    times["first_shot"] = time.perf_counter() - start
    columns = FormFactorColumns(tree, patches, lights=lights, polygons=polygons, rays=rays,
                                seed=seed)
    start = time.perf_counter()
    with progress_bar(desc="radiosity passes", unit="passes", enabled=progress) as bar:
        solution = shoot(columns, direct, tol=tol, bounces=bounces, on_pass=bar.update)
    total = time.perf_counter() - start
    times["form_factors"] = columns.query_s
    times["compile"] = columns.compile_s
    times["solve"] = total - columns.query_s - columns.compile_s
    return RadiositySolution(patches, solution.radiance, solution.passes, solution.residual,
                             columns.queries, warnings, times)
