"""The differentiable objective of an image fit: the unknowns and the pixel residuals.

**Unknowns** (`Unknowns`): one flat vector `y` of unconstrained coordinates, the
parameters of each fitted material's registry model (`fitting.parametrize.Parametrization`:
log coordinates for roughness, logistic ones for reflectances) in the order the materials
were named, then optionally one log intensity scale per light prim (a nuisance parameter:
`s = exp(y)` multiplies the light's emitted radiance, `renderer.scene`'s `radiance`,
`intensity` or `irradiance`; emissive triangles cannot be scaled).

**Residuals.** The image is cut into bands of rows (`renderer.rendering.chunking`, with a
budget of camera samples shared by the `P + 1` values that forward mode carries), each
band rendered with all its samples per pixel (one or more passes, summed), so that a
band's residuals are complete pixels: `fitting.lm` accumulates `JᵀJ` and `Jᵀr` band by band
and never holds the `(pixels, P)` Jacobian. A pixel `j` with value `m_j`, target `d_j`
and weight `w_j` (the mask, 0 outside it) contributes, per channel,

| loss | residual `r` | `Σ r²` |
| --- | --- | --- |
| `rel` | `√w (m - d) / √(Σ w d²)` | relative squared L2 |
| `log` | `√w (log(1 + m) - log(1 + d)) / √(3 Σ w)` | mean squared difference of `log(1 + L)`: the dynamic range of highlights compressed |
| `l2` | `√w (m - d) / √(3 Σ w)` | mean squared difference |

(`fitting.losses` with `cos θ = 1`: `rel`, `log` and `l2cos`).

**Random numbers.** Band `b`, pass `k` of every evaluation uses the key
`renderer.rendering.chunk_key(PRNGKey(seed), b, k)`, the key `render` gives that chunk, and
the integrators draw their numbers per camera sample and depth
(`renderer.trace.rng.vertex_uniform`): within a solve the objective is a deterministic,
smooth-almost-everywhere function of `y`, and `render` of the fitted scene with the same
seed, spp and `chunk_samples` reproduces the last evaluation's image.

**Derivatives** are forward mode through the whole render (`jax.linearize` in `fitting.lm`,
one tangent per parameter), with the integrators' detached sampling
(`renderer.integrators.materials`): the directions sampled from a BRDF and their densities,
the MIS weights and Russian roulette's survival probability carry no derivative, so each
path vertex contributes `∂f_θ(wi, wo) cos θi / pdf`, an unbiased estimate of the derivative
of the expected image. No ray moves when `θ` changes, so no visibility boundary moves with
the parameters either, and derivatives in BRDF parameters need no edge sampling (the
boundary terms of Loubet et al. 2019 or Bangaru et al. 2020 arise from parameters that move
silhouettes and shadow edges: geometry, emitter positions). Not handled: geometry, camera
and emitter positions (no derivative at all: the ray queries have zero tangents,
`renderer.trace.embree`), textures (the material table holds one parameter set per
material), emissive materials (their emission is not an unknown).

**Sampling with a fixed proposal.** Within a solve, BRDF sampling draws its directions from
the fitted materials' models at a fixed point `proposal` of the unknowns
(`renderer.integrators.materials.MaterialDispatch.proposal`), and weighs each sample by the
model at `y`: `f_y(wi, wo) cos θi / pdf_proposal(wi)`, importance sampling with a fixed
density, unbiased for every `y`. With fixed random numbers the objective is then a smooth
function of `y` whose exact derivative is the detached one, so the solver's model of the
objective is consistent with it (sampling from the current parameters instead would make
the value jump where a sampled ray moves across an edge, while the Jacobian ignores the
jumps). The estimate's variance grows as `y` leaves `proposal`; `renderer.inverse.solve`
solves again from the optimum with the proposal moved there. Russian roulette decides on
the throughput at `y`, so where it acts (paths longer than `rr_depth`) the objective
jumps when a decision flips; fits keep `max_depth` at most `rr_depth` to avoid it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from brdf import AbstractBRDF, AbstractMicrofacet, BlinnPhong, Lambertian, Phong, get_model
from fitting.losses import loss as loss_value
from fitting.losses import loss_weights, transform, weighted_residuals
from fitting.parametrize import Parametrization
from renderer import trace
from renderer.rendering import MODES, RenderOptions, band_camera, chunk_key, chunking, sample_sums
from renderer.scene import Camera, Lights, MaterialLayout, Scene

IMAGE_LOSSES = ("rel", "log", "l2")
FITTING_LOSS = {"rel": "rel", "log": "log", "l2": "l2cos"}
"""The `fitting.losses` loss that each image loss is (with `cos θ = 1`)."""

LIGHT_EMISSION = {"point": ("intensity",), "sphere": ("radiance",), "rect": ("radiance",),
                  "disk": ("radiance",), "cylinder": ("radiance",),
                  "distant": ("radiance", "irradiance"), "dome": ("radiance",)}
"""The fields of each light table that a light's intensity scale multiplies."""

_SPECULAR = (AbstractMicrofacet, Phong, BlinnPhong)



# -------------------------------------------------------------------------------------------
# the unknowns
# -------------------------------------------------------------------------------------------


def find_material(scene: Scene, path: str) -> int:
    """The row of the material table named `path` (a material prim path); `ValueError`
    listing the scene's materials when there is none."""
    for index, record in enumerate(scene.materials):
        if record.name == path:
            return index
    known = ", ".join(r.name for r in scene.materials) or "none"
    raise ValueError(f"{scene.info.path}: no material {path!r}; the scene's materials: {known}")


def lobe_kinds(model: AbstractBRDF) -> set[str]:
    """The kinds of lobe a model has: `diffuse` (a Lambertian of nonzero albedo) and
    `specular` (a microfacet, Phong or Blinn-Phong lobe)."""
    kinds = set()
    for lobe in getattr(model, "lobes", (model,)):
        if isinstance(lobe, Lambertian) and np.any(np.asarray(lobe.albedo) > 0):
            kinds.add("diffuse")
        elif isinstance(lobe, _SPECULAR):
            kinds.add("specular")
    return kinds


def material_lobes(record) -> AbstractBRDF:
    """The model whose lobes a fit to `record` must cover: its ground truth where the stage
    gives one (`MaterialRecord.mitsuba`, the material the target shows when it is Mitsuba's
    render), else the model the scene renders it with."""
    if record.mitsuba is not None:
        from brdf.mitsuba.interop import from_native_dict

        truth = from_native_dict(dict(record.mitsuba))
        if truth is not None:
            return truth
    return record.model


def check_model_fits(name: str, model: AbstractBRDF, model_name: str) -> None:
    """`ValueError` when the registry model `model_name` lacks a kind of lobe that the
    material `name` (`model`: `material_lobes`) has: a model may add lobes, not drop them
    (a Lambertian fit to a metal, or a conductor fit to a diffuse wall, is a typo, not a
    question; which of the models that can hold a material it needs is the selection's
    question, `renderer.compare`)."""
    spec = get_model(model_name)
    has = lobe_kinds(spec(**spec.defaults()))
    missing = lobe_kinds(model) - has
    if missing:
        lobes = " + ".join(type(lobe).__name__ for lobe in getattr(model, "lobes", (model,)))
        kinds = " and a ".join(sorted(missing))
        suggest = _SUGGEST[frozenset(missing | has)]
        raise ValueError(f"model {model_name!r} does not fit material {name}: the material has "
                         f"a {kinds} lobe ({lobes}), the model none; choose a model with "
                         f"{'both' if len(missing) > 1 else 'one'}, e.g. {suggest}")


_SUGGEST = {frozenset({"diffuse"}): "lambert", frozenset({"specular"}): "ggx-conductor or ggx",
            frozenset({"diffuse", "specular"}): "ggx+lambert"}


@dataclasses.dataclass(frozen=True)
class LightUnknown:
    """One light prim whose intensity scale is fitted: its `path` and its rows
    `(kind, row)` in the scene's light tables."""

    path: str
    rows: tuple[tuple[str, int], ...]


def find_light(scene: Scene, path: str) -> LightUnknown:
    """The rows of the light prim `path`; `ValueError` listing the scene's lights (emissive
    triangles cannot be scaled: their emission belongs to a material)."""
    rows = tuple((kind, row) for kind in LIGHT_EMISSION
                 for row, name in enumerate(scene.light_names.get(kind, ())) if name == path)
    if not rows:
        known = ", ".join(dict.fromkeys(n for k in LIGHT_EMISSION
                                        for n in scene.light_names.get(k, ()))) or "none"
        raise ValueError(f"{scene.info.path}: no light {path!r} to scale (emissive materials "
                         f"cannot be); the scene's lights: {known}")
    return LightUnknown(path, rows)


@dataclasses.dataclass(frozen=True)
class Unknowns:
    """What a fit solves for (module docstring): the materials (`rows` of the material
    table, their `names` and each one's `Parametrization`) and the `lights` whose intensity
    scale is a nuisance parameter."""

    rows: tuple[int, ...]
    names: tuple[str, ...]
    params: tuple[Parametrization, ...]
    lights: tuple[LightUnknown, ...] = ()

    @classmethod
    def of(cls, scene: Scene, materials: Sequence[str], models: Sequence[str],
           lights: Sequence[str] = ()) -> Unknowns:
        """The unknowns of fitting `models` (one for every material, or one per material)
        to the `materials` (prim paths) of `scene`, with the intensity scales of `lights`
        (prim paths). `ValueError` for an unknown material or light, a repeated one, a model
        count that matches neither, an unknown model, or a model lacking one of the
        material's lobes (`check_model_fits`)."""
        materials, models = list(materials), list(models)
        if not materials:
            raise ValueError("name at least one material to fit")
        if len(models) == 1:
            models = models * len(materials)
        if len(models) != len(materials):
            raise ValueError(f"{len(models)} models for {len(materials)} materials: give one "
                             "model for all, or one per material in the same order")
        for kind, names in (("material", materials), ("light", list(lights))):
            repeated = sorted({n for n in names if names.count(n) > 1})
            if repeated:
                raise ValueError(f"{kind} {', '.join(repeated)} named more than once")
        rows = tuple(find_material(scene, m) for m in materials)
        params = []
        for row, model in zip(rows, models, strict=True):
            record = scene.materials[row]
            if record.emissive:
                raise ValueError(f"material {record.name} emits light; its emission cannot "
                                 "be fitted")
            check_model_fits(record.name, material_lobes(record), model)
            params.append(Parametrization.of(model))
        return cls(rows, tuple(materials), tuple(params),
                   tuple(find_light(scene, p) for p in lights))

    @property
    def size(self) -> int:
        """`P`, the length of `y`."""
        return sum(p.size for p in self.params) + len(self.lights)

    def blocks(self) -> list[slice]:
        """The slice of `y` of each material, then one for the light scales."""
        out, start = [], 0
        for size in [p.size for p in self.params] + [len(self.lights)]:
            out.append(slice(start, start + size))
            start += size
        return out

    def initial(self, init: Mapping[str, Mapping] | None = None) -> np.ndarray:
        """The starting point `y0` (float32): each model's defaults, overridden by
        `init[material]` (natural values by parameter name), and light scales 1."""
        init = init or {}
        unknown = sorted(set(init) - set(self.names))
        if unknown:
            raise ValueError(f"starting values for {', '.join(unknown)}, which are not fitted")
        parts = [p.pack({**p.spec.defaults(), **init.get(name, {})})
                 for name, p in zip(self.names, self.params, strict=True)]
        return np.concatenate(parts + [np.zeros(len(self.lights))]).astype(np.float32)

    def models(self, y) -> list[AbstractBRDF]:
        """The fitted materials' `brdf` models at `y` (traceable)."""
        return [p.build(y[s]) for p, s in zip(self.params, self.blocks(), strict=False)]

    def light_scales(self, y):
        """The light intensity scales `(L,)` at `y` (traceable)."""
        return jnp.exp(y[self.blocks()[-1]])

    def natural(self, y):
        """Every unknown's natural value `(P,)` (traceable, not clipped)."""
        parts = [p.natural(y[s]) for p, s in zip(self.params, self.blocks(), strict=False)]
        return jnp.concatenate(parts + [self.light_scales(y)])

    def clipped_natural(self, y):
        """`natural(y)` with the model parameters clipped into their domains, as a fit
        reports them (traceable)."""
        parts = [p.clipped_natural(y[s])
                 for p, s in zip(self.params, self.blocks(), strict=False)]
        return jnp.concatenate(parts + [self.light_scales(y)])

    def saturated(self, y) -> np.ndarray:
        """Which entries of `y (P,)` sit on a bound of their model parameter's box (within
        1 % of its width; `fitting.parametrize.Parametrization.on_bound`), where their
        gradient vanishes; light scales never do."""
        y = np.asarray(y)
        out = np.zeros(self.size, bool)
        for p, s in zip(self.params, self.blocks(), strict=False):
            lo, hi = p.box()
            tol = 0.01 * (hi - lo)
            out[s] = (y[s] <= lo + tol) | (y[s] >= hi - tol)
        return out

    def signature(self) -> tuple:
        """What a compiled objective depends on in the unknowns."""
        return (self.rows, tuple(p.spec.name for p in self.params),
                tuple(light.rows for light in self.lights))


def scale_lights(tables: Lights, lights: Sequence[LightUnknown], scales) -> Lights:
    """`tables` with the emission of each light of `lights` multiplied by its scale
    (`scales (L,)`; traceable, or NumPy on the host)."""
    if not lights:
        return tables
    for kind in LIGHT_EMISSION:
        count = tables.count(kind)
        if not count:
            continue
        factor = jnp.ones(count, jnp.float32)
        for index, light in enumerate(lights):
            for k, row in light.rows:
                if k == kind:
                    factor = factor.at[row].set(scales[index])
        table = getattr(tables, kind)
        for field in LIGHT_EMISSION[kind]:
            value = getattr(table, field)
            table = eqx.tree_at(lambda t, f=field: getattr(t, f), table,
                                value * factor.reshape((-1,) + (1,) * (value.ndim - 1)))
        tables = eqx.tree_at(lambda t, k=kind: getattr(t, k), tables, table)
    return tables


def with_unknowns(scene: Scene, unknowns: Unknowns, models: Sequence[AbstractBRDF],
                  scales=None) -> Scene:
    """`scene` with the fitted materials' `models` and the lights scaled by `scales`."""
    records = list(scene.materials)
    for row, model in zip(unknowns.rows, models, strict=True):
        records[row] = dataclasses.replace(records[row], model=model)
    lights = scene.lights if scales is None else scale_lights(
        scene.lights, unknowns.lights, np.asarray(scales, np.float32))
    return dataclasses.replace(scene, materials=tuple(records), lights=lights, layout=None)


# -------------------------------------------------------------------------------------------
# the objective
# -------------------------------------------------------------------------------------------


def image_losses(image, target, weight) -> dict[str, float]:
    """Every loss of `IMAGE_LOSSES` of `image` against `target` (both `(H, W, 3)`) with
    pixel weights `weight (H, W)` (module docstring)."""
    m = jnp.asarray(np.asarray(image, np.float32).reshape(-1, 3))
    d = jnp.asarray(np.asarray(target, np.float32).reshape(-1, 3))
    w = jnp.asarray(np.asarray(weight, np.float32).ravel())
    ones = jnp.ones(w.shape, jnp.float32)
    return {name: float(loss_value(FITTING_LOSS[name], m, d, ones, w)) for name in IMAGE_LOSSES}


class Bands(NamedTuple):
    """The per-band data of an objective (leading axis: the band): its `index`, each band's
    `camera` (`renderer.rendering.band_camera`), the `keys (B, passes, 2)` of its passes, the
    loss-transformed `target (B, rows · W, 3)` and the loss weights `weight (B, rows · W)`
    (0 outside the mask and on rows past the image's bottom)."""

    index: jax.Array
    camera: Camera
    keys: jax.Array
    target: jax.Array
    weight: jax.Array


@dataclasses.dataclass(frozen=True, eq=False)
class ImageObjective:
    """Pixel residuals of a scene's render against a target, in the unknowns (module
    docstring). Built by `ImageObjective.build`; `residuals(dyn, y, proposal, band)` is the
    function `fitting.lm.least_squares` minimises over `y`, with `dyn` the integrator's
    arrays (an argument, so that one compiled solve serves every scene of the same
    structure) and `proposal` the point whose models the BRDF sampling draws from, held
    fixed within a solve."""

    unknowns: Unknowns
    scene: Scene
    static: Any
    dyn: Any
    slots: tuple[tuple[int, int], ...]
    loss: str
    width: int
    height: int
    rows: int
    samples: int
    spp: int
    bands: Bands
    options: RenderOptions

    @classmethod
    def build(cls, scene: Scene, unknowns: Unknowns, target, weight, *, options: RenderOptions,
              loss: str, y0, tree=None) -> ImageObjective:
        """The objective of `scene` against `target (H, W, 3)` with pixel weights
        `weight (H, W)`, rendered as `options` say (mode, spp, seed, `chunk_samples`: the
        budget of camera samples per band and pass, shared by the `P + 1` forward-mode
        values), starting at `y0`."""
        if loss not in IMAGE_LOSSES:
            raise ValueError(f"unknown loss {loss!r}; known: {', '.join(IMAGE_LOSSES)}")
        target = np.asarray(target, np.float32)
        weight = np.asarray(weight, np.float32)
        height, width = target.shape[:2]
        start = with_unknowns(scene, unknowns, unknowns.models(jnp.asarray(y0)))
        layout = MaterialLayout.of([[r.model for r in start.materials]])
        start = dataclasses.replace(start, layout=layout)
        if tree is None:
            tree = trace.build(start.geometry)
        integrator = MODES[options.mode](start, options, tree)
        dyn, static = eqx.partition(integrator, eqx.is_array)
        _, group_of, slot_of = layout.stack([r.model for r in start.materials])
        slots = tuple((int(group_of[r]), int(slot_of[r])) for r in unknowns.rows)
        budget = max(options.chunk_samples // (unknowns.size + 1), width)
        rows, samples = chunking(width, height, options.spp, budget)
        count = -(-height // rows)
        name = FITTING_LOSS[loss]
        pixels = target.reshape(-1, 3)
        lw = np.asarray(loss_weights(name, jnp.asarray(pixels), jnp.asarray(weight.ravel())))
        t = np.asarray(transform(name, jnp.asarray(pixels), jnp.ones(len(pixels))))
        pad = count * rows - height

        def banded(a):
            a = a.reshape((height, width) + a.shape[1:])
            a = np.concatenate([a, np.zeros((pad,) + a.shape[1:], a.dtype)])
            return a.reshape((count, rows * width) + a.shape[2:])

        base = jax.random.PRNGKey(options.seed)
        passes = options.spp // samples
        keys = np.stack([np.stack([np.asarray(chunk_key(base, b, k)) for k in range(passes)])
                         for b in range(count)])
        cameras = [band_camera(start.camera, width, height, b * rows, rows)
                   for b in range(count)]
        camera = jax.tree.map(lambda *a: np.stack([np.asarray(x) for x in a]), *cameras)
        bands = Bands(np.arange(count, dtype=np.int32), camera, keys, banded(t).astype(np.float32), banded(lw).astype(np.float32))
        return cls(unknowns, start, static, dyn, slots, loss, width, height, rows, samples,
                   options.spp, bands, options)

    def signature(self) -> tuple:
        """What a compiled solve of this objective depends on (not the values)."""
        leaves, treedef = jax.tree.flatten(eqx.combine(self.dyn, self.static))
        shapes = tuple((x.shape, str(x.dtype)) if eqx.is_array(x) else x for x in leaves)
        band_shapes = tuple((np.shape(x), str(np.asarray(x).dtype))
                            for x in jax.tree.leaves(self.bands))
        return (treedef, shapes, self.unknowns.signature(), self.slots, self.loss,
                self.width, self.rows, self.samples, self.spp, band_shapes)

    def _stacked(self, models, y):
        """`models` (the stacked table) with each fitted material's model at `y` written into
        its slot."""
        stacked = list(models)
        for (group, slot), model in zip(self.slots, self.unknowns.models(y), strict=True):
            stacked[group] = jax.tree.map(lambda leaf, new, s=slot: leaf.at[s].set(new),
                                          stacked[group], model)
        return tuple(stacked)

    def integrator_at(self, dyn, y, proposal):
        """The integrator with the unknowns at `y`, BRDF sampling drawing from the fitted
        materials' models at `proposal` (a point of the same unknowns, held fixed: see the
        module docstring), and the lights scaled (traceable)."""
        integrator = eqx.combine(dyn, self.static)
        models = integrator.materials.models
        integrator = eqx.tree_at(
            lambda i: (i.materials.models, i.materials.proposal), integrator,
            (self._stacked(models, y), self._stacked(models, jax.lax.stop_gradient(proposal))),
            is_leaf=lambda x: x is None)
        if self.unknowns.lights:
            tables = scale_lights(integrator.lights.tables, self.unknowns.lights,
                                  self.unknowns.light_scales(y))
            integrator = eqx.tree_at(lambda i: i.lights.tables, integrator, tables)
        return integrator

    def band_image(self, dyn, y, proposal, band: Bands):
        """The mean radiance `(rows · W, 3)` of one band at `y`, sampled with the proposal
        `proposal` (traceable)."""
        integrator = self.integrator_at(dyn, y, proposal)

        def one_pass(total, key):
            sums = sample_sums(integrator, band.camera, key, self.width, self.rows,
                               self.samples)
            return total + sums[0], None

        zero = jnp.zeros((self.rows, self.width, 3), jnp.float32)
        total, _ = jax.lax.scan(one_pass, zero, band.keys)
        return (total / self.spp).reshape(-1, 3)

    def residuals(self, dyn, y, proposal, band: Bands):
        """The residuals `(rows · W · 3,)` of one band (module docstring; traceable)."""
        image = self.band_image(dyn, y, proposal, band)
        name = FITTING_LOSS[self.loss]
        model_t = transform(name, image, jnp.ones(image.shape[:1], image.dtype))
        return weighted_residuals(model_t, band.target, band.weight)
