"""UsdPreviewSurface texture networks: `UsdUVTexture`, `UsdPrimvarReader_float2` and
`UsdTransform2d` shaders as `renderer.textures` nodes.

- **`UsdUVTexture`**: `file` (resolved by USD's asset resolver, relative to the layer that
  authors it; a file inside a `.usdz` package is read through the resolver), `sourceColorSpace` (`auto`, `raw`, `sRGB`; `renderer.textures.images`),
  `wrapS`/`wrapT` (`black`, `clamp`, `repeat`, `mirror`, or `useMetadata`: the file's own
  modes, else `black`), `scale`, `bias`, `fallback` (float4). Outputs `r`, `g`, `b`, `a`
  (one channel) and `rgb` (three). A file that cannot be read (missing, unreadable, UDIM
  patterns) is named in a warning and the node returns its `fallback`.
- **`st`**: connected to a `UsdPrimvarReader_float2` (its `varname` names the uv set, its
  `fallback` is used on gprims without it), through any chain of `UsdTransform2d` (`in`,
  then `scale`, `rotation` in degrees counter-clockwise, `translation`, applied in that
  order), or a constant.
- Each node is read once per shader path, each image once per (file, colour space): the
  materials that use one file share its decoded texels.
- **Memory**: each file's decoded size is estimated from its header before it is decoded,
  beside the copies the scene will hold of the textures read before
  (`renderer.textures.images.read_texture`); past the memory limit (the memory available, or
  `--max-memory`), the stage is refused with `common.memory.MemoryLimitError` naming the
  file.
"""

from __future__ import annotations

import math
import os
import tempfile

import numpy as np
from pxr import Ar, Sdf, UsdShade

from renderer.textures import WRAPS, SceneTextures, TextureNode
from renderer.textures.images import HELD_COPIES, TextureFileError, read_texture
from renderer.usd.mtlx_graphs import bake, weighted_sum

OUTPUT_CHANNELS = {"r": (0,), "g": (1,), "b": (2,), "a": (3,), "rgb": (0, 1, 2)}
"""The channels of each `UsdUVTexture` output."""
_DEFAULTS = {"scale": (1.0, 1.0, 1.0, 1.0), "bias": (0.0, 0.0, 0.0, 0.0),
             "fallback": (0.0, 0.0, 0.0, 1.0)}


def _decoded(file: str, space: str, held: float):
    """`read_texture` of a file, or of one inside a package (`a.usdz[b.png]`: its bytes,
    through USD's resolver, in a temporary file of the same name), beside `held` bytes of
    textures."""
    if not (file.endswith("]") and "[" in file):
        return read_texture(file, space, held=held)
    asset = Ar.GetResolver().OpenAsset(Ar.ResolvedPath(file))
    if asset is None:
        raise TextureFileError(f"{file}: cannot be opened in its package")
    with tempfile.TemporaryDirectory() as folder:
        local = os.path.join(folder, os.path.basename(file[file.rindex("[") + 1: -1]))
        with open(local, "wb") as out:
            out.write(bytes(asset.GetBuffer()))
        return read_texture(local, space, held=held)


def _transform2d(scale, rotation_degrees, translation) -> np.ndarray:
    """The `(3, 3)` homogeneous matrix of `UsdTransform2d`: scale, rotate, translate."""
    c, s = math.cos(math.radians(rotation_degrees)), math.sin(math.radians(rotation_degrees))
    m = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ np.diag([*scale, 1.0])
    m[:2, 2] = translation
    return m


class TextureReader:
    """Reads texture nodes while the material table is built (module docstring);
    `result()` is the scene's `SceneTextures` (None when no node was read)."""

    def __init__(self, time, log):
        self.time, self.log = time, log
        self.images: list[np.ndarray] = []
        self.nodes: list[TextureNode] = []
        self.uv_fallback: dict[int, np.ndarray] = {}
        self._image_of: dict[tuple, int] = {}
        self._node_of: dict = {}
        self._derived: dict[tuple, int] = {}
        self._means: dict[int, np.ndarray] = {}

    def result(self) -> SceneTextures | None:
        return SceneTextures(tuple(self.images), tuple(self.nodes)) if self.nodes else None

    @staticmethod
    def is_texture(shader: UsdShade.Shader) -> bool:
        return (shader.GetIdAttr().Get() or "") == "UsdUVTexture"

    def image_mean(self, image: int) -> np.ndarray:
        """The mean `(4,)` over the texels of image `image`, computed once per image."""
        if image not in self._means:
            self._means[image] = self.images[image].reshape(-1, 4).mean(axis=0)
        return self._means[image]

    def _value(self, shader, name, default):
        inp = shader.GetInput(name)
        value = inp.Get(self.time) if inp else None
        return default if value is None else value

    def node(self, shader: UsdShade.Shader) -> int:
        """The index of the node of a `UsdUVTexture` shader (read on first use)."""
        path = str(shader.GetPath())
        if path not in self._node_of:
            self._node_of[path] = len(self.nodes)
            node, fallback = self._read_node(shader)
            self.uv_fallback[len(self.nodes)] = fallback
            self.nodes.append(node)
        return self._node_of[path]

    def _read_node(self, shader):
        path = shader.GetPath()
        values = {k: np.asarray(self._value(shader, k, d), np.float64).reshape(-1)
                  for k, d in _DEFAULTS.items()}
        for k, v in values.items():
            if v.size != 4:
                self.log.add(f"UsdUVTexture {k} is not a float4; its default is used", path)
                values[k] = np.asarray(_DEFAULTS[k], np.float64)
        image, file_wrap = self._image(shader)
        wrap = tuple(self._wrap(shader, name, file_wrap[i])
                     for i, name in enumerate(("wrapS", "wrapT")))
        transform, primvar, uv_fallback = self._st(shader)
        node = TextureNode(str(path), image, wrap, values["scale"].astype(np.float32),
                           values["bias"].astype(np.float32),
                           values["fallback"].astype(np.float32),
                           transform[:2].astype(np.float32), primvar)
        return node, uv_fallback

    def _image(self, shader):
        """`(image index or -1, the file's wrap modes)`; unreadable files warned."""
        asset = self._value(shader, "file", None)
        space = str(self._value(shader, "sourceColorSpace", "auto"))
        if not isinstance(asset, Sdf.AssetPath) or not asset.path:
            self.log.add("UsdUVTexture without a file; its fallback is used", shader.GetPath())
            return -1, (None, None)
        return self._image_file(asset.resolvedPath or asset.path, space, shader.GetPath())

    def _image_file(self, file: str, space: str, where):
        """`(image index or -1, the file's wrap modes)` of `file` decoded in colour space
        `space`; read once per (file, space), unreadable files warned at `where`."""
        key = (file, space)
        if key not in self._image_of:
            try:
                if "<UDIM>" in file:
                    raise TextureFileError(f"{file}: UDIM textures are not supported")
                if space not in ("auto", "raw", "sRGB"):
                    self.log.add(f"sourceColorSpace {space!r} is not one of auto, raw, sRGB; "
                                 "auto used", where)
                    space = "auto"
                held = HELD_COPIES * sum(float(im.nbytes) for im in self.images)
                decoded = _decoded(file, space, held)
                self._image_of[key] = (len(self.images), decoded.wrap)
                self.images.append(decoded.texels)
            except TextureFileError as exc:
                self.log.add(f"texture cannot be read ({exc}); its fallback is used", where)
                self._image_of[key] = (-1, (None, None))
        return self._image_of[key]

    def _wrap(self, shader, name, from_file):
        mode = str(self._value(shader, name, "useMetadata"))
        if mode == "useMetadata":
            return from_file or "black"
        if mode not in WRAPS:
            self.log.add(f"{name} {mode!r} is not one of {', '.join(WRAPS)}, useMetadata; "
                         "black used", shader.GetPath())
            return "black"
        return mode

    def _st(self, shader):
        """`(transform (3, 3), primvar or None, the primvar reader's fallback (2,))` of a
        texture's `st` (module docstring)."""
        transform = np.eye(3)
        inp = shader.GetInput("st")
        for _ in range(64):  # a chain of UsdTransform2d, at most this long
            attrs = inp.GetValueProducingAttributes() if inp else []
            if not attrs:
                return transform, "st", np.zeros(2)
            attr = attrs[0]
            if not UsdShade.Output.IsOutput(attr):
                st = np.asarray(attr.Get(self.time) or (0.0, 0.0), np.float64)
                constant = np.zeros((3, 3))
                constant[:2, 2], constant[2, 2] = transform[:2] @ [*st, 1.0], 1.0
                return constant, None, np.zeros(2)
            source = UsdShade.Shader(attr.GetPrim())
            kind = source.GetIdAttr().Get() or ""
            if kind == "UsdTransform2d":
                m = _transform2d(np.asarray(self._value(source, "scale", (1.0, 1.0)), float),
                                 float(self._value(source, "rotation", 0.0)),
                                 np.asarray(self._value(source, "translation", (0.0, 0.0)),
                                            float))
                transform = transform @ m
                inp = source.GetInput("in")
                continue
            if kind.startswith("UsdPrimvarReader_float2"):
                name = str(self._value(source, "varname", "st"))
                fallback = np.asarray(self._value(source, "fallback", (0.0, 0.0)), np.float64)
                return transform, name, fallback
            self.log.add(f"st from a {kind or 'shader'} is not supported; the primvar 'st' is "
                         "used", shader.GetPath())
            return transform, "st", np.zeros(2)
        self.log.add("st chain of UsdTransform2d too long; 'st' used", shader.GetPath())
        return np.eye(3), "st", np.zeros(2)

    def lookups(self, channels, where) -> list[tuple[int, int]]:
        """Texture nodes reading the MaterialX lookups `channels` (`(TexKey, weights (4,),
        bias)` each: `bias + Σ weights · the lookup's channels`, `renderer.usd.mtlx_graphs`),
        as one `(node, channel)` per entry. Entries of one lookup share a node where their
        channels differ; a weighted sum of several channels reads a derived image of that
        sum (the lookup's recipe and a `weighted_sum` step, `_recipe_image`). Nodes of
        equal content are shared."""
        built: list[dict] = []
        placed = []
        for key, weights, bias in channels:
            image, _ = self._image_file(key.file, key.space, where)
            used = [k for k, w in enumerate(weights) if w != 0.0]
            default = np.asarray(key.default)
            if len(used) == 1:
                recipe, c, w = key.recipe, used[0], weights[used[0]]
                fallback = w * default[c] + bias
            else:
                recipe, c, w = key.recipe + (weighted_sum(weights),), 0, 1.0
                fallback = float(np.dot(weights, default)) + bias
            image = self._recipe_image(image, recipe)
            for index, node in enumerate(built):
                if node["image"] == image and node["key"] == key and (
                        c not in node["set"] or node["set"][c] == (w, bias, fallback)):
                    node["set"][c] = (w, bias, fallback)
                    placed.append((index, c))
                    break
            else:
                built.append({"image": image, "key": key, "set": {c: (w, bias, fallback)}})
                placed.append((len(built) - 1, c))
        indices = [self._lookup_node(node) for node in built]
        return [(indices[i], c) for i, c in placed]

    def _recipe_image(self, image: int, recipe: tuple) -> int:
        """The index of the image that `recipe` (`renderer.usd.mtlx_graphs.bake`) derives
        from `image` (`image` itself for no recipe), baked once per image and recipe."""
        if image < 0 or not recipe:
            return image
        key = (image, recipe)
        if key not in self._derived:
            self._derived[key] = len(self.images)
            self.images.append(bake(self.images[image], recipe))
        return self._derived[key]

    def _lookup_node(self, node: dict) -> int:
        key = node["key"]
        scale, bias, fallback = np.ones(4), np.zeros(4), np.zeros(4)
        for c, (w, b, f) in node["set"].items():
            scale[c], bias[c], fallback[c] = w, b, f
        content = (node["image"], key.wrap, key.uv, key.primvar, tuple(scale), tuple(bias),
                   tuple(fallback))
        if content not in self._node_of:
            self._node_of[content] = len(self.nodes)
            self.uv_fallback[len(self.nodes)] = np.zeros(2)
            self.nodes.append(TextureNode(
                f"{key.file} ({key.primvar})", node["image"], key.wrap,
                scale.astype(np.float32), bias.astype(np.float32),
                fallback.astype(np.float32), np.asarray(key.uv, np.float32), key.primvar))
        return self._node_of[content]
