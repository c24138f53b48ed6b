"""The material dispatch table: BRDF evaluation and sampling by material row, in JAX.

The table holds one stacked `brdf` model per group of the scene's `MaterialLayout`
(`renderer.scene`): the model signatures the kernel is compiled for, with a slot per
material that may take each. A call evaluates each group's model on every shading point,
with that group's parameters gathered per point (`slot_of`; a group whose models hold
large arrays, a `Tabulated` measurement, is evaluated once per member instead,
`LARGE_MEMBER_ELEMENTS`), then keeps the group's result where the point's material belongs
to it (`group_of`; a `where` per group). Which material
holds which model is data (`group_of`, `slot_of` and the stacked parameters), so a
comparison that swaps models within one layout runs one compiled kernel. A `lax.switch` on
the group index would lower to the same selects under `vmap`; the cost grows with the
number of signatures in the layout (usually one to four), not with the number of materials.

**Textures** (`renderer.textures`). Where the scene has textured materials, the table also
holds their `TextureSet`, and a shading point carries its material inputs: `shade(surf)`
evaluates the textures at the point's uv once (`Surface.inputs`) and applies the normal
map; `eval`, `pdf` and `sample` given that `Surface` (instead of bare material rows) then
evaluate, for the groups whose signature is a UsdPreviewSurface's with every lobe kept
(`brdf.surfaces.preview.to_brdf(all_lobes=True)`), the model of the point's inputs
(`brdf.surfaces.preview.lobe_parameters`) where the point's material renders with its
textures (`TextureSet.textured`). Which groups can be textured depends on the layout and
the scene's textures only, so an assignment that replaces a textured material by a fitted
model runs the same kernel; a scene without textures compiles exactly the table above.

**Normal maps.** The tangent-space normal `n_t = normal` input (in [-1, 1]) is
`normalize(n_t.x T + n_t.y B + n_t.z N)` with `N` the interpolated shading normal, `T` the
triangle's `dp/du` made orthogonal to `N`, and `B = ± N × T` with the sign of `dp/dv`
(so that mirrored uv layouts are handled; an arbitrary tangent where the uv are
degenerate). Mitsuba's `normalmap` takes `B = N × T` always, which is the same on uv
layouts that are not mirrored.

Directions are in the local shading frame (DESIGN.md: normal `+z`, `wi` towards the light,
`wo` towards the viewer); values are BRDF values without the cosine, in 1/sr.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, Int

from brdf import frame
from brdf.surfaces import preview
from renderer import textures as tex
from renderer.scene import Scene, model_signature
from renderer.trace.cutouts import with_cutouts
from renderer.trace.surface import Surface
from renderer.trace.traversal import select_lanes


def _draw(sampler, wo, u):
    """`(wi, pdf)` for `u`: `wi` drawn by `sampler` (materialised once) and its density,
    both detached from the parameters."""
    wi = jax.lax.optimization_barrier(jax.lax.stop_gradient(sampler.sample(wo, u)[0]))
    return wi, jax.lax.stop_gradient(sampler.pdf(wi, wo))


def _sample_once(sampler, model, wo, u):
    """`(wi, pdf, weight)` for `u`: `_draw`'s direction and density under `sampler`, and
    `model`'s sampling weight, detached from the parameters (see
    `MaterialDispatch.sample`)."""
    wi, pdf = _draw(sampler, wo, u)
    return wi, pdf, _weight(model.eval(wi, wo), wi, pdf)


def _weight(f, wi, pdf):
    """The sampling weight `f · cos θi / pdf` `(N, 3)` (0 where the pdf is 0)."""
    ok = pdf > 0
    return jnp.where(ok[..., None], f * (wi[..., 2] / jnp.where(ok, pdf, 1.0))[..., None], 0.0)


def _preview_signatures() -> tuple:
    """The model signatures of a UsdPreviewSurface with every lobe kept, without and with
    a clearcoat: the groups whose models textures can drive."""
    return tuple(model_signature(preview.to_brdf({"clearcoat": c}, all_lobes=True).model)
                 for c in (0.0, 0.5))


def textured_model(model, inputs):
    """`model` (a UsdPreviewSurface's lobes, leaves batched over points) with its diffuse
    and specular lobes set from the per-point `inputs (N, S)`."""
    base, alpha, f0, f90 = tex.preview_parameters(inputs)
    diffuse, specular = model.lobes[0], model.lobes[1]
    dtype = diffuse.albedo.dtype
    return eqx.tree_at(
        lambda m: (m.lobes[0].albedo, m.lobes[1].alpha_u, m.lobes[1].alpha_v,
                   m.lobes[1].fresnel.f0, m.lobes[1].fresnel.f90),
        model,
        (base.astype(dtype), alpha.astype(specular.alpha_u.dtype),
         alpha.astype(specular.alpha_v.dtype), f0.astype(dtype), f90.astype(dtype)))


def normal_mapped(surf: Surface, tangent_normal):
    """The shading normals `(N, 3)` of `surf` perturbed by tangent-space normals
    `(N, 3)` (module docstring)."""
    n = surf.ns
    t = surf.dpdu - n * jnp.sum(n * surf.dpdu, -1, keepdims=True)
    length = jnp.sqrt(jnp.sum(t * t, -1, keepdims=True))
    t = jnp.where(length > 1e-12, t / jnp.where(length > 1e-12, length, 1.0),
                  frame.basis_around(n)[0])
    b = jnp.cross(n, t)
    b = jnp.where(jnp.sum(b * surf.dpdv, -1, keepdims=True) < 0, -b, b)
    c = jnp.clip(tangent_normal, -1.0, 1.0)
    m = c[:, :1] * t + c[:, 1:2] * b + c[:, 2:] * n
    size = jnp.sqrt(jnp.sum(m * m, -1, keepdims=True))
    return jnp.where(size > 1e-12, m / jnp.where(size > 1e-12, size, 1.0), n)


LARGE_MEMBER_ELEMENTS = 1 << 14
"""Array elements per member above which a group's models are not gathered per point: a
`Tabulated` truth (4.4 million values on MERL's grid) gathered for every lane of a path
batch would need lanes × 17 MB; such a group is evaluated once per member instead."""


def _member_size(stacked) -> int:
    """Array elements of one member of a stacked model (static: from the shapes)."""
    return sum(leaf.size // max(leaf.shape[0], 1) for leaf in jax.tree.leaves(stacked)
               if hasattr(leaf, "shape") and leaf.ndim)


def _per_member(stacked_models, slot, fn, args):
    """`fn` of every point, evaluated with each member of the stacked models in turn (the
    member's arrays shared by all points, never gathered per point), and kept where the
    point's `slot` is that member."""
    count = jax.tree.leaves(stacked_models[0])[0].shape[0]
    in_axes = (None,) * len(stacked_models) + (0,) * len(args)
    out = None
    for k in range(count):
        member = [jax.tree.map(lambda leaf, k=k: leaf[k], m) for m in stacked_models]
        result = jax.vmap(fn, in_axes=in_axes)(*member, *args)
        out = result if out is None else select_lanes(slot == k, result, out)
    return out


class MaterialDispatch(eqx.Module):
    """Stacked `brdf` models of the layout's groups, each material's group, slot and
    emitted radiance `(M, 3)`, and the scene's textures (None without; module
    docstring). `textured_groups` (static) flags the groups textures can drive;
    `normal_maps` (static) whether any material has a normal input. Optionally
    `proposal`, stacked models of the same layout that BRDF sampling draws from instead
    (`sample`), with `proposal_rows`, its own `(group_of, slot_of)` when it assigns other
    models than `models` (the scene's `proposal`; None: the rows of `models`)."""

    models: tuple
    group_of: Int[Array, " M"]
    slot_of: Int[Array, " M"]
    emission: Float[Array, "M 3"]
    textures: tex.TextureSet | None = None
    proposal: tuple | None = None
    proposal_rows: tuple | None = None
    textured_groups: tuple[bool, ...] = eqx.field(static=True, default=())
    normal_maps: bool = eqx.field(static=True, default=False)

    @classmethod
    def from_scene(cls, scene: Scene) -> MaterialDispatch:
        """The table of `scene`'s models in `scene.material_layout()`, with its textures
        and the scene's `proposal` (when it has one)."""
        layout = scene.material_layout()
        stacked, group_of, slot_of = layout.stack([r.model for r in scene.materials])
        emission = jnp.asarray(
            [r.emission for r in scene.materials] or jnp.zeros((0, 3)), jnp.float32
        ).reshape(-1, 3)
        table = dict(models=stacked, group_of=jnp.asarray(group_of),
                     slot_of=jnp.asarray(slot_of), emission=emission)
        if scene.proposal is not None:
            proposal, p_group, p_slot = layout.stack(scene.proposal)
            table.update(proposal=proposal,
                         proposal_rows=(jnp.asarray(p_group), jnp.asarray(p_slot)))
        if scene.textures is None or scene.geometry.uv is None:
            return cls(**table)
        signatures = _preview_signatures()
        return cls(
            **table,
            textures=tex.TextureSet.build(scene.textures, scene.materials),
            textured_groups=tuple(model_signature(g.template) in signatures
                                  for g in layout.groups),
            normal_maps=any(r.textures is not None and r.textures.textures("normal")
                            for r in scene.materials))

    def traced(self, tree, scene: Scene):
        """The ray engine's structure `tree` for this table's scene: wrapped to pass through
        cut-outs where a material can cut out (`renderer.trace.cutouts`), else `tree`."""
        return with_cutouts(tree, scene.geometry, self.textures, scene.materials)

    def shade(self, surf: Surface) -> Surface:
        """`surf` with its material inputs from textures (`Surface.inputs`) and its shading
        normal normal-mapped (module docstring); `surf` itself without textures."""
        if self.textures is None:
            return surf
        inputs = tex.inputs_at(self.textures, surf.material, surf.uv)
        if self.normal_maps:
            mapped = tex.normal_mapped_at(self.textures, surf.material)[:, None]
            surf = surf._replace(ns=jnp.where(mapped, normal_mapped(
                surf, tex.slot(inputs, "normal")), surf.ns))
        return surf._replace(inputs=inputs)

    @property
    def samplers(self) -> tuple:
        """The stacked models that BRDF sampling draws from: `proposal`, else `models`."""
        return self.models if self.proposal is None else self.proposal

    def _per_group(self, point, fn, *args, tables=None, rows=None):
        """`fn(model_of_each_point, ..., *args)` with results selected by each point's
        group: one per-point model from each of `tables` (default: `models` alone), with
        its texture inputs where the group can be textured; `point` is material rows `(N,)`
        or a shaded `Surface` (module docstring). `rows`: the `(group_of, slot_of)` that
        place a material in `tables` (default: those of `models`)."""
        material, inputs = (point.material, point.inputs) if isinstance(point, Surface) else (
            point, None)
        tables = tables or (self.models,)
        group_of, slot_of = rows or (self.group_of, self.slot_of)
        group = group_of[material]
        slot = slot_of[material]
        out = None
        for g in range(len(self.models)):
            if _member_size(tables[0][g]) > LARGE_MEMBER_ELEMENTS:
                result = _per_member([t[g] for t in tables], slot, fn, args)
                out = result if out is None else select_lanes(group == g, result, out)
                continue
            per_point = [jax.tree.map(lambda leaf: leaf[slot], t[g]) for t in tables]
            if inputs is not None and self.textured_groups[g]:
                textured = self.textures.textured[material]
                per_point = [select_lanes(textured, textured_model(m, inputs), m)
                             for m in per_point]
            result = jax.vmap(fn)(*per_point, *args)
            out = result if out is None else select_lanes(group == g, result, out)
        return out

    def eval(self, material, wi, wo):
        """BRDF values `(N, 3)` of materials `(N,)` (or a shaded `Surface`) for local
        directions `(N, 3)`."""
        return self._per_group(material, lambda m, a, b: m.eval(a, b), wi, wo)

    def pdf(self, material, wi, wo):
        """Densities `(N,)` of `wi` given `wo` (per steradian) under the models that `sample`
        draws from (`samplers`)."""
        return self._per_group(material, lambda m, a, b: m.pdf(a, b), wi, wo,
                               tables=(self.samplers,), rows=self.proposal_rows)

    def sample(self, material, wo, u):
        """`(wi, pdf, weight)` drawn by each material's own sampler for `u (N, 2)`.

        The direction is drawn by the sampling model's `sample` (`samplers`: the material's
        own model, or its `proposal`) and materialised (`optimization_barrier`), then
        `pdf = sampler.pdf(wi, wo)` and `weight = model.eval(wi, wo) · cos θi / pdf` (0 where
        the pdf is 0: below either horizon) are evaluated on it; without a proposal that is
        what `brdf.AbstractBRDF.sample` computes. The barrier keeps XLA:CPU from re-deriving
        `wi` (with its `sin`/`cos`) inside each of the kernels that consume it (17 % of the
        path tracer's time per sample on the Cornell box, `docs/benchmarks.md`).

        **Detached sampling** (derivatives in the material parameters, `renderer.inverse`):
        `wi` and `pdf` carry no derivative (`stop_gradient`), so the derivative of `weight`
        is `∂f(wi, wo) · cos θi / pdf`, an unbiased estimate of the derivative of
        `∫ f cos θi dωi` (the density is held fixed at the sampler's parameters), and no ray
        moves with the parameters. With a `proposal` the estimate is importance sampling
        with that fixed density: unbiased for any parameters (every model's sampler covers
        its hemisphere), and with fixed random numbers a smooth function of the
        parameters, whose derivative is exactly the detached one.

        **Shared proposals** (`proposal_rows`: the proposal assigns other models than the
        table, e.g. the ground truths while a material holds a candidate): `wi` and `pdf`
        come from the proposal's rows, then `weight = f(wi, wo) · cos θi / pdf` from the
        table's. Two renders with one proposal and one key draw the same directions and
        differ only in their BRDF values (`renderer.compare.paired`)."""
        if self.proposal_rows is None:
            return self._per_group(material, _sample_once, wo, u,
                                   tables=(self.samplers, self.models))
        wi, pdf = self._per_group(material, _draw, wo, u, tables=(self.proposal,),
                                  rows=self.proposal_rows)
        return wi, pdf, _weight(self.eval(material, wi, wo), wi, pdf)
