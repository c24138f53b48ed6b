"""Textures: images read from files (`renderer.textures.images`: decoding to linear float32
RGBA, colour spaces, channel layouts) and their evaluation at shading points in JAX
(`renderer.textures.evaluation`: texture nodes, per-point input slots, wrap modes,
bilinear filtering, cut-outs). The USD side, which turns `UsdUVTexture` networks into these
nodes, is `renderer.usd.textures`, the only reader of USD here.
"""

from renderer.textures.evaluation import (
    NUM_SLOTS,
    SLOTS,
    TEXTURABLE,
    WRAPS,
    MaterialTextures,
    SceneTextures,
    TextureNode,
    TextureSet,
    cut_out,
    has_cutouts,
    inputs_at,
    lookup,
    normal_mapped_at,
    preview_parameters,
    slot,
)
from renderer.textures.images import (
    COLOR_SPACES,
    TextureFileError,
    TextureImage,
    expand_channels,
    read_texture,
)

__all__ = [
    "COLOR_SPACES", "NUM_SLOTS", "SLOTS", "TEXTURABLE", "WRAPS", "MaterialTextures",
    "SceneTextures", "TextureFileError", "TextureImage", "TextureNode", "TextureSet",
    "cut_out", "expand_channels", "has_cutouts", "inputs_at", "lookup", "normal_mapped_at",
    "preview_parameters", "read_texture", "slot",
]
