"""Measurement samples and their files, the virtual gonioreflectometer, and fitting.

Conventions as in DESIGN.md: local frame with the normal at `+z`, `wi` towards the light, `wo`
towards the viewer, BRDF values in 1/sr without the cosine, weights in sr².
"""

from .samples import Samples, load, save

__all__ = [
    "Samples",
    "load",
    "save",
]
