"""BRDF models as pure JAX functions, in the local frame of DESIGN.md (normal = +z, `wi`
towards the light, `wo` towards the viewer, values in 1/sr without the cosine)."""

from .base import AbstractBRDF, AbstractLobe
from .blinn_phong import BlinnPhong
from .fresnel import AbstractFresnel, Conductor, Dielectric, NoFresnel, Schlick
from .lambertian import Lambertian
from .microfacet import AbstractMicrofacet, Beckmann, GGX
from .params import Constraint, Interval, ParamSpec, Positive, UnitInterval
from .phong import Phong
from .registry import ModelSpec, get_model, model_names
from .sum import Sum

__all__ = [
    "AbstractBRDF",
    "AbstractFresnel",
    "AbstractLobe",
    "AbstractMicrofacet",
    "Beckmann",
    "BlinnPhong",
    "Conductor",
    "Constraint",
    "Dielectric",
    "GGX",
    "Interval",
    "Lambertian",
    "ModelSpec",
    "NoFresnel",
    "ParamSpec",
    "Phong",
    "Positive",
    "Schlick",
    "Sum",
    "UnitInterval",
    "get_model",
    "model_names",
]
