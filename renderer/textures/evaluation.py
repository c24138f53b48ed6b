"""UsdPreviewSurface textures as scene data, and their evaluation at shading points in JAX.

**What a scene holds** (host side, built by `renderer.usd.textures`):

- `SceneTextures`: the decoded images (`renderer.textures.images`, linear RGBA, row 0 at the
  top) and the texture nodes, one `TextureNode` per `UsdUVTexture` shader: its image (-1
  when the file could not be read: the node then returns its `fallback`), `wrapS`/`wrapT`,
  `scale`, `bias`, `fallback` and the affine map of its `st` (`UsdTransform2d`).
- `MaterialTextures` on a `MaterialRecord`: the model the material was read with, the nodes
  it uses, and for each scalar input slot (`SLOTS`) either a constant or a node's channel.

**Input slots** (`SLOTS`): the UsdPreviewSurface inputs a texture may drive
(`TEXTURABLE`: `diffuseColor`, `specularColor`, `normal` three slots each, `roughness`,
`metallic`, `opacity` one each), then the constants the per-point mapping also needs
(`useSpecularWorkflow`, `ior`, `opacityThreshold`).

**Cut-outs** (`cut_out`): where a textured material's `opacityThreshold` is above 0 and
its opacity at the point is below it, the surface is not there (UsdPreviewSurface's
geometric cut-outs); `renderer.trace.cutouts` lets rays through such points.

**Evaluation** (`TextureSet`, the device arrays of every material row; `inputs_at`): at a
point of texture coordinates `(s, t)` (the triangle's uv primvar interpolated with the hit's
barycentrics), node `k` reads `st' = A_k (s, t, 1)` and filters its image bilinearly at
texel coordinates `x = s' W - 1/2`, `y = (1 - t') H - 1/2` (texel centres at half-integers;
`t` up, image rows down: USD's convention), the four texel indices wrapped by its modes:
`repeat` (modulo), `mirror` (period `2W`, reflected), `clamp` (to the edge), `black` (texels
outside the image are 0 in all four channels). Then `value = texel · scale + bias`. These are
Mitsuba's `bitmap` rules (`filter_type = bilinear`, `wrap_mode`), which the reference
renderer uses on the same texels. Textures are data: a scene's textures and which
material uses them change arrays, never the compiled kernels.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from brdf.surfaces import preview

WRAPS = ("black", "clamp", "repeat", "mirror")
SLOTS: dict[str, tuple[int, int]] = {
    "diffuseColor": (0, 3),
    "specularColor": (3, 3),
    "normal": (6, 3),
    "roughness": (9, 1),
    "metallic": (10, 1),
    "opacity": (11, 1),
    "useSpecularWorkflow": (12, 1),
    "ior": (13, 1),
    "opacityThreshold": (14, 1),
}
"""`input name -> (first slot, number of slots)` of the per-point input vector."""
TEXTURABLE = ("diffuseColor", "specularColor", "normal", "roughness", "metallic", "opacity")
NUM_SLOTS = 15


@dataclasses.dataclass(frozen=True)
class TextureNode:
    """One `UsdUVTexture` shader (module docstring). `wrap` holds two of `WRAPS`;
    `uv_transform (2, 3)` maps `(s, t, 1)` to the coordinates read; `primvar` names the uv
    set its `st` reads (None: a constant `st`, in the transform's last column)."""

    name: str
    image: int
    wrap: tuple[str, str]
    scale: np.ndarray
    bias: np.ndarray
    fallback: np.ndarray
    uv_transform: np.ndarray
    primvar: str | None


@dataclasses.dataclass(frozen=True)
class SceneTextures:
    """Every decoded image `(H, W, 4)` and texture node of a scene."""

    images: tuple[np.ndarray, ...]
    nodes: tuple[TextureNode, ...]


@dataclasses.dataclass(frozen=True, eq=False)
class MaterialTextures:
    """How one material's inputs come from textures.

    - `model`: the model the material was read with; the textures apply while the record
      holds this very model (a fitted model replacing it replaces the whole material).
    - `nodes`: the texture nodes it reads (indices into `SceneTextures.nodes`).
    - `sources`: `{slot: (position in nodes, channel 0-3)}` for each textured slot.
    - `constant (NUM_SLOTS,)`: every slot's value where no texture drives it.
    - `primvar`: the uv set of the material's triangles, and `uv_fallback (2,)` the
      coordinates of triangles without it (the primvar reader's `fallback`).
    """

    model: object
    nodes: tuple[int, ...]
    sources: dict
    constant: np.ndarray
    primvar: str
    uv_fallback: np.ndarray

    def textures(self, name: str) -> bool:
        """Whether input `name` of `SLOTS` is driven by a texture."""
        first, count = SLOTS[name]
        return any(s in self.sources for s in range(first, first + count))


class TextureSet(eqx.Module):
    """The device arrays of a scene's textures (module docstring).

    Images: `texels (N, 4)` every image's rows concatenated; `offset`, `width`, `height
    (I,)`. Nodes: `image (K,)` (-1: fallback), `wrap (K, 2)` indices into `WRAPS`,
    `scale`, `bias`, `fallback (K, 4)`, `uv_transform (K, 2, 3)`. Materials (rows of the
    material table): `node_of (M, J)` the nodes each reads (-1: none), `source (M, S)` the
    column of `node_of` feeding each slot (-1: the constant), `channel (M, S)`,
    `constant (M, S)`, `textured (M,)`: the row renders with its textures.
    """

    texels: Float[Array, "N 4"]
    offset: Int[Array, " I"]
    width: Int[Array, " I"]
    height: Int[Array, " I"]
    image: Int[Array, " K"]
    wrap: Int[Array, "K 2"]
    scale: Float[Array, "K 4"]
    bias: Float[Array, "K 4"]
    fallback: Float[Array, "K 4"]
    uv_transform: Float[Array, "K 2 3"]
    node_of: Int[Array, "M J"]
    source: Int[Array, "M S"]
    channel: Int[Array, "M S"]
    constant: Float[Array, "M S"]
    textured: Bool[Array, " M"]

    @classmethod
    def build(cls, textures: SceneTextures, materials) -> TextureSet:
        """The arrays of `textures` for the material rows `materials` (`MaterialRecord`s):
        every row's `MaterialTextures` sets its columns, and `textured` says which rows
        hold the model their textures were read with (`MaterialRecord.texture_binding`), so
        that replacing a model changes data, never shapes."""
        images = list(textures.images) or [np.zeros((1, 1, 4), np.float32)]
        sizes = np.array([im.shape[0] * im.shape[1] for im in images])
        nodes = textures.nodes
        read = [r.textures for r in materials]
        width = max([len(b.nodes) for b in read if b is not None] + [1])
        m = len(read)
        node_of = np.full((m, width), -1, np.int32)
        source = np.full((m, NUM_SLOTS), -1, np.int32)
        channel = np.zeros((m, NUM_SLOTS), np.int32)
        constant = np.zeros((m, NUM_SLOTS), np.float32)
        for row, b in enumerate(read):
            if b is None:
                continue
            node_of[row, : len(b.nodes)] = b.nodes
            constant[row] = b.constant
            for slot, (column, ch) in b.sources.items():
                source[row, slot], channel[row, slot] = column, ch
        textured = [r.texture_binding is not None for r in materials]

        def col(fn, shape, dtype=np.float32):
            rows = [fn(n) for n in nodes] or [np.zeros(shape)]
            return jnp.asarray(np.stack(rows).astype(dtype))

        return cls(
            texels=jnp.asarray(np.concatenate([im.reshape(-1, 4) for im in images])
                               if len(images) > 1 else images[0].reshape(-1, 4)),
            offset=jnp.asarray((np.cumsum(sizes) - sizes).astype(np.int32)),
            width=jnp.asarray([im.shape[1] for im in images], jnp.int32),
            height=jnp.asarray([im.shape[0] for im in images], jnp.int32),
            image=col(lambda n: np.int32(n.image), (), np.int32),
            wrap=col(lambda n: np.array([WRAPS.index(w) for w in n.wrap]), (2,), np.int32),
            scale=col(lambda n: n.scale, (4,)),
            bias=col(lambda n: n.bias, (4,)),
            fallback=col(lambda n: n.fallback, (4,)),
            uv_transform=col(lambda n: n.uv_transform, (2, 3)),
            node_of=jnp.asarray(node_of),
            source=jnp.asarray(source),
            channel=jnp.asarray(channel),
            constant=jnp.asarray(constant),
            textured=jnp.asarray(np.asarray(textured, bool).reshape(-1)),
        )


def _wrapped(i, size, mode):
    """Texel indices `i` wrapped into `[0, size)` by `mode` (an index into `WRAPS`), and
    whether the texel exists (False only outside the image for `black`)."""
    repeat = jnp.mod(i, size)
    period = jnp.mod(i, 2 * size)
    mirror = jnp.where(period < size, period, 2 * size - 1 - period)
    clamp = jnp.clip(i, 0, size - 1)
    inside = (i >= 0) & (i < size)
    index = jnp.select([mode == 2, mode == 3], [repeat, mirror], clamp)
    return index, inside | (mode != 0)


def lookup(textures: TextureSet, node, uv):
    """RGBA values `(N, 4)` of texture nodes `node (N,)` at texture coordinates `uv (N, 2)`
    (module docstring: transform, bilinear filter, wrap, scale and bias; a node without an
    image gives its fallback)."""
    k = jnp.maximum(node, 0)
    a = textures.uv_transform[k]
    s = a[:, 0, 0] * uv[:, 0] + a[:, 0, 1] * uv[:, 1] + a[:, 0, 2]
    t = a[:, 1, 0] * uv[:, 0] + a[:, 1, 1] * uv[:, 1] + a[:, 1, 2]
    image = textures.image[k]
    img = jnp.maximum(image, 0)
    w, h = textures.width[img], textures.height[img]
    x = s * w - 0.5
    y = (1.0 - t) * h - 0.5
    x0, y0 = jnp.floor(x), jnp.floor(y)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    x0, y0 = x0.astype(jnp.int32), y0.astype(jnp.int32)
    wrap = textures.wrap[k]
    base = textures.offset[img]

    def texel(ix, iy):
        cx, okx = _wrapped(ix, w, wrap[:, 0])
        cy, oky = _wrapped(iy, h, wrap[:, 1])
        value = textures.texels[base + cy * w + cx]
        return jnp.where((okx & oky)[:, None], value, 0.0)

    top = texel(x0, y0) * (1.0 - fx) + texel(x0 + 1, y0) * fx
    bottom = texel(x0, y0 + 1) * (1.0 - fx) + texel(x0 + 1, y0 + 1) * fx
    filtered = top * (1.0 - fy) + bottom * fy
    value = filtered * textures.scale[k] + textures.bias[k]
    return jnp.where((image >= 0)[:, None], value, textures.fallback[k])


def inputs_at(textures: TextureSet, material, uv):
    """The input slots `(N, NUM_SLOTS)` of materials `material (N,)` at texture
    coordinates `uv (N, 2)`: each textured slot's node channel, the constants elsewhere."""
    node_of = textures.node_of[material]
    source = textures.source[material]
    channel = textures.channel[material]
    values = jnp.stack([lookup(textures, node_of[:, j], uv)
                        for j in range(node_of.shape[1])], axis=1)  # (N, J, 4)
    flat = values.reshape(values.shape[0], -1)
    picked = jnp.take_along_axis(flat, jnp.maximum(source, 0) * 4 + channel, axis=1)
    return jnp.where(source >= 0, picked, textures.constant[material])


def normal_mapped_at(textures: TextureSet, material):
    """Whether points of materials `material (N,)` render with a normal map (their material
    renders with textures and a texture drives its `normal`)."""
    return textures.textured[material] & (textures.source[material, SLOTS["normal"][0]] >= 0)


def cut_out(textures: TextureSet, material, uv):
    """Whether points `(N,)` of materials `material` at texture coordinates `uv (N, 2)`
    are cut out (module docstring); one texture lookup per point, of the opacity's node."""
    first = SLOTS["opacity"][0]
    source = textures.source[material, first]
    node = jnp.take_along_axis(textures.node_of[material], jnp.maximum(source, 0)[:, None],
                               axis=1)[:, 0]
    value = jnp.take_along_axis(lookup(textures, node, uv),
                                textures.channel[material, first][:, None], axis=1)[:, 0]
    opacity = jnp.where(source >= 0, value, textures.constant[material, first])
    threshold = textures.constant[material, SLOTS["opacityThreshold"][0]]
    return textures.textured[material] & (threshold > 0) & (opacity < threshold)


def has_cutouts(materials) -> bool:
    """Whether any of the `MaterialRecord`s `materials` can cut out (textures with a
    threshold above 0)."""
    k = SLOTS["opacityThreshold"][0]
    return any(r.textures is not None and r.textures.constant[k] > 0 for r in materials)


def slot(inputs, name: str):
    """Input `name` of `SLOTS` from per-point inputs `(N, NUM_SLOTS)`: `(N, 3)` for colours
    and the normal, `(N,)` for scalars."""
    first, count = SLOTS[name]
    return inputs[:, first: first + count] if count > 1 else inputs[:, first]


def preview_parameters(inputs):
    """`(base, alpha, F0, F90)` of UsdPreviewSurface's diffuse and specular lobes
    (`brdf.surfaces.preview.lobe_parameters`) at points of inputs `(N, NUM_SLOTS)`, the
    colours and scalars clipped to [0, 1] as the loader clips constants."""
    def unit(name):
        return jnp.clip(slot(inputs, name), 0.0, 1.0)

    base, alpha, f0, f90 = preview.lobe_parameters(
        unit("diffuseColor"), unit("metallic"), unit("roughness"), unit("specularColor"),
        slot(inputs, "useSpecularWorkflow"), slot(inputs, "ior"), jnp)
    return base, alpha, jnp.clip(f0, 0.0, 1.0), jnp.clip(f90, 0.0, 1.0)
