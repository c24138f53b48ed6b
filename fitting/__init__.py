"""Measurement samples and their files, the virtual gonioreflectometer, and fitting.

Conventions as in DESIGN.md: local frame with the normal at `+z`, `wi` towards the light, `wo`
towards the viewer, BRDF values in 1/sr without the cosine, weights in sr².
"""

from .gonio import Measurement, measure, measure_eval, measure_image, save_measurement
from .plans import Plan
from .samples import Samples, load, save
from .source import Source, load_source

__all__ = [
    "Measurement",
    "Plan",
    "Samples",
    "Source",
    "load",
    "load_source",
    "measure",
    "measure_eval",
    "measure_image",
    "save",
    "save_measurement",
]
