"""Paired renders of model sets: one compiled kernel per mode, batches of common seeds.

`PairedRenders` renders a scene with any assignment of models to its materials (a **model
set**) in any mode, batch by batch. Batch `b` of every set uses the seed `batch_seed(seed,
b)`, so two sets rendered in the same batch share camera rays and the random numbers of
every path vertex (`renderer.trace.rng.vertex_uniform`): their difference is the
difference of the materials, with little noise (`renderer.statistics.errors`). Every set is
rendered through the scene's `MaterialLayout` (the union of the model signatures of all
sets), so each mode compiles once for the whole comparison; the compile count and seconds
are kept per mode. Images are kept in memory (and, with a cache, on disk) by the content
key of their render, so a set is rendered at most once per batch.

**Shared samples** (`share_samples`, the default): every set is rendered with the ground
truths as its sampling proposal (`renderer.scene.Scene.proposal`): at every path vertex the
truth and a candidate draw the same direction from the truth's sampler, and each weighs it
by its own BRDF value over that sampler's pdf
(`renderer.integrators.materials.MaterialDispatch.sample`, the detached sampling that the
image fits use). Paired paths then differ only in their BRDF values, however differently
the two models would sample (a tabulated truth and an analytic candidate); the estimate
stays unbiased wherever the truth's sampler covers the candidate's hemisphere, which every
model's sampler does. Russian roulette still decides on each path's own throughput.

Each batch is a unit of work (`renderer.compare.units`): `prefetch` runs many at once, in
this process or on a Dask cluster (`common.units.Runner`), and `batches` reads them back.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence

import numpy as np

from brdf import AbstractBRDF
from common.content_cache import Cache
from common.units import Runner, Unit
from renderer.compare import units
from renderer.rendering import RenderOptions
from renderer.scene import Scene

GLOBAL_MODE = "path"
COMPARISON_MODES = ("opengl", "direct", "direct+shadows", GLOBAL_MODE)
"""The comparison's modes (not `renderer.rendering.MODES`, the integrators by name):
`direct+shadows` is `direct` with shadow rays."""


def rounds(batches: int, max_batches: int):
    """The batch counts of adaptive rounds: `batches`, `2 batches`, ... up to `max_batches`
    (the first round always comes); the caller stops early once nothing is undecided."""
    count = batches
    while True:
        yield count
        if count + batches > max_batches:
            return
        count += batches


def batch_seed(seed: int, batch: int) -> int:
    """The render seed of batch `batch` of a comparison seeded `seed`."""
    return seed + 1009 * batch


def render_options(mode: str, *, width: int, height: int, spp: int, seed: int,
                   max_depth: int) -> RenderOptions:
    """The `RenderOptions` of a comparison mode (`COMPARISON_MODES`)."""
    if mode not in COMPARISON_MODES:
        raise ValueError(f"unknown mode {mode!r}; known: {', '.join(COMPARISON_MODES)}")
    base = dict(width=width, height=height, spp=spp, seed=seed, progress=False)
    if mode == "direct+shadows":
        return RenderOptions(mode="direct", shadows=True, **base)
    if mode == GLOBAL_MODE:
        return RenderOptions(mode="path", max_depth=max_depth, **base)
    return RenderOptions(mode=mode, **base)


@dataclasses.dataclass
class ModeCost:
    """What one mode cost over a whole comparison: kernels `compiles` and their
    `compile_s`, `render_s` and the `renders` made (on a cluster: summed over the workers,
    each of which compiles once), `nonfinite` samples dropped, and the renders read back
    from the cache (`cached`)."""

    compiles: int = 0
    compile_s: float = 0.0
    render_s: float = 0.0
    renders: int = 0
    nonfinite: int = 0
    cached: int = 0


class RenderFailed(RuntimeError):
    """A render unit failed (after its retries on a cluster); the message names the mode,
    the model set, the batch and the error."""


class PairedRenders:
    """Batches of renders of model sets (module docstring).

    **Arguments:**

    - `scene`: the scene with its ground truths and the `layout` of every set to render.
    - `tree`: its BVH.
    - `width`, `height`, `spp_per_batch`, `seed`, `max_depth`: the renders.
    - `runner`: where the renders run (`common.units.Runner`; default: this process).
    - `cache`: where each batch's image is kept as it finishes (`renders/<key>.npz`, the
      render unit's content key), and read back from; None: in memory only.
    - `scene_key`: a key of where the scene came from (the stage fingerprint), part of every
      render's key.
    - `share_samples`: draw every set's directions from the ground truths' samplers
      (module docstring); False: each material samples by its own model.
    """

    def __init__(self, scene: Scene, tree, *, width: int, height: int,
                 spp_per_batch: int, seed: int, max_depth: int, runner: Runner | None = None,
                 cache: Cache | None = None, scene_key: str = "", share_samples: bool = True):
        if scene.layout is None:
            raise ValueError("PairedRenders needs a scene with the layout of every model set")
        if share_samples:
            scene = dataclasses.replace(scene, proposal=tuple(r.model for r in scene.materials))
        self.scene, self.tree = scene, tree
        self.width, self.height = width, height
        self.spp_per_batch, self.seed, self.max_depth = spp_per_batch, seed, max_depth
        self.runner = runner or Runner()
        self.cache = cache
        self.geometry = units.geometry_key(scene)
        self.input = units.scene_input(scene, scene_key, self.geometry)
        units.remember(self.geometry, tree)
        self.costs: dict[str, ModeCost] = {}
        self._images: dict[str, np.ndarray] = {}
        self._seconds: dict[str, float] = {}
        self._failed: dict[str, str] = {}

    def _unit(self, mode: str, name: str, models: Mapping[str, AbstractBRDF], b: int) -> Unit:
        options = render_options(mode, width=self.width, height=self.height,
                                 spp=self.spp_per_batch, seed=batch_seed(self.seed, b),
                                 max_depth=self.max_depth)
        return units.unit_for(self.input, self.geometry, models, options,
                              f"{mode} / {name}, batch {b}")

    def prefetch(self, wanted: Sequence[tuple[str, str, Mapping[str, AbstractBRDF], int]]):
        """Render every batch of `wanted` (`(mode, set name, models, count)` each, as
        `batches` takes them) not yet at hand, all at once: from the cache, else as units of
        `runner`. A unit that fails is remembered (`batches` raises `RenderFailed` for it)."""
        todo = []
        for mode, name, models, count in wanted:
            for b in range(count):
                unit = self._unit(mode, name, models, b)
                if unit.key in self._images or unit.key in self._failed:
                    continue
                stored = None if self.cache is None else self.cache.load_arrays(
                    "renders", unit.key)
                if stored is not None and stored["image"].shape == (self.height, self.width, 3):
                    self._images[unit.key] = stored["image"]
                    self._seconds[unit.key] = float(stored["render_s"])
                    self.costs.setdefault(mode, ModeCost()).cached += 1
                else:
                    todo.append((mode, unit))
        modes = {unit.key: mode for mode, unit in todo}

        def keep(unit: Unit, value: dict) -> None:
            if self.cache is not None:
                self.cache.store_arrays("renders", unit.key, image=value["image"],
                                        render_s=np.float64(value["render_s"]))
            cost = self.costs.setdefault(modes[unit.key], ModeCost())
            cost.compiles += value["compiles"]
            cost.compile_s += value["compile_s"]
            cost.render_s += value["render_s"]
            cost.renders += 1
            cost.nonfinite += value["nonfinite"]
            self._images[unit.key] = value["image"]
            self._seconds[unit.key] = value["render_s"]

        for outcome in self.runner.run([u for _, u in todo], on_result=keep, desc="renders"):
            if not outcome.ok:
                self._failed[outcome.unit.key] = f"{outcome.unit.label}: {outcome.error}"

    def batches(self, mode: str, name: str, models: Mapping[str, AbstractBRDF],
                count: int) -> np.ndarray:
        """Batches `0 .. count - 1` of the set `name` (its `models` by material name; the
        others keep their ground truth) in `mode`, `(count, H, W, 3)`. Raises
        `RenderFailed` when one of them failed."""
        self.prefetch([(mode, name, models, count)])
        keys = [self._unit(mode, name, models, b).key for b in range(count)]
        failed = [self._failed[k] for k in keys if k in self._failed]
        if failed:
            raise RenderFailed("; ".join(failed))
        return np.stack([self._images[k] for k in keys])

    def seconds(self, mode: str, name: str, models: Mapping[str, AbstractBRDF],
                count: int) -> float:
        """The render seconds of those batches (where they ran, or when they were cached)."""
        return sum(self._seconds.get(self._unit(mode, name, models, b).key, 0.0)
                   for b in range(count))
