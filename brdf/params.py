"""Parameter constraints and specifications.

Every model parameter declares a `Constraint`. A constraint validates natural values (raising
`ValueError` that names the parameter) and maps between natural and unconstrained coordinates,
so that fitting runs in `R^n`:

| constraint | natural domain | unconstrained map |
| --- | --- | --- |
| `Positive(lo, hi)` | `lo <= x <= hi`, `lo > 0` | `x = exp(y)` |
| `UnitInterval()` | `0 <= x <= 1` | `x = sigmoid(y)` |
| `Interval(lo, hi)` | `lo <= x <= hi` | `x = lo + (hi - lo) sigmoid(y)` |

**Traced values.** Under `jit`, `vmap` or `grad` a parameter is a tracer, whose value cannot
be checked when the model is built. The models then clip it into its domain instead
(`domain_converter`, the converter of every parameter field), so that a traced computation
never evaluates a model outside the domain its table documents (`α = 0` would give NaN
values and gradients); concrete values are checked and never altered.
"""

from __future__ import annotations

import abc
import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np


def as_float_array(x):
    """Convert a parameter to a floating JAX array.

    Floating inputs keep their dtype; anything else becomes JAX's default float (float32, or
    float64 when x64 is enabled).
    """
    if hasattr(x, "dtype") and jnp.issubdtype(x.dtype, jnp.floating):
        return jnp.asarray(x)
    return jnp.asarray(x, dtype=jnp.result_type(float))


def is_concrete(x) -> bool:
    """True when `x` holds values now (not a tracer inside `jit`, `vmap` or `grad`)."""
    return not isinstance(x, jax.core.Tracer)


def domain_converter(constraint: Constraint):
    """A field converter for a parameter of `constraint`: a floating array
    (`as_float_array`), clipped into the domain when it is traced; a concrete value is left
    as it is, for `check_params` to validate (see the module docstring)."""

    def convert(x):
        x = as_float_array(x)
        return x if is_concrete(x) else constraint.clip(x)

    return convert


@dataclasses.dataclass(frozen=True)
class Constraint(abc.ABC):
    """Base class of parameter constraints: a closed interval `[lo, hi]` of natural values.

    `from_unconstrained` maps all of `R` into the domain, or (for `Positive`) into `(0, inf)`
    (traceable); `to_unconstrained` is its inverse on the host (NumPy, float64: starting
    points and reports need no compile); `clip` brings a value into the domain.
    """

    lo: float
    hi: float

    def check(self, name: str, value) -> None:
        """Raise `ValueError` naming `name` if any entry of `value` is NaN or out of range."""
        if not is_concrete(value):
            return
        v = np.asarray(value)
        if not np.issubdtype(v.dtype, np.floating):
            v = v.astype(np.float64)
        # Bounds rounded to the value's precision, so that float32(1e-4) meets a bound of 1e-4.
        lo, hi = np.asarray(self.lo, v.dtype), np.asarray(self.hi, v.dtype)
        bad = ~np.isfinite(v) | (v < lo) | (v > hi)
        if bad.any():
            idx = tuple(int(i) for i in np.argwhere(bad)[0])
            where = f" at index {idx}" if v.ndim else ""
            raise ValueError(
                f"parameter {name!r} = {float(v[idx])!r}{where} is outside "
                f"its domain {self.describe()}"
            )

    def clip(self, x):
        return jnp.clip(x, self.lo, self.hi)

    def describe(self) -> str:
        return f"[{self.lo:g}, {self.hi:g}]"

    @abc.abstractmethod
    def to_unconstrained(self, x) -> np.ndarray:
        """The unconstrained coordinate of natural values `x` (NumPy)."""

    @abc.abstractmethod
    def from_unconstrained(self, y):
        """The natural values of unconstrained coordinates `y` (JAX, differentiable)."""


@dataclasses.dataclass(frozen=True)
class Positive(Constraint):
    """A positive scale parameter (roughness, exponent, index of refraction): log coordinates."""

    lo: float = 1e-6
    hi: float = math.inf

    def to_unconstrained(self, x) -> np.ndarray:
        return np.log(np.clip(np.asarray(x, np.float64), self.lo, self.hi))

    def from_unconstrained(self, y):
        # Not clipped: a clip would zero the gradient and trap a solver on the bound. Fits
        # clip their reported values into [lo, hi] (and flag the bound) at the end.
        return jnp.exp(y)


@dataclasses.dataclass(frozen=True)
class Interval(Constraint):
    """A quantity in `[lo, hi]`: scaled logistic coordinates."""

    def to_unconstrained(self, x) -> np.ndarray:
        t = np.clip((np.asarray(x, np.float64) - self.lo) / (self.hi - self.lo), 1e-6,
                    1.0 - 1e-6)
        return np.log(t) - np.log1p(-t)

    def from_unconstrained(self, y):
        return self.lo + (self.hi - self.lo) * jax.nn.sigmoid(y)


@dataclasses.dataclass(frozen=True)
class UnitInterval(Interval):
    """A reflectance-like quantity in `[0, 1]`."""

    lo: float = 0.0
    hi: float = 1.0


@dataclasses.dataclass(frozen=True)
class ParamSpec:
    """One named model parameter.

    **Arguments:**

    - `name`: the parameter's name as the model's constructor and the files spell it.
    - `shape`: `()` for a scalar, `(3,)` for an RGB quantity.
    - `constraint`: its natural domain and unconstrained map.
    - `default`: a typical value, also the fitting's default starting point.
    - `doc`: meaning and unit.
    """

    name: str
    shape: tuple[int, ...]
    constraint: Constraint
    default: float
    doc: str = ""

    @property
    def size(self) -> int:
        return int(np.prod(self.shape, dtype=int))


def check_params(module) -> None:
    """Validate every parameter a module declares in its `params` class attribute."""
    for spec in module.params:
        spec.constraint.check(f"{type(module).__name__}.{spec.name}", getattr(module, spec.name))
