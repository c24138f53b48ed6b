"""MaterialX node graphs as per-point texture inputs: the nodes between a surface shader's
inputs and its images, reduced on the host to what `renderer.textures` evaluates at shading
points.

**What a graph becomes.** Every channel of every value is held as an affine function of
*terms*: `bias + Σ weight · term`, where a term is a texture coordinate (`("uv", primvar,
axis)`) or a channel of an image lookup (`("tex", TexKey, channel)`). Evaluating a graph
on the host folds its constants and composes these functions; at the surface shader, a
channel that reads one image channel becomes a `renderer.textures.TextureNode` with that
`scale` and `bias`, and a channel that mixes several channels of one lookup (`luminance`)
reads a derived image whose texels are that mix, baked once (exact: bilinear filtering is
linear). So the render kernel still compiles once per scene, and the
Mitsuba reference gets `bitmap` textures of the same texels.

**Nodes** (by the nodedef's `node` name; defaults and types from MaterialX's standard
library, `common.mtlx.libraries()`):

| nodes | rule |
| --- | --- |
| `image`, `tiledimage` (its library graph) | a lookup: `file` (resolved by USD), `default`, `texcoord` (an affine uv), `uaddressmode`/`vaddressmode` (`periodic` → repeat, `clamp`, `mirror`, `constant` → black), the file input's colour space |
| `texcoord`, `geompropvalue` (`vector2`) | the uv of primvar `st` (`st<k>` for index k), or of the named primvar |
| `place2d`, `rotate2d` | through the library graph of `place2d` (pivot, scale, rotate, offset, operation order); `rotate2d` turns by `amount` degrees as MaterialX's GLSL does |
| `constant`, `dot`, `convert`, `extract`, `separate2-4`, `combine2-4` | channels moved, copied or padded (`convert` pads with 0, and a fourth channel with 1) |
| `add`, `subtract`, `invert` | affine |
| `multiply`, `divide`, `mix` | affine where one factor (`mix`'s weight, or `fg - bg`) is a constant |
| `luminance` | the weighted sum of the colour's channels (`lumacoeffs`) in every colour channel |
| `normalmap` | the tangent-space normal `(2 scale (x - 1/2), 2 scale (y - 1/2), 2 z - 1)` (normalised by the renderer); an image read with a black default defaults to the unperturbed normal, as MaterialX reads a zero vector |
| `clamp`, `power`, `min`, `max`, `ifgreater`, `ifgreatereq`, `ifequal` | of constants; of one image lookup (with constants), baked per texel into a derived image (`bake`: exact at the texel centres, the filter blending the node's values between them) |
| `switch` | of a constant `which` (`in1` below 1, `in<k+1>` for `k ≤ which < k + 1`, 0 from 10 on) |
| a node whose nodedef is implemented by a node graph | that graph, evaluated with the node's inputs |

**Colour spaces** (colour outputs only: MaterialX transforms `color3` and `color4` values,
never a float or vector image such as a roughness or normal map). A file input whose colour
space (`colorSpace` metadata, from MaterialX's `colorspace` attribute) is `srgb_texture` (or
`sRGB`) is decoded from sRGB; `lin_rec709`, `lin_srgb`, `raw`, `none` or none at all read
the stored values; any other space does not reduce. A constant colour in `srgb_texture` is
decoded the same way.

**What does not reduce** (a product of two textured values, a non-linear node of several
images or of texture coordinates, a texture coordinate used as a colour, a node MaterialX has no definition for, a cycle, a
chain deeper than `_MAX_DEPTH`, a value that is empty, not finite or not of its type)
raises `Unsupported` naming the node; the material reader warns once per input and uses
its default.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from pxr import Sdf, UsdShade

from common import mtlx

CHANNELS = {"float": 1, "integer": 1, "boolean": 1, "vector2": 2, "color3": 3, "vector3": 3,
            "color4": 4, "vector4": 4}
ADDRESS_MODES = {"periodic": "repeat", "clamp": "clamp", "mirror": "mirror", "constant": "black"}
SRGB_SPACES = ("srgb_texture", "srgb")
RAW_SPACES = ("", "lin_rec709", "lin_srgb", "raw", "none", "linear")
_MAX_DEPTH = 64


class Unsupported(Exception):
    """A graph that does not reduce to per-point texture inputs; the message names the node."""


@dataclasses.dataclass(frozen=True)
class TexKey:
    """One image lookup: its file, colour space (`raw` or `sRGB`), wrap modes (two of
    `renderer.textures.WRAPS`), uv map `uv` (`((a, b, c), (d, e, f))`: `s' = a s + b t + c`)
    of primvar `primvar`, and `default` (RGBA) where the file cannot be read.

    `recipe`: for a non-linear node of one lookup, the steps (`bake`) that make a derived
    image of the file's texels, whose first channel the lookup reads; `()`: the file
    itself."""

    file: str
    space: str
    wrap: tuple[str, str]
    uv: tuple[tuple[float, float, float], tuple[float, float, float]]
    primvar: str
    default: tuple[float, float, float, float]
    recipe: tuple = ()


@dataclasses.dataclass(frozen=True)
class Affine:
    """One channel: `bias + Σ weight · term` (module docstring)."""

    bias: float = 0.0
    terms: tuple = ()  # ((term, weight), ...), sorted by term

    @property
    def constant(self) -> bool:
        return not self.terms

    def __add__(self, other: Affine) -> Affine:
        weights = dict(self.terms)
        for term, w in other.terms:
            weights[term] = weights.get(term, 0.0) + w
        return _affine(self.bias + other.bias, weights)

    def scaled(self, k: float) -> Affine:
        return _affine(self.bias * k, {t: w * k for t, w in self.terms})


def _affine(bias: float, weights: dict) -> Affine:
    kept = {t: w for t, w in weights.items() if w != 0.0}
    return Affine(float(bias), tuple(sorted(kept.items(), key=lambda tw: repr(tw[0]))))


@dataclasses.dataclass(frozen=True)
class Value:
    """A node output: one `Affine` per channel; `tangent_normal` marks `normalmap`'s."""

    channels: tuple[Affine, ...]
    tangent_normal: bool = False

    @property
    def constant(self) -> bool:
        return all(c.constant for c in self.channels)

    def numbers(self) -> np.ndarray:
        return np.array([c.bias for c in self.channels])

    @property
    def textured(self) -> bool:
        return any(t[0] == "tex" for c in self.channels for t, _ in c.terms)


def constant(values) -> Value:
    return Value(tuple(Affine(float(v)) for v in np.reshape(values, -1)))


def uv_of(primvar: str) -> Value:
    return Value((Affine(0.0, ((("uv", primvar, 0), 1.0),)),
                  Affine(0.0, ((("uv", primvar, 1), 1.0),))))


def srgb_to_linear(c):
    c = np.asarray(c, np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


# -- arithmetic on values ---------------------------------------------------------------------
def _pair(a: Value, b: Value) -> tuple[tuple[Affine, ...], tuple[Affine, ...]]:
    """Channels of `a` and `b`, a single channel broadcast to the other's count."""
    x, y = a.channels, b.channels
    if len(x) == 1 and len(y) > 1:
        x = x * len(y)
    if len(y) == 1 and len(x) > 1:
        y = y * len(x)
    if len(x) != len(y):
        raise Unsupported(f"channel counts {len(a.channels)} and {len(b.channels)} differ")
    return x, y


def add(a: Value, b: Value) -> Value:
    return Value(tuple(p + q for p, q in zip(*_pair(a, b), strict=True)))


def subtract(a: Value, b: Value) -> Value:
    return Value(tuple(p + q.scaled(-1.0) for p, q in zip(*_pair(a, b), strict=True)))


def multiply(a: Value, b: Value, what: str = "multiply") -> Value:
    out = []
    for p, q in zip(*_pair(a, b), strict=True):
        if q.constant:
            out.append(p.scaled(q.bias))
        elif p.constant:
            out.append(q.scaled(p.bias))
        else:
            raise Unsupported(f"{what} of two textured values")
    return Value(tuple(out))


def divide(a: Value, b: Value) -> Value:
    out = []
    for p, q in zip(*_pair(a, b), strict=True):
        if not q.constant:
            raise Unsupported("divide by a textured value")
        out.append(p.scaled(1.0 / q.bias if q.bias != 0.0 else 0.0))
    return Value(tuple(out))


def resized(value: Value, count: int, pad: float = 0.0) -> Value:
    """`value` with `count` channels: one channel broadcast, more cut, fewer padded."""
    c = value.channels
    if len(c) == 1:
        return Value(c * count)
    return Value(tuple(c[:count]) + tuple(Affine(pad) for _ in range(count - len(c))))


# -- the node library ---------------------------------------------------------------------------
_FOLDED = {
    "clamp": lambda v: np.clip(v["in"], v["low"], v["high"]),
    "power": lambda v: np.power(v["in1"], v["in2"]),
    "min": lambda v: np.minimum(v["in1"], v["in2"]),
    "max": lambda v: np.maximum(v["in1"], v["in2"]),
    "ifgreater": lambda v: np.where(v["value1"] > v["value2"], v["in1"], v["in2"]),
    "ifgreatereq": lambda v: np.where(v["value1"] >= v["value2"], v["in1"], v["in2"]),
    "ifequal": lambda v: np.where(v["value1"] == v["value2"], v["in1"], v["in2"]),
}
"""Non-linear nodes: `inputs -> numbers`, of constants, or per texel (`bake`) where their
inputs read one image lookup."""
_STEPS = {**_FOLDED, "dot": lambda v: v["in"]}
"""The nodes a recipe step (`bake`) evaluates: those of `_FOLDED`, and `dot` (MaterialX's
pass-through), whose one input is a weighted sum of the channels (`weighted_sum`)."""


def _fold(category: str, numbers: dict):
    """`_STEPS[category]` of `numbers` (arrays that broadcast); the boolean comparisons,
    which have no `in1`/`in2`, give 1 or 0."""
    if "in1" not in numbers and "value1" in numbers:
        numbers = {**numbers, "in1": 1.0, "in2": 0.0}
    return _STEPS[category](numbers)


def _baked(category: str, values: dict, count: int, label: str) -> Value:
    """A non-linear node whose textured inputs all read one image lookup: each output
    channel reads a derived image of that lookup, the node evaluated at every texel
    (`bake`). Exact at the texel centres; between them the bilinear filter blends the
    node's values, where the node of the filtered texels would be exact."""
    keys = {t[1] for v in values.values() for c in v.channels for t, _ in c.terms}
    if any(t[0] != "tex" for v in values.values() for c in v.channels for t, _ in c.terms) \
            or len(keys) != 1:
        raise Unsupported(f"{label} of values that are not of one image")
    key = keys.pop()
    encoded = tuple((name, tuple(_encode(c) for c in v.channels))
                    for name, v in sorted(values.items()))
    channels = []
    for k in range(count):
        recipe = key.recipe + ((category, k, encoded),)
        try:
            default = bake(np.asarray(key.default, np.float64).reshape(1, 1, 4), recipe[-1:])
        except (KeyError, ValueError) as exc:
            raise Unsupported(f"{label}: {exc}") from None
        derived = dataclasses.replace(key, recipe=recipe,
                                      default=tuple(float(x) for x in default[0, 0]))
        channels.append(Affine(0.0, ((("tex", derived, 0), 1.0),)))
    return Value(tuple(channels))


def _encode(channel: Affine) -> tuple:
    """A channel of one lookup as `(bias, weights of the lookup's four channels)`."""
    weights = [0.0] * 4
    for (_, _, c), w in channel.terms:
        weights[c] += w
    return channel.bias, tuple(weights)


def weighted_sum(weights) -> tuple:
    """The recipe step (`bake`) whose first channel is `Σ weights · the four channels` of
    the image before it."""
    return ("dot", 0, (("in", ((0.0, tuple(float(w) for w in weights)),)),))


def bake(texels: np.ndarray, recipe: tuple) -> np.ndarray:
    """The derived image `(H, W, 4)` of `texels (H, W, 4)` after the steps of `recipe`
    (`TexKey.recipe`, and `weighted_sum`): each step `(node, k, inputs)` evaluates a node of
    `_STEPS` at every texel, from inputs that are affine in the texels of the step before,
    and keeps output channel `k` in the first channel (the others 0)."""
    for category, k, inputs in recipe:
        numbers = {}
        for name, channels in inputs:
            numbers[name] = np.stack([bias + texels @ np.asarray(w, texels.dtype)
                                      for bias, w in channels], axis=-1)
        out = np.asarray(_fold(category, numbers), np.float64)
        out = np.broadcast_to(out, texels.shape[:2] + out.shape[2:]) if out.ndim >= 2 else \
            np.full(texels.shape[:2] + (1,), float(out))
        derived = np.zeros(texels.shape, np.float64)
        derived[..., 0] = out[..., min(k, out.shape[-1] - 1)]
        texels = derived.astype(texels.dtype)
    return texels


_CHANNEL_LETTERS = {"r": 0, "g": 1, "b": 2, "a": 3, "x": 0, "y": 1, "z": 2, "w": 3}


class _Inputs:
    """A node's inputs as the evaluator sees them, wherever the node lives (a UsdShade
    shader or a node of a library graph); `out_type` is the MaterialX type of the output
    being evaluated."""

    out_type: str = ""

    def value(self, name: str) -> Value: ...

    def string(self, name: str) -> str: ...

    def colorspace(self, name: str) -> str: ...


class GraphEvaluator:
    """Evaluates the outputs of MaterialX shaders of a composed stage (module docstring);
    results are cached per shader output."""

    def __init__(self, time):
        self.time = time
        self._cache: dict[tuple[str, str], Value] = {}
        self._active: set[tuple[str, str]] = set()

    # -- entry points --------------------------------------------------------------------------
    def input_value(self, shader: UsdShade.Shader, name: str) -> Value | None:
        """The value of input `name` of `shader` (a surface shader), or None when it is not
        connected to a node output."""
        inp = shader.GetInput(name)
        attrs = inp.GetValueProducingAttributes() if inp else []
        if not attrs or not UsdShade.Output.IsOutput(attrs[0]):
            return None
        return self.output(UsdShade.Shader(attrs[0].GetPrim()), attrs[0].GetBaseName(), 0)

    def output(self, shader: UsdShade.Shader, output: str, depth: int) -> Value:
        key = (str(shader.GetPath()), output)
        if key in self._active:
            raise Unsupported(f"a cycle through {shader.GetPath()}")
        if key not in self._cache:
            self._active.add(key)
            try:
                self._cache[key] = self._evaluate_usd(shader, output, depth)
            finally:
                self._active.discard(key)
        return self._cache[key]

    # -- nodes of the stage --------------------------------------------------------------------
    def _evaluate_usd(self, shader, output, depth) -> Value:
        if depth > _MAX_DEPTH:
            raise Unsupported(f"graph deeper than {_MAX_DEPTH} nodes at {shader.GetPath()}")
        shader_id = shader.GetIdAttr().Get() or ""
        nodedef = mtlx.libraries().getNodeDef(shader_id)
        if nodedef is None:
            raise Unsupported(f"node {shader_id or shader.GetPath()} (no MaterialX definition)")
        return self._node(nodedef, output, _UsdInputs(self, shader, nodedef, depth),
                          f"{nodedef.getNodeString()} ({shader.GetPath().name})", depth)

    # -- one node ------------------------------------------------------------------------------
    def _node(self, nodedef, output: str, inputs: _Inputs, label: str, depth: int) -> Value:
        category = nodedef.getNodeString()
        outputs = nodedef.getActiveOutputs()
        out = next((o for o in outputs if o.getName() == output), outputs[0] if outputs else None)
        out_type = out.getType() if out is not None else nodedef.getType()
        count = CHANNELS.get(out_type)
        rule = getattr(self, f"_op_{category}", None)
        inputs.out_type = out_type
        if rule is not None and count is not None:
            return rule(inputs, count, output)
        if category in _FOLDED and count is not None:
            names = [i.getName() for i in nodedef.getActiveInputs()]
            values = {n: inputs.value(n) for n in names}
            if not all(v.constant for v in values.values()):
                return _baked(category, values, count, label)
            numbers = {n: v.numbers() if len(v.channels) > 1 else v.numbers()[0]
                       for n, v in values.items()}
            try:
                return resized(constant(_fold(category, numbers)), count)
            except (KeyError, ValueError) as exc:
                raise Unsupported(f"{label}: {exc}") from None
        implementation = nodedef.getImplementation()
        if implementation is not None and implementation.isA(mtlx.mx.NodeGraph):
            return _GraphScope(self, implementation, inputs, depth).output(output or "out")
        raise Unsupported(f"node {label} is not covered")

    # rules: (inputs, channel count of the output, output name) -> Value
    def _op_constant(self, x, n, _):
        return resized(x.value("value"), n)

    def _op_dot(self, x, n, _):
        return resized(x.value("in"), n)

    def _op_convert(self, x, n, _):
        value = x.value("in")
        if len(value.channels) == 1 or len(value.channels) >= n:
            return resized(value, n)
        pad = [Affine()] * (n - len(value.channels))
        if n == 4:  # an alpha or w channel
            pad[-1] = Affine(1.0)
        return Value(value.channels + tuple(pad))

    def _op_add(self, x, n, _):
        return resized(add(x.value("in1"), x.value("in2")), n)

    def _op_subtract(self, x, n, _):
        return resized(subtract(x.value("in1"), x.value("in2")), n)

    def _op_multiply(self, x, n, _):
        return resized(multiply(x.value("in1"), x.value("in2")), n)

    def _op_divide(self, x, n, _):
        return resized(divide(x.value("in1"), x.value("in2")), n)

    def _op_invert(self, x, n, _):
        return resized(subtract(x.value("amount"), x.value("in")), n)

    def _op_mix(self, x, n, _):
        fg, bg, weight = x.value("fg"), x.value("bg"), x.value("mix")
        return resized(add(bg, multiply(subtract(fg, bg), weight, "mix")), n)

    def _op_luminance(self, x, n, _):
        colour, weights = x.value("in"), x.value("lumacoeffs")
        if not weights.constant:
            raise Unsupported("luminance with textured lumacoeffs")
        coefficients = weights.numbers()
        total = Affine()
        for channel, k in zip(colour.channels[:3], coefficients, strict=False):
            total = total + channel.scaled(float(k))
        alpha = colour.channels[3:4]
        return Value(((total,) * 3 + tuple(alpha))[:n])

    def _op_extract(self, x, n, _):
        index = int(x.value("index").numbers()[0])
        channels = x.value("in").channels
        if not 0 <= index < len(channels):
            raise Unsupported(f"extract index {index} outside the input's {len(channels)} channels")
        return resized(Value((channels[index],)), n)

    def _separate(self, x, n, output):
        channels = x.value("in").channels
        letter = output[-1:] if output.startswith("out") else ""
        index = _CHANNEL_LETTERS.get(letter, 0)
        return Value((channels[min(index, len(channels) - 1)],))

    _op_separate2 = _op_separate3 = _op_separate4 = _separate

    def _combine(self, x, n, _):
        parts = []
        for k in range(1, 5):
            try:
                parts.extend(x.value(f"in{k}").channels)
            except KeyError:
                break
        return resized(Value(tuple(parts)), n)

    _op_combine2 = _op_combine3 = _op_combine4 = _combine

    def _op_switch(self, x, n, _):
        which = x.value("which")
        if not which.constant:
            raise Unsupported("switch on a textured value")
        k = int(np.floor(which.numbers()[0]))  # in1 below 1, in10 up to 10, 0 beyond
        return resized(x.value(f"in{max(k, 0) + 1}"), n) if k < 10 else constant(np.zeros(n))

    def _op_texcoord(self, x, n, _):
        index = int(x.value("index").numbers()[0])
        return resized(uv_of("st" if index == 0 else f"st{index}"), n)

    def _op_geompropvalue(self, x, n, _):
        if n != 2:
            raise Unsupported("geompropvalue other than a vector2 texture coordinate")
        return uv_of(x.string("geomprop") or "st")

    def _op_rotate2d(self, x, n, _):
        uv, amount = x.value("in"), x.value("amount")
        if not amount.constant:
            raise Unsupported("rotate2d by a textured amount")
        radians = math.radians(float(amount.numbers()[0]))
        c, s = math.cos(radians), math.sin(radians)
        u, v = uv.channels[0], uv.channels[min(1, len(uv.channels) - 1)]
        return Value((u.scaled(c) + v.scaled(s), u.scaled(-s) + v.scaled(c)))

    def _op_normalmap(self, x, n, _):
        value, scale = x.value("in"), x.value("scale")
        if not scale.constant:
            raise Unsupported("normalmap with a textured scale")
        sx, sy = np.resize(scale.numbers(), 2)
        c = tuple(_unit_normal_default(ch) for ch in resized(value, 3).channels)
        return Value((c[0].scaled(2 * sx) + Affine(-sx), c[1].scaled(2 * sy) + Affine(-sy),
                      c[2].scaled(2.0) + Affine(-1.0)), tangent_normal=True)

    def _op_image(self, x, n, _):
        return self._image(x, n)

    def _image(self, x, n):
        uv = resized(x.value("texcoord"), 2)
        primvars = {t[1] for c in uv.channels for t, _ in c.terms}
        if any(t[0] != "uv" for c in uv.channels for t, _ in c.terms) or len(primvars) > 1:
            raise Unsupported("image texcoord that is not an affine map of one uv set")
        primvar = primvars.pop() if primvars else "st"
        rows = []
        for c in uv.channels[:2]:
            w = dict(c.terms)
            rows.append((w.get(("uv", primvar, 0), 0.0), w.get(("uv", primvar, 1), 0.0), c.bias))
        space = x.colorspace("file").lower() if x.out_type.startswith("color") else "raw"
        if space in SRGB_SPACES:
            space = "sRGB"
        elif space in RAW_SPACES:
            space = "raw"
        else:
            raise Unsupported(f"image colour space {space!r} (only sRGB and linear Rec.709)")
        default = np.resize(x.value("default").numbers(), 4) if n else np.zeros(4)
        if n < 4:
            default[n:] = 0.0
        key = TexKey(x.string("file"), space,
                     (ADDRESS_MODES.get(x.string("uaddressmode"), "repeat"),
                      ADDRESS_MODES.get(x.string("vaddressmode"), "repeat")),
                     tuple(rows), primvar, tuple(float(d) for d in default))
        return Value(tuple(Affine(0.0, ((("tex", key, k), 1.0),)) for k in range(n)))


def _unit_normal_default(channel: Affine) -> Affine:
    """`channel` with the image lookups it reads defaulting to `(1/2, 1/2, 1)` where their
    default is black: `normalmap` reads a zero vector as the unperturbed normal."""
    terms = []
    for term, weight in channel.terms:
        if term[0] == "tex" and not any(term[1].default[:3]):
            term = ("tex", dataclasses.replace(term[1], default=(0.5, 0.5, 1.0,
                                                                 term[1].default[3])), term[2])
        terms.append((term, weight))
    return _affine(channel.bias, dict(terms))


def _default(nodedef, name: str) -> Value | None:
    """The nodedef's declared default of input `name` (None when it declares none)."""
    declared = nodedef.getActiveInput(name)
    if declared is None:
        raise KeyError(name)
    text = declared.getValueString()
    if not text:
        return uv_of("st") if declared.getType() == "vector2" else None
    return _parsed(declared.getType(), text, declared.getActiveColorSpace())


def _parsed(mx_type: str, value, space: str = "") -> Value:
    try:
        if isinstance(value, str):
            value = mtlx.parse_value(mx_type, value)
        numbers = np.array(value, np.float64).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise Unsupported(f"a {mx_type} value {value!r}: {exc}") from None
    if numbers.size == 0 or not np.isfinite(numbers).all():
        raise Unsupported(f"a {mx_type} value {value!r} that is empty or not finite")
    if space.lower() in SRGB_SPACES and mx_type.startswith("color"):
        numbers[:3] = srgb_to_linear(numbers[:3])
    return constant(numbers)


class _UsdInputs(_Inputs):
    """The inputs of a UsdShade shader, their defaults from its nodedef."""

    def __init__(self, evaluator, shader, nodedef, depth):
        self.evaluator, self.shader, self.nodedef, self.depth = evaluator, shader, nodedef, depth

    def _attr(self, name):
        inp = self.shader.GetInput(name)
        attrs = inp.GetValueProducingAttributes() if inp else []
        return attrs[0] if attrs else None

    def value(self, name):
        attr = self._attr(name)
        if attr is not None and UsdShade.Output.IsOutput(attr):
            return self.evaluator.output(UsdShade.Shader(attr.GetPrim()), attr.GetBaseName(),
                                         self.depth + 1)
        declared = self.nodedef.getActiveInput(name)
        if declared is None:
            raise KeyError(name)
        if attr is not None and attr.Get(self.evaluator.time) is not None:
            raw = attr.Get(self.evaluator.time)
            if isinstance(raw, Sdf.AssetPath):
                raise Unsupported(f"input {name} is a file")
            return _parsed(declared.getType(), raw if isinstance(raw, str) else list(
                np.ravel(np.asarray(raw, dtype=object))), attr.GetColorSpace() or "")
        default = _default(self.nodedef, name)
        if default is None:
            raise Unsupported(f"input {name} of {self.nodedef.getNodeString()} has no value")
        return default

    def string(self, name):
        attr = self._attr(name)
        raw = attr.Get(self.evaluator.time) if attr is not None else None
        if isinstance(raw, Sdf.AssetPath):
            return raw.resolvedPath or raw.path
        if raw is not None:
            return str(raw)
        declared = self.nodedef.getActiveInput(name)
        return declared.getValueString() if declared is not None else ""

    def colorspace(self, name):
        attr = self._attr(name)
        return (attr.GetColorSpace() if attr is not None else "") or ""


class _GraphScope:
    """The nodes of a library node graph (a nodedef's implementation), whose interface
    inputs are those of the node it implements."""

    def __init__(self, evaluator, graph, interface: _Inputs, depth):
        self.evaluator, self.graph, self.interface, self.depth = evaluator, graph, interface, depth
        self._cache: dict[tuple[str, str], Value] = {}

    def output(self, name: str) -> Value:
        out = self.graph.getOutput(name) or (self.graph.getOutputs() or [None])[0]
        if out is None:
            raise Unsupported(f"library graph {self.graph.getName()} has no output {name}")
        return self._connected(out)

    def _connected(self, port) -> Value:
        if port.getInterfaceName():
            return self.interface.value(port.getInterfaceName())
        node = self.graph.getNode(port.getNodeName()) if port.getNodeName() else None
        if node is None:
            return _parsed(port.getType(), port.getValueString())
        key = (node.getName(), port.getOutputString())
        if key not in self._cache:
            nodedef = node.getNodeDef()
            if nodedef is None:
                raise Unsupported(f"node {node.getCategory()} of {self.graph.getName()}")
            self._cache[key] = self.evaluator._node(
                nodedef, port.getOutputString(), _GraphInputs(self, node, nodedef),
                f"{node.getCategory()} (in {self.graph.getName()})", self.depth + 1)
        return self._cache[key]


class _GraphInputs(_Inputs):
    """The inputs of a node inside a library graph."""

    def __init__(self, scope: _GraphScope, node, nodedef):
        self.scope, self.node, self.nodedef = scope, node, nodedef

    def value(self, name):
        port = self.node.getInput(name)
        if port is not None and (port.getInterfaceName() or port.getNodeName()):
            return self.scope._connected(port)
        if port is not None and port.getValueString():
            return _parsed(port.getType(), port.getValueString())
        default = _default(self.nodedef, name)
        if default is None:
            raise Unsupported(f"input {name} of {self.nodedef.getNodeString()} has no value")
        return default

    def string(self, name):
        port = self.node.getInput(name)
        if port is not None and port.getInterfaceName():
            return self.scope.interface.string(port.getInterfaceName())
        if port is not None:
            return port.getValueString()
        declared = self.nodedef.getActiveInput(name)
        return declared.getValueString() if declared is not None else ""

    def colorspace(self, name):
        port = self.node.getInput(name)
        if port is not None and port.getInterfaceName():
            return self.scope.interface.colorspace(port.getInterfaceName())
        return port.getActiveColorSpace() if port is not None else ""
